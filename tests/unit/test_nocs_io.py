"""The NOCS frame files: encodings to the spec, atomic writing, and the reader."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest
from PIL import Image

from common.errors import UserError
from datagen import nocs_io


def _frame(h=24, w=32, seed=0) -> nocs_io.FrameData:
    rng = np.random.default_rng(seed)
    mask = np.full((h, w), 255, np.uint8)
    mask[4:12, 5:20] = 1
    mask[14:20, 10:30] = 2
    nocs = rng.uniform(-0.5, 0.5, (h, w, 3))
    label = {"instance_ids": [1, 2], "class_ids": [6, 3],
             "bboxes": np.array([[4, 5, 12, 20], [14, 10, 20, 30]])}
    return nocs_io.FrameData(
        color=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        depth_mm=rng.integers(0, 5000, (h, w)).astype(np.uint16), mask=mask,
        coord=nocs_io.encode_coord(nocs, mask != 255),
        meta=[(1, 6, "03797390", "mug_x"), (2, 3, "02942699", "camera_y")], label=label,
        gt_info={"frame": "train/00000/0000", "objects": []})


def test_frame_names_follow_camera_folders():
    assert nocs_io.frame_name("train", 0) == "train/00000/0000"
    assert nocs_io.frame_name("val", 123) == "val/00012/0003"
    with pytest.raises(ValueError):
        nocs_io.frame_name("train", -1)


def test_coord_encoding_round_trips_within_quantisation():
    rng = np.random.default_rng(1)
    nocs = rng.uniform(-0.5, 0.5, (40, 50, 3))
    enc = nocs_io.encode_coord(nocs, np.ones((40, 50), bool))
    assert enc.dtype == np.uint8
    # RGB order in memory, z flipped: the spec's stored value (x + .5, y + .5, 1 - (z + .5)) * 255
    assert np.array_equal(enc[0, 0], np.round([(nocs[0, 0, 0] + .5) * 255, (nocs[0, 0, 1] + .5) * 255,
                                               (.5 - nocs[0, 0, 2]) * 255]))
    dec = nocs_io.decode_coord(enc[:, :, ::-1])  # as cv2.imread returns it: BGR
    assert np.abs(dec - nocs).max() <= 0.5 / 255 + 1e-6
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        nocs_io.encode_coord(nocs[..., :2], np.ones((40, 50), bool))


def test_written_files_decode_with_the_spec(tmp_path):
    fr = _frame()
    prefix = tmp_path / "train" / "00000" / "0000"
    nocs_io.write_frame(prefix, fr)
    assert nocs_io.is_frame_complete(prefix)
    # colour and coord are RGB in the PNG (read here with PIL, not OpenCV)
    assert np.array_equal(np.asarray(Image.open(f"{prefix}_color.png")), fr.color)
    assert np.array_equal(np.asarray(Image.open(f"{prefix}_coord.png")), fr.coord)
    raw_depth = cv2.imread(f"{prefix}_depth.png", cv2.IMREAD_UNCHANGED)
    assert raw_depth.dtype == np.uint16 and np.array_equal(raw_depth, fr.depth_mm)
    # SPD reads the mask as cv2.imread(path)[:, :, 2]
    assert np.array_equal(cv2.imread(f"{prefix}_mask.png")[:, :, 2], fr.mask)
    with open(f"{prefix}_label.pkl", "rb") as fh:
        assert pickle.load(fh)["instance_ids"] == [1, 2]
    loaded = nocs_io.load_frame(prefix)
    assert np.array_equal(loaded.color, fr.color) and np.array_equal(loaded.depth_mm, fr.depth_mm)
    assert np.array_equal(loaded.mask, fr.mask)
    assert [(m.inst_id, m.class_id, m.synset, m.model_id) for m in loaded.meta] == fr.meta
    assert np.array_equal(nocs_io.encode_coord(loaded.nocs, fr.mask != 255), fr.coord)
    assert loaded.gt_info == fr.gt_info


def test_camera_composed_depth_is_decoded(tmp_path):
    d = np.array([[0, 1, 255, 256], [1234, 32001, 40000, 511]], dtype=np.int64)
    img = np.zeros((2, 4, 3), np.uint8)
    img[:, :, 1] = d // 256
    img[:, :, 2] = d % 256
    path = tmp_path / "x_depth.png"
    cv2.imwrite(str(path), img)
    out = nocs_io.read_depth(path)
    expected = d.copy()
    expected[d == 32001] = 0
    assert out.dtype == np.uint16 and np.array_equal(out, expected)


def test_incomplete_frames_and_temporaries(tmp_path):
    prefix = tmp_path / "val" / "00001" / "0004"
    fr = _frame()
    nocs_io.write_frame(prefix, fr)
    (tmp_path / "val" / "00001" / ".0004_color.png.999.tmp").write_bytes(b"partial")
    assert nocs_io.remove_temporaries(prefix) == 1
    for suffix in ("label.pkl", "coord.png"):
        nocs_io.write_frame(prefix, fr)
        (prefix.parent / f"0004_{suffix}").unlink()
        assert not nocs_io.is_frame_complete(prefix)
    nocs_io.write_frame(prefix, fr)
    assert not nocs_io.is_frame_complete(prefix, extras=(nocs_io.FLOAT_NOCS_FILE,))


def test_a_failed_write_leaves_no_frame_and_no_temporaries(tmp_path):
    prefix = tmp_path / "train" / "00000" / "0001"
    files = nocs_io.encode_frame(_frame())
    files["coord.png"] = None  # not bytes: writing it fails half-way
    with pytest.raises(TypeError):
        nocs_io.write_encoded(prefix, files)
    assert not nocs_io.is_frame_complete(prefix)
    assert not list(prefix.parent.glob(".*.tmp"))
    assert not (prefix.parent / "0001_label.pkl").exists()


def test_encoding_is_deterministic():
    a, b = nocs_io.encode_frame(_frame(seed=3)), nocs_io.encode_frame(_frame(seed=3))
    assert a == b
    assert list(a)[-1] == nocs_io.LABEL_FILE


def test_meta_reader_takes_camera_and_real_lines(tmp_path):
    p = tmp_path / "m_meta.txt"
    p.write_text("1 6 03797390 mug_a\n2 0 00000000 distractor_box\n\n3 1 bottle_red_norm\n")
    lines = nocs_io.read_meta(p)
    assert [(m.inst_id, m.class_id, m.synset, m.model_id) for m in lines] == [
        (1, 6, "03797390", "mug_a"), (2, 0, "00000000", "distractor_box"), (3, 1, None, "bottle_red_norm")]
    p.write_text("1 6\n")
    with pytest.raises(UserError, match="m_meta.txt:1"):
        nocs_io.read_meta(p)
    with pytest.raises(UserError, match="missing"):
        nocs_io.read_meta(tmp_path / "none_meta.txt")


def test_frame_data_checks_shapes():
    fr = _frame()
    with pytest.raises(ValueError, match=r"depth_mm must be \(24, 32\) uint16"):
        nocs_io.FrameData(fr.color, fr.depth_mm.astype(np.float32), fr.mask, fr.coord, fr.meta, fr.label,
                          fr.gt_info)
    with pytest.raises(ValueError, match=r"color must be \(24, 32, 3\)"):
        nocs_io.FrameData(fr.color[:, :, :2], fr.depth_mm, fr.mask, fr.coord, fr.meta, fr.label, fr.gt_info)


def test_depth_units_and_back_projection():
    mm = nocs_io.depth_to_mm(np.array([[0.0, 0.0004, 0.0006, 1.2346, 70.0]]))
    assert mm.tolist() == [[0, 0, 1, 1235, 65535]]
    K = np.array([[100.0, 0, 1.5], [0, 200.0, 0.5], [0, 0, 1]])
    P = nocs_io.back_project(np.array([[1000, 2000, 0, 500]], dtype=np.uint16), K)
    assert np.allclose(P[0, 1], [(1 - 1.5) * 2.0 / 100, (0 - 0.5) * 2.0 / 200, 2.0])
    assert np.allclose(P[0, 2], 0)
