"""Bowls: shallow, standard, deep and footed styles with real wall thickness and a rounded rim.

Built in metres, y up, opening upwards. The profile is one closed loop (outer bottom, outer
wall, rim, inner wall, inner bottom), so the solid is watertight.
"""

from __future__ import annotations

import numpy as np

from datagen import materials
from datagen.shapes.base import Material, Shape, arc, lathe_part

STYLES = ("shallow", "standard", "deep", "footed")


def generate(rng: np.random.Generator) -> Shape:
    style = str(rng.choice(STYLES))
    D = rng.uniform(0.11, 0.2)
    R = D / 2
    ratio = {"shallow": (0.24, 0.32), "standard": (0.32, 0.42), "deep": (0.42, 0.52),
             "footed": (0.34, 0.46)}[style]
    h = D * rng.uniform(*ratio)
    th = D * rng.uniform(0.018, 0.04)
    r_base = R * rng.uniform(0.32, 0.5)
    q = rng.uniform(0.55, 0.9)  # wall curvature: < 1 bulges out like a hemisphere
    flare = rng.uniform(0.0, 0.06) if rng.random() < 0.4 else 0.0
    foot_h = h * rng.uniform(0.06, 0.12) if style == "footed" else h * rng.uniform(0.0, 0.03)
    r_foot = r_base * rng.uniform(0.85, 1.0)

    # Outer wall from the base circle to the rim: r grows like sin^q, y linear in t.
    t = np.linspace(0.0, 1.0, 20)
    wall_h = h - foot_h
    r_out = r_base + (R - r_base) * np.sin(t * np.pi / 2) ** q + flare * R * t ** 6
    y_out = foot_h + wall_h * t
    # Inner wall: the outer wall offset inwards along its normal by the thickness.
    dr, dy = np.gradient(r_out), np.gradient(y_out)
    n = np.stack([dy, -dr], 1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    inner = np.stack([r_out, y_out], 1) - th * n
    inner = inner[inner[:, 1] > foot_h + th]
    rim_c = (np.array([r_out[-1], y_out[-1]]) + inner[-1]) / 2
    rim_r = np.linalg.norm(np.array([r_out[-1], y_out[-1]]) - inner[-1]) / 2
    a0 = np.arctan2(y_out[-1] - rim_c[1], r_out[-1] - rim_c[0])
    rim = arc(rim_c, rim_r, a0, a0 + np.pi, 7)[1:-1]

    prof = []
    if style == "footed":
        prof += [[0.0, foot_h * 0.6], [r_foot * 0.8, foot_h * 0.6], [r_foot * 0.8, 0.0], [r_foot, 0.0]]
    else:
        prof += [[0.0, 0.0], [r_base * 0.95, 0.0]]
    profile = np.concatenate([np.array(prof), np.stack([r_out, y_out], 1), rim, inner[::-1],
                              [[0.0, inner[0, 1] if len(inner) else foot_h + th]]])
    profile[-1, 1] = max(profile[-1, 1], foot_h + th)
    profile[-2:, 1] = np.maximum(profile[-2:, 1], foot_h + th)

    kind = rng.choice(["ceramic", "plastic", "metal"], p=[0.6, 0.25, 0.15])
    if kind == "ceramic":
        mat = materials.ceramic(rng)
        mat = Material(mat.base_color, mat.metallic, mat.roughness, materials.print_texture(rng, mat.base_color))
    elif kind == "plastic":
        mat = materials.plastic(rng)
    else:
        mat = materials.metal(rng)
    v = profile[:, 1] / h
    parts = [lathe_part("body", profile, mat, 48, v_coords=np.clip(v, 0, 1) if mat.texture is not None else None)]
    params = dict(diameter=D, height=h, thickness=th, base_radius=r_base, curvature=q, foot=foot_h)
    return Shape("bowl", style, parts, params)
