"""Cameras: compact, mirrorless and DSLR-like styles with lens barrels, grips and viewfinders.

Built in metres, y up, in the frame of the reference mean shape: the body's width along z, its
depth along x, the lens looking along +x. DSLR and mirrorless bodies carry a grip on the -z side
(which pushes the lens towards +z) and a viewfinder hump on top.
"""

from __future__ import annotations

import numpy as np

from datagen import materials
from datagen.shapes.base import (
    Material,
    Shape,
    box_part,
    lathe_part,
    make_part,
    rot_z,
    rounded_prism,
    transform,
)

STYLES = ("compact", "mirrorless", "dslr")
_Y_TO_X = rot_z(-np.pi / 2)  # lathe axis (y) -> lens axis (+x)
_WIDTH = {"compact": (0.09, 0.11), "mirrorless": (0.11, 0.13), "dslr": (0.13, 0.15)}  # metres
# Proportions, from the published bodies of real cameras: body height / W, body depth / W,
# lens radius / body height, lens length / W. Compacts (e.g. 95-105 x 54-61 x 22-41 mm, W x H x
# D) have H/W 0.55-0.6 and a lens barrel of 0.6-0.8 H across, retracted to extended. Mirrorless
# bodies (116-120 x 67-88 x 47-59 mm with the grip) and DSLRs (124-141 x 97-113 x 70-78 mm with
# the grip and the prism hump) are taller; their kit lenses are 61-69 mm across and 30-65 mm
# long (pancake to a retracted zoom). SPD's camera mean has the same proportions (H/W 0.65,
# D/W 0.33, lens r/H 0.38, measured by bench/camera_reference.py), at a smaller size.
_RATIOS = {
    "compact": ((0.55, 0.62), (0.22, 0.32), (0.30, 0.40), (0.08, 0.25)),
    "mirrorless": ((0.52, 0.62), (0.25, 0.33), (0.36, 0.46), (0.20, 0.45)),
    "dslr": ((0.56, 0.64), (0.30, 0.38), (0.30, 0.40), (0.20, 0.45)),
}
_CORNER = 0.4  # largest top-corner radius of the body's front outline / body height
_GRIP = ((0.26, 0.38), (0.25, 0.42))  # grip width / W, grip depth / body depth
_HUMP = ((0.22, 0.38), (0.32, 0.48))  # DSLR viewfinder hump: height / body height, width / W
_FLASH_P = 0.15  # share of DSLR / mirrorless bodies with an external flash on the hot shoe
_FLASH_H = (0.3, 0.5)  # flash body height / body height
_LENS_DROP = 0.05  # how far the lens barrel may reach below the body's bottom, / body height


def _lens(rng, r: float, length: float, front: float, mat: Material, steps: int):
    """Closed lens-barrel profile along its axis: stepped rings, then a recessed front glass."""
    ys = np.linspace(0.0, length, steps + 1)
    radii = r * (1 + rng.uniform(-0.08, 0.1, steps))
    prof = [[0.0, 0.0]]
    for i in range(steps):
        prof += [[radii[i], ys[i]], [radii[i], ys[i + 1]]]
    prof += [[r * 0.82, length], [r * 0.82, length - 0.15 * r], [0.0, length - 0.15 * r]]
    prof = np.array(prof)
    barrel = lathe_part("lens", prof, mat, 40, v_coords=prof[:, 1] / length, rot=_Y_TO_X, trans=(front, 0, 0))
    glass_prof = np.array([[0.0, length - 0.16 * r], [r * 0.8, length - 0.16 * r],
                           [r * 0.8, length - 0.14 * r], [0.0, length - 0.12 * r]])
    glass = lathe_part("glass", glass_prof, Material((0.03, 0.04, 0.08), 0.3, 0.05), 40, rot=_Y_TO_X,
                       trans=(front, 0, 0))
    return barrel, glass


