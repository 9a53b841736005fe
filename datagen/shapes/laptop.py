"""Laptops: ultrabook, standard and thick styles, open at different lid angles.

Built in metres, y up, in the frame of the reference mean shape: the base lies flat with its
width along z and its depth along x, the hinge at the back (-x) and the lid rising from it and
leaning back towards -x. Keys and touchpad are a texture on the keyboard deck; the screen is a
textured panel on the lid's inner face.
"""

from __future__ import annotations

import numpy as np

from datagen import materials
from datagen.shapes.base import Material, Shape, box_part, rot_z

STYLES = ("ultrabook", "standard", "thick")


def generate(rng: np.random.Generator) -> Shape:
    style = str(rng.choice(STYLES))
    W = rng.uniform(0.30, 0.40)  # width along z
    Dp = W * rng.uniform(0.62, 0.74)  # depth along x
    tb = {"ultrabook": (0.010, 0.015), "standard": (0.016, 0.022), "thick": (0.022, 0.032)}[style]
    tb = rng.uniform(*tb)
    tl = tb * rng.uniform(0.3, 0.5)
    L = Dp * rng.uniform(0.9, 1.0)
    angle = np.radians(rng.uniform(92.0, 125.0))  # between base and lid
    shell = materials.metal(rng) if rng.random() < 0.5 else materials.plastic(rng, dark=rng.random() < 0.6)
    radius = tb * 0.3

    parts = [box_part("base", (Dp, tb, W), shell, centre=(0.0, tb / 2, 0.0), radius=radius)]
    deck = Material(shell.base_color, shell.metallic, shell.roughness,
                    materials.keyboard_texture(rng, shell.base_color))
    inset = 0.012
    # uv: u along z, v from the front edge (+x, v = 0) to the hinge (v = 1)
    parts.append(box_part("keyboard", (Dp - 2 * inset, 0.002, W - 2 * inset), deck,
                          centre=(0.0, tb + 0.0005, 0.0), uv_axes=(2, 0), flip_v=True))

    # Lid: built lying along +x from the hinge, then rotated about the hinge axis (parallel to z).
    hinge = np.array([-Dp / 2, tb, 0.0])
    R = rot_z(angle)
    lid_centre = hinge + R @ np.array([L / 2, tl / 2 + 0.001, 0.0])
    parts.append(box_part("lid", (L, tl, W), shell, centre=lid_centre, radius=tl * 0.3, rot=R))
    # The screen faces the keyboard: the lid's -y side before rotation.
    screen = Material((0.05, 0.05, 0.06), 0.0, 0.15, materials.screen_texture(rng))
    bezel = 0.012
    scr_centre = hinge + R @ np.array([L / 2 + bezel / 2, -0.0005, 0.0])
    parts.append(box_part("screen", (L - 3 * bezel, 0.002, W - 2 * bezel), screen, centre=scr_centre, rot=R,
                          uv_axes=(2, 0)))
    params = dict(width=W, depth=Dp, base_thickness=tb, lid_length=L, lid_angle_deg=float(np.degrees(angle)))
    return Shape("laptop", style, parts, params)
