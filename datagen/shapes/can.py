"""Cans: soda, food and slim energy-drink styles; closed metal cylinders with printed or paper labels.

Built in metres, y up, axis on y. Soda and slim cans taper into a neck at the top and a dome
at the bottom; food cans have rolled rims and ribbed walls.
"""

from __future__ import annotations

import numpy as np

from datagen import materials
from datagen.shapes.base import Material, Shape, lathe_part

STYLES = ("soda", "food", "slim")
_P = (0.5, 0.32, 0.18)


def generate(rng: np.random.Generator) -> Shape:
    style = str(rng.choice(STYLES, p=_P))
    if style == "soda":
        H, ratio = rng.uniform(0.11, 0.135), rng.uniform(1.65, 2.0)  # height, height / diameter
    elif style == "food":
        H, ratio = rng.uniform(0.08, 0.13), rng.uniform(1.1, 1.5)
    else:
        H, ratio = rng.uniform(0.14, 0.17), rng.uniform(2.4, 3.0)
    R = H / ratio / 2
    ys = np.linspace(0.0, H, 48)
    t = ys / H
    r = np.full_like(ys, R)
    if style in ("soda", "slim"):
        neck = rng.uniform(0.06, 0.11)
        r_top = R * rng.uniform(0.8, 0.9)
        r = np.where(t > 1 - neck, R + (r_top - R) * np.clip((t - (1 - neck)) / neck, 0, 1) ** 0.7, r)
        foot = rng.uniform(0.03, 0.06)
        r = np.where(t < foot, R * (0.85 + 0.15 * np.sqrt(np.clip(t / foot, 0, 1))), r)
    else:
        ribs = int(rng.integers(0, 4))
        if ribs:
            mid = (t > 0.12) & (t < 0.88)
            r = np.where(mid, R * (1 - 0.012 * np.abs(np.sin(np.pi * ribs * 2 * (t - 0.12) / 0.76))), r)
        rim = 0.025
        r = np.where((t < rim) | (t > 1 - rim), R * 1.03, r)
    lid_depth = H * rng.uniform(0.01, 0.025)
    inner = r[-1] * 0.9
    profile = np.concatenate([
        [[0.0, H * 0.02]],  # domed bottom
        np.stack([r, ys], 1),
        [[inner, H], [inner, H - lid_depth], [0.0, H - lid_depth]],
    ])
    v = np.clip(profile[:, 1] / H, 0, 1)
    base = materials.metal(rng, tint=rng.random() < 0.3)
    if style == "food":
        lo, hi = 0.06, 0.94  # a paper label between the rims
    else:
        lo, hi = 0.08 if style == "soda" else 0.05, 0.9  # printed on the metal
    tex = materials.label_texture(rng, base.base_color, lo, hi)
    mat = Material(base.base_color, base.metallic if style == "food" else 0.5, base.roughness, tex)
    parts = [lathe_part("body", profile, mat, 40, v_coords=v)]
    params = dict(height=H, radius=R, aspect=ratio)
    return Shape("can", style, parts, params)