def generate(rng: np.random.Generator) -> Shape:
    style = str(rng.choice(STYLES, p=[0.3, 0.3, 0.4]))
    W = rng.uniform(*_WIDTH[style])
    hb, db, lr, ll = _RATIOS[style]
    Hb, Db = W * rng.uniform(*hb), W * rng.uniform(*db)
    lens_r, lens_len = Hb * rng.uniform(*lr), W * rng.uniform(*ll)

    dark = rng.random() < 0.7
    body_mat = materials.plastic(rng, dark=dark) if style != "compact" or rng.random() < 0.5 else \
        materials.metal(rng, tint=rng.random() < 0.5)
    # The body: a prism along the lens axis whose front outline is a rounded rectangle.
    bv, bf = rounded_prism(Db, Hb, W, _CORNER * Hb * rng.uniform(0.6, 1.0), 0.08 * Hb)
    parts = [make_part("body", transform(bv, None, (-Db / 2, 0.0, 0.0)), bf, body_mat)]
    lens_z = 0.0
    grip_mat = materials.plastic(rng, dark=True)
    if style != "compact":
        grip_w = W * rng.uniform(*_GRIP[0])
        grip_d = Db * rng.uniform(*_GRIP[1])
        lens_z = W * rng.uniform(0.03, 0.08)  # the grip on -z pushes the lens mount towards +z
        parts.append(box_part("grip", (grip_d, Hb * 0.92, grip_w), grip_mat,
                              centre=(grip_d / 2 - 0.2 * grip_d, -0.04 * Hb, -W / 2 + grip_w / 2),
                              radius=0.3 * grip_w))
        hump_h = Hb * rng.uniform(*_HUMP[0]) * (1.0 if style == "dslr" else rng.uniform(0.0, 0.8))
        if hump_h > 0.05 * Hb:
            hump_w = W * rng.uniform(*_HUMP[1])
            parts.append(box_part("viewfinder", (Db * 0.75, hump_h + 0.2 * Hb, hump_w), body_mat,
                                  centre=(-Db * 0.45, Hb / 2 + hump_h / 2 - 0.1 * Hb, lens_z),
                                  radius=0.3 * min(hump_h, hump_w)))
            if rng.random() < _FLASH_P:  # an external flash on the hot shoe: a foot, a body and a head
                top = Hb / 2 + hump_h - 0.1 * Hb + 0.1 * Hb
                fw, fd = W * rng.uniform(0.28, 0.36), Db * rng.uniform(0.55, 0.8)
                fh, hh = Hb * rng.uniform(*_FLASH_H), Hb * rng.uniform(0.3, 0.45)
                flash_mat = materials.plastic(rng, dark=True)
                parts.append(box_part("flash", (fd, fh, fw), flash_mat, centre=(-Db * 0.45, top + fh / 2, lens_z),
                                      radius=0.08 * fw))
                parts.append(box_part("flash_head", (fd * 1.25, hh, fw * 1.1), flash_mat,
                                      centre=(-Db * 0.45 + 0.1 * fd, top + fh + hh / 2 - 0.02 * Hb, lens_z),
                                      radius=0.08 * fw))
    else:
        if rng.random() < 0.6:  # pop-up flash housing
            parts.append(box_part("flash", (Db * 0.6, Hb * 0.12, W * 0.25), body_mat,
                                  centre=(-Db * 0.45, Hb / 2 + 0.04 * Hb, -W * 0.28), radius=0.02 * W))
    lens_mat = materials.plastic(rng, dark=True) if rng.random() < 0.8 else materials.metal(rng)
    lens_mat = Material(lens_mat.base_color, lens_mat.metallic, lens_mat.roughness,
                        materials.ring_texture(rng, lens_mat.base_color))
    # Interchangeable lenses sit low, their barrel near the bottom of the body (as on most DSLRs).
    lens_y = -(Hb / 2 - lens_r) - Hb * rng.uniform(0.0, _LENS_DROP) if style != "compact" else 0.0
    barrel, glass = _lens(rng, lens_r, lens_len, 0.0, lens_mat, int(rng.integers(2, 5)))
    for p in (barrel, glass):
        p.vertices = p.vertices + np.array([-0.05 * Db, lens_y, lens_z])
        parts.append(p)
    # shutter button
    btn = lathe_part("button", np.array([[0.0, 0.0], [0.045 * W, 0.0], [0.045 * W, 0.06 * Hb], [0.0, 0.06 * Hb]]),
                     materials.metal(rng), 16, trans=(-0.35 * Db, Hb / 2 - 0.01 * Hb, -W * 0.33))
    parts.append(btn)
    params = dict(width=W, height=Hb, depth=Db, lens_radius=lens_r, lens_length=lens_len)
    return Shape("camera", style, parts, params)
