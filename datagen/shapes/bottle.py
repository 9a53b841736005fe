"""Bottles: wine, water, soda and beer styles; a closed glass/plastic body with label, and a cap.

Built in metres, y up, the body axis on y; the label lives in the body's texture (v = height).
"""

from __future__ import annotations

import numpy as np

from datagen import materials
from datagen.shapes.base import Material, Shape, arc, lathe_part, smoothstep

STYLES = ("wine", "water", "soda", "beer")
#            body r / height  shoulder start  shoulder len  neck r / body r  height (m)
_RANGES = {
    "wine": ((0.115, 0.14), (0.55, 0.64), (0.10, 0.16), (0.28, 0.34), (0.26, 0.33)),
    "water": ((0.15, 0.19), (0.58, 0.72), (0.12, 0.20), (0.36, 0.46), (0.18, 0.30)),
    "soda": ((0.15, 0.19), (0.52, 0.64), (0.16, 0.24), (0.30, 0.40), (0.20, 0.32)),
    "beer": ((0.14, 0.17), (0.50, 0.60), (0.12, 0.18), (0.30, 0.36), (0.20, 0.26)),
}


def generate(rng: np.random.Generator) -> Shape:
    style = str(rng.choice(STYLES))
    rr, ss, sl, nr, hh = _RANGES[style]
    H = rng.uniform(*hh)
    R = H * rng.uniform(*rr)
    y_sh = H * rng.uniform(*ss)
    L_sh = H * rng.uniform(*sl)
    r_neck = R * rng.uniform(*nr)
    waist = rng.uniform(0.0, 0.08) if style == "soda" else 0.0
    cap_h = H * rng.uniform(0.04, 0.07)
    neck_top = H - (0.0 if style == "wine" else cap_h * 0.6)

    # Outer profile from the bottom centre up to the mouth, then closed across the top.
    fillet = R * rng.uniform(0.08, 0.2)
    prof = [np.array([[0.0, 0.0], [R - fillet, 0.0]])]
    prof.append(arc((R - fillet, fillet), fillet, -np.pi / 2, 0.0, 6)[1:])
    ys = np.linspace(fillet, y_sh, 12)[1:]
    t = (ys - fillet) / max(y_sh - fillet, 1e-9)
    prof.append(np.stack([R * (1 - waist * np.sin(np.pi * t) ** 2), ys], 1))
    ys = np.linspace(y_sh, y_sh + L_sh, 14)[1:]
    s = smoothstep((ys - y_sh) / L_sh)
    prof.append(np.stack([R + (r_neck - R) * s, ys], 1))
    prof.append(np.array([[r_neck, neck_top - 0.012 * H], [r_neck * 1.12, neck_top - 0.008 * H],
                          [r_neck * 1.12, neck_top], [0.0, neck_top]]))
    profile = np.concatenate(prof)

    body_mat = materials.glass(rng) if style in ("wine", "beer") or rng.random() < 0.3 else \
        materials.plastic(rng)
    lab_lo = rng.uniform(0.12, 0.25) * H
    lab_hi = min(y_sh, lab_lo + rng.uniform(0.2, 0.35) * H)
    tex = materials.label_texture(rng, body_mat.base_color, lab_lo / H, lab_hi / H)
    body_mat = Material(body_mat.base_color, body_mat.metallic, body_mat.roughness, tex)
    parts = [lathe_part("body", profile, body_mat, 40, v_coords=profile[:, 1] / H)]

    cap_r = r_neck * (1.18 if style != "wine" else 1.15)
    cap_lo = neck_top - cap_h if style != "wine" else neck_top - cap_h * 1.8
    cap_top = neck_top + (cap_h * 0.4 if style != "wine" else 0.002)
    cap_profile = np.array([[0.0, cap_lo], [cap_r, cap_lo], [cap_r, cap_top], [0.0, cap_top]])
    cap_mat = materials.metal(rng, tint=True) if style in ("wine", "beer") else materials.plastic(rng)
    parts.append(lathe_part("cap", cap_profile, cap_mat, 32))

    params = dict(height=H, radius=R, shoulder=y_sh, shoulder_len=L_sh, neck_radius=r_neck, waist=waist)
    return Shape("bottle", style, parts, params)
