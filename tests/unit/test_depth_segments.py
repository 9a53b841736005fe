"""The depth detector's parts on synthetic depth: the support plane, the segments cut at depth edges, the
labels against a loop reference, the classifier's inputs and network, and the schedule set by the steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipelines.config import DetectorConfig, SegmentConfig
from pipelines.detection.classifier import N_CHANNELS, N_GEOMETRY, NUM_CLASSES, CropClassifier, geometry, segment_inputs
from pipelines.detection.depth_detector import label_segments
from pipelines.detection.schedule import detector_lr
from pipelines.detection.segments import Plane, back_project, depth_segments, fill_small_holes, fit_plane

K = (300.0, 300.0, 159.5, 119.5)
H, W = 240, 320


def _ray_depth(n: np.ndarray, d: float) -> np.ndarray:
    """(H, W) depth of the plane n . p + d = 0 along each pixel's ray (0 where the ray misses it)."""
    fx, fy, cx, cy = K
    u, v = np.meshgrid((np.arange(W) - cx) / fx, (np.arange(H) - cy) / fy)
    rays = np.stack([u, v, np.ones_like(u)], -1)  # (H, W, 3), z = 1
    t = -d / (rays @ n)
    return np.where(t > 0, t, 0.0).astype(np.float32)


def _scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tilted table 0.8 m away and two boxes on it as depth steps: A in front of B, overlapping it in the image.
    Returns depth (H, W) and the masks of A and B."""
    n = np.array([0.0, -0.8, -0.6])  # the table's normal, towards the camera (up and back)
    n /= np.linalg.norm(n)
    depth = _ray_depth(n, 0.8)
    a = np.zeros((H, W), bool)
    b = np.zeros((H, W), bool)
    b[60:140, 150:250] = True  # the box behind
    a[90:170, 80:190] = True  # the box in front, overlapping B's left part
    b &= ~a
    depth[b] = 0.70
    depth[a] = 0.60
    return depth, a, b


def test_fit_plane_recovers_a_tilted_plane_among_outliers():
    rng = np.random.default_rng(0)
    n = np.array([0.1, -0.7, -0.7])
    n /= np.linalg.norm(n)
    pts = rng.uniform(-1, 1, (3000, 3))
    pts -= (pts @ n + 0.9)[:, None] * n  # onto n . p + 0.9 = 0
    pts += rng.normal(0, 0.001, pts.shape)
    out = rng.uniform(-1, 1, (1000, 3)) + [0, 0, 1]
    plane, inl = fit_plane(np.concatenate([pts, out]), 0.005, 200, rng)
    assert plane is not None and plane.offset > 0
    assert abs(abs(plane.normal @ n) - 1) < 1e-4 and abs(plane.offset - 0.9) < 2e-3
    assert inl[:3000].mean() > 0.99 and inl[3000:].mean() < 0.05
    assert np.allclose(plane.height(pts), 0, atol=0.005)


def test_segments_split_an_occluder_from_what_it_hides_and_drop_the_table():
    depth, a, b = _scene()
    seg = depth_segments(depth, K, SegmentConfig(), np.random.default_rng(0))
    assert seg.plane is not None
    assert len(seg.masks) == 2
    ious = [[(m & g).sum() / (m | g).sum() for g in (a, b)] for m in seg.masks]
    assert sorted(max(r) for r in ious)[0] > 0.97  # each box found whole (the far box's cut rim given back)
    assert not (seg.masks[0] & seg.masks[1]).any()


def _fill_loop(depth: np.ndarray, max_pixels: int) -> np.ndarray:
    """The hole filling by its definition: holes by flood fill, then rings of the filled 8-neighbours' median (of an
    even count, the larger middle one)."""
    h, w = depth.shape
    out = depth.copy()
    seen = np.zeros((h, w), bool)
    todo = np.zeros((h, w), bool)
    for y0, x0 in zip(*np.nonzero(depth <= 0)):
        if seen[y0, x0]:
            continue
        stack, comp = [(y0, x0)], []
        seen[y0, x0] = True
        while stack:
            y, x = stack.pop()
            comp.append((y, x))
            for yy, xx in ((y + 1, x), (y - 1, x), (y, x + 1), (y, x - 1)):
                if 0 <= yy < h and 0 <= xx < w and not seen[yy, xx] and depth[yy, xx] <= 0:
                    seen[yy, xx] = True
                    stack.append((yy, xx))
        if len(comp) <= max_pixels:
            for y, x in comp:
                todo[y, x] = True
    while todo.any():
        new = out.copy()
        ring = np.zeros_like(todo)
        for y, x in zip(*np.nonzero(todo)):
            near = sorted(out[yy, xx] for yy in range(max(y - 1, 0), min(y + 2, h))
                          for xx in range(max(x - 1, 0), min(x + 2, w)) if out[yy, xx] > 0)
            if near:
                new[y, x], ring[y, x] = near[len(near) // 2], True
        if not ring.any():
            break
        out, todo = new, todo & ~ring
    return out


def test_small_holes_are_filled_from_their_border_and_a_hole_no_longer_splits_an_object():
    depth, a, b = _scene()
    rng = np.random.default_rng(1)
    holey = depth.copy()
    holey[90:170, 134:137] = 0.0  # a dark stripe across box A, 3 px wide: it cuts A in two
    holey[rng.random((H, W)) < 0.01] = 0.0  # scattered dropouts
    holey[:30, :40] = 0.0  # a large hole (1200 px): kept
    filled = fill_small_holes(holey, 400)
    np.testing.assert_array_equal(filled, _fill_loop(holey, 400))
    assert np.all(filled[:30, :40] == 0) and np.all(filled[30:, 40:] > 0)
    inner = a.copy()
    inner[[90, 169], :] = False
    inner[:, [80, 189]] = False
    assert np.allclose(filled[inner], 0.60), "inside A a hole takes A's depth"
    raw = depth_segments(holey, K, SegmentConfig(fill_holes=0), np.random.default_rng(0))
    seg = depth_segments(holey, K, SegmentConfig(), np.random.default_rng(0))
    best = lambda s: max(((m & a).sum() / (m | a).sum() for m in s.masks[: s.n_single]), default=0.0)  # noqa: E731
    assert best(raw) < 0.6 < 0.95 < best(seg), "the stripe splits A unless the holes are filled"


def test_without_a_support_every_valid_pixel_is_foreground():
    depth = np.zeros((H, W), np.float32)  # objects over a background with no depth (a composite)
    depth[50:100, 50:120] = 0.5
    depth[150:200, 200:260] = 0.7
    seg = depth_segments(depth, K, SegmentConfig(), np.random.default_rng(0))
    assert seg.plane is None and len(seg.masks) == 2
    assert seg.masks.sum() == 50 * 70 + 50 * 60
    empty = depth_segments(np.zeros((H, W), np.float32), K, SegmentConfig(), np.random.default_rng(0))
    assert empty.masks.shape == (0, H, W) and empty.pairs.shape == (0, 2)  # no reading at all: no proposal


def test_small_segments_are_dropped():
    depth, a, b = _scene()
    depth[10:15, 10:15] = 0.5  # 25 pixels
    seg = depth_segments(depth, K, SegmentConfig(min_pixels=100), np.random.default_rng(0))
    assert len(seg.masks) == 2


def test_label_segments_against_a_loop_reference():
    rng = np.random.default_rng(1)
    segs = rng.random((7, 20, 30)) < 0.3
    gts = np.concatenate([segs[:3] ^ (rng.random((3, 20, 30)) < 0.05), rng.random((2, 20, 30)) < 0.3])
    classes = np.array([2, 5, 1, 3, 6])
    ref = []
    for s in segs:
        ious = [(s & g).sum() / (s | g).sum() for g in gts]
        k = int(np.argmax(ious))
        ref.append(classes[k] if ious[k] >= 0.5 else 0)
    assert label_segments(segs, gts, classes).tolist() == ref
    assert label_segments(segs, gts[:0], classes[:0]).tolist() == [0] * 7


def test_geometry_of_a_box_gives_its_sides_and_height():
    rng = np.random.default_rng(2)
    sides = np.array([0.3, 0.2, 0.1])
    pts = (rng.random((20000, 3)) - 0.5) * sides + [0, 0, 0.8]
    plane = Plane([0.0, 0.0, -1.0], 0.85)  # z = 0.85 behind the box: heights 0 .. 0.1
    g = geometry(pts, plane, 0.06)
    assert g.shape == (N_GEOMETRY,)
    assert np.allclose(np.exp(g[:3]) - 1e-3, sides, rtol=0.03)
    assert abs(np.exp(g[3]) - 1e-3 - 0.098) < 0.003 and abs(np.exp(g[4]) - 1e-3 - 0.05) < 0.003
    assert g[-1] == 1.0 and geometry(pts, None, 0.06)[-1] == 0.0


def test_segment_inputs_and_classifier_shapes_and_gradients():
    depth, a, b = _scene()
    rgb = np.random.default_rng(3).integers(0, 255, (H, W, 3), dtype=np.uint8)
    seg = depth_segments(depth, K, SegmentConfig(), np.random.default_rng(0))
    x = segment_inputs(rgb, depth, K, seg.masks, seg.plane, 48)
    assert x.images.shape == (2, N_CHANNELS, 48, 48) and x.geometry.shape == (2, N_GEOMETRY)
    assert np.isfinite(x.images).all() and np.isfinite(x.geometry).all()
    assert set(np.unique(x.images[:, 3])) <= {0.0, 1.0} and x.images[:, 3].mean() > 0.3  # the mask channel
    assert np.abs(x.images[:, 4]).max() <= 1.0
    net = CropClassifier(8)
    logits = net(torch.from_numpy(x.images), torch.from_numpy(x.geometry))
    assert logits.shape == (2, NUM_CLASSES)
    logits.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
    with pytest.raises(ValueError, match="masks must be"):
        segment_inputs(rgb, depth, K, seg.masks[:, :10], seg.plane, 48)
    assert back_project(depth, K).shape == (H, W, 3)


def test_cosine_schedule_warms_up_for_its_fraction_and_ends_at_zero():
    dc = DetectorConfig(kind="depth", schedule="cosine", lr=1e-3, warmup_fraction=0.1)
    total = 200
    lrs = [detector_lr(dc, s, 0, total) for s in range(total)]
    assert lrs[0] == pytest.approx(1e-3 / 20) and lrs[19] == pytest.approx(1e-3)
    assert all(x >= y for x, y in zip(lrs[19:], lrs[20:]))
    assert detector_lr(dc, total, 0, total) == pytest.approx(0.0, abs=1e-12)
    step = DetectorConfig(warmup_iters=10, lr=1e-3, lr_step_epochs=2, lr_gamma=0.1)
    assert detector_lr(step, 100, 3, total) == pytest.approx(1e-4)


def test_touching_segments_with_a_small_step_also_give_their_union():
    """A lid standing behind the base it is hinged to (a 2 cm step): two segments and their union; a box 10 cm
    in front of another: two segments and no union."""
    n = np.array([0.0, -0.8, -0.6])
    depth = _ray_depth(n / np.linalg.norm(n), 0.8)
    base, lid = np.zeros((H, W), bool), np.zeros((H, W), bool)
    base[120:180, 80:240] = True
    lid[60:120, 80:240] = True
    depth[base], depth[lid] = 0.60, 0.62
    seg = depth_segments(depth, K, SegmentConfig(), np.random.default_rng(0))
    assert seg.n_single == 2 and len(seg.masks) == 3 and seg.pairs.tolist() == [[0, 1]]
    assert (seg.masks[2] == (base | lid)).mean() > 0.99
    depth[lid] = 0.70
    seg = depth_segments(depth, K, SegmentConfig(), np.random.default_rng(0))
    assert seg.n_single == 2 and len(seg.masks) == 2
    assert len(depth_segments(depth, K, SegmentConfig(merge_step=0.2), np.random.default_rng(0)).masks) == 3


def test_a_part_of_a_union_of_the_same_class_is_suppressed():
    from pipelines.detection.depth_detector import suppress_contained

    masks = np.zeros((4, 10, 10), bool)
    masks[0, :5] = True  # a part
    masks[1, 5:] = True  # the other part
    masks[2] = masks[0] | masks[1]  # their union
    masks[3, :, :2] = True  # another object, overlapping both parts a little
    # detections sorted by score: (proposal, class)
    seg_i = np.array([2, 0, 1, 0, 3])
    cls = np.array([4, 4, 4, 1, 4])
    assert suppress_contained(masks, seg_i, cls).tolist() == [0, 3]  # the parts of class 4 and the small box go
    assert suppress_contained(masks, np.array([0, 1]), np.array([4, 4])).tolist() == [0, 1]  # disjoint: both stay


def test_composite_samples_lose_the_depth_and_colour_around_the_object_and_keep_the_rest():
    from pipelines.detection.classifier import without_plane
    from pipelines.detection.depth_detector import NO_PLANE_P, _augment, as_composite

    gen = torch.Generator().manual_seed(0)
    x = torch.rand(64, N_CHANNELS, 16, 16, generator=gen) - 0.5
    x[:, 3] = 0.0
    x[:, 3, 4:12, 4:12] = 1.0  # the mask
    bg = torch.rand(64, N_CHANNELS, 16, 16, generator=gen) - 0.5
    out = as_composite(x, bg)
    inside = x[:, 3:4].bool().expand(-1, 3, -1, -1)
    assert torch.equal(out[:, :3][inside], x[:, :3][inside]) and torch.equal(out[:, :3][~inside], bg[:, :3][~inside])
    assert torch.equal(out[:, 3], x[:, 3]) and (out[:, 4][x[:, 3] == 0] == 0).all()
    assert torch.equal(out[:, 4][x[:, 3] == 1], x[:, 4][x[:, 3] == 1])
    # in a batch: about NO_PLANE_P of the samples become composites, with the plane-free geometry
    geo = torch.rand(64, N_GEOMETRY, generator=gen)
    aug, g = _augment(x, geo, torch.Generator().manual_seed(1))
    changed = (g != geo).any(1)
    assert torch.equal(g[changed], without_plane(geo)[changed]) and 0.05 < changed.float().mean() < 2 * NO_PLANE_P
    assert (aug[changed, 4][x[changed, 3] == 0] == 0).all()
    again, g2 = _augment(x, geo, torch.Generator().manual_seed(1))
    assert torch.equal(aug, again) and torch.equal(g, g2)  # seeded


def test_a_plane_that_reaches_fewer_borders_than_asked_is_no_support():
    from pipelines.detection.segments import borders_reached

    depth, a, b = _scene()
    assert depth_segments(depth, K, SegmentConfig(), np.random.default_rng(0)).plane is not None  # the table
    # a composite: a large flat object (a laptop's base) with nothing around it, 30 % of the image
    flat = np.zeros((H, W), np.float32)
    flat[40:200, 60:260] = 0.8 + 0.001 * np.arange(200)[None, :]
    flat[60:120, 100:200] = 0.7  # something on it
    got = depth_segments(flat, K, SegmentConfig(), np.random.default_rng(0))
    assert got.plane is None and borders_reached(np.ones((3, 4), bool), np.ones(12, bool)) == 4
    assert depth_segments(flat, K, SegmentConfig(plane_borders=0), np.random.default_rng(0)).plane is not None
    grid = np.zeros((10, 10), bool)
    grid[8:, :] = True  # the bottom two rows: bottom, left and right borders
    assert borders_reached(np.ones((10, 10), bool), grid.reshape(-1)) == 3
    with pytest.raises(ValueError, match="plane_borders must be in"):
        SegmentConfig(plane_borders=5)


def test_a_union_with_a_fragment_that_is_no_object_ranks_before_its_part():
    """Segments: a mug's body (0), its handle cut off by depth edges (1), a bowl (2); unions (3) = body + handle,
    (4) = body + bowl. Classes: 0 bottle ... 5 mug (0-based columns of the scores)."""
    from pipelines.detection.depth_detector import suppress_contained, union_ranks

    probs = np.zeros((5, 6))
    probs[0, 5], probs[1, 0], probs[2, 1], probs[3, 5], probs[4, 5] = 0.99, 0.2, 0.97, 0.95, 0.98
    pairs = np.array([[0, 1], [0, 2]])
    rank = union_ranks(probs, 3, pairs, 0.5)
    assert rank[3, 5] > rank[0, 5]  # the whole mug first: the handle alone is no object
    assert rank[4, 5] == probs[4, 5]  # not with the bowl, an object of its own: the scores' order stays
    assert (np.delete(rank, [3], 0) == np.delete(probs, [3], 0)).all()
    masks = np.zeros((5, 8, 8), bool)
    masks[0, :, :4], masks[1, :, 4:5], masks[2, :, 6:] = True, True, True
    masks[3], masks[4] = masks[0] | masks[1], masks[0] | masks[2]
    seg_i, cls = np.nonzero(probs >= 0.5)
    order = np.argsort(-rank[seg_i, cls], kind="stable")
    kept = suppress_contained(masks, seg_i[order], cls[order])
    assert [int(seg_i[order][k]) for k in kept] == [3, 2]  # the whole mug and the bowl
    by_score = np.argsort(-probs[seg_i, cls], kind="stable")
    kept = suppress_contained(masks, seg_i[by_score], cls[by_score])
    assert [int(seg_i[by_score][k]) for k in kept] == [0, 2]  # by score alone: the body without its handle
    probs[3, 5] = 0.85  # the union scores the mug 0.14 below its body: the body stays first
    assert union_ranks(probs, 3, pairs, 0.5)[3, 5] == 0.85
    with pytest.raises(ValueError, match="pairs"):
        union_ranks(probs, 2, pairs, 0.5)
