"""Teapots (HouseCat6D's category): round, squat and tall bodies with a lid and knob, a spout on -x
and a handle on +x.

Built in metres, y up, the body's axis on y, spout and handle in the z = 0 plane. No symmetry: the
spout and the handle fix the heading.
"""

from __future__ import annotations

import numpy as np

from datagen import materials
from datagen.shapes.base import Material, Shape, lathe_part, make_part, tube_sweep

STYLES = ("round", "squat", "tall")


def _body_profile(style: str, R: float, H: float) -> tuple[np.ndarray, np.ndarray]:
    """(r, y) samples of the outer wall, bottom to shoulder, and the wall's radius function."""
    t = np.linspace(0.0, 1.0, 28)
    if style == "round":
        r = R * np.sqrt(np.clip(np.sin(np.pi * (0.08 + 0.84 * t)), 0, None)) * (1.0 - 0.08 * t)
    elif style == "squat":
        r = R * (0.75 + 0.25 * np.sin(np.pi * np.clip(t * 1.15, 0, 1))) * (1.0 - 0.3 * t**3)
    else:
        r = R * (0.85 + 0.15 * np.sin(np.pi * t)) * (1.0 - 0.25 * t**2)
    return np.stack([r, t * H], 1), r


def generate(rng: np.random.Generator) -> Shape:
    style = str(rng.choice(STYLES))
    R = rng.uniform(0.05, 0.085)  # the body's widest radius
    H = R * {"round": rng.uniform(1.4, 1.7), "squat": rng.uniform(1.0, 1.25), "tall": rng.uniform(1.8, 2.3)}[style]
    wall, rad = _body_profile(style, R, H)
    r_top = float(rad[-1])
    foot = min(0.7 * float(rad[0]) + 0.2 * R, 0.9 * R)
    profile = np.concatenate([[[0.0, 0.0], [foot, 0.0]], wall[1:], [[r_top * 0.96, H], [0.0, H]]])
    body_mat = materials.ceramic(rng) if rng.random() < 0.7 else materials.metal(rng, tint=rng.random() < 0.5)
    if body_mat.metallic < 0.5 and rng.random() < 0.6:
        body_mat = Material(body_mat.base_color, body_mat.metallic, body_mat.roughness,
                            materials.print_texture(rng, body_mat.base_color))
    v = np.clip(profile[:, 1] / H, 0, 1) if body_mat.texture is not None else None
    parts = [lathe_part("body", profile, body_mat, 48, v_coords=v)]

    # Lid: a low dome on the opening, with a knob.
    lid_r = r_top * rng.uniform(0.9, 1.0)
    lid_h = H * rng.uniform(0.06, 0.12)
    th = np.linspace(0.0, np.pi / 2, 10)
    lid_profile = np.concatenate([[[0.0, H - 0.004]], np.stack([lid_r * np.cos(th), H + lid_h * np.sin(th)], 1)])
    lid_profile[-1, 0] = 0.0
    lid_mat = Material(body_mat.base_color, body_mat.metallic, body_mat.roughness, None)
    parts.append(lathe_part("lid", lid_profile, lid_mat, 40))
    knob_r = R * rng.uniform(0.1, 0.18)
    knob_h = H * rng.uniform(0.06, 0.1)
    ang = np.linspace(-np.pi / 2, np.pi / 2, 9)
    knob = np.stack([knob_r * np.cos(ang), H + 0.8 * lid_h + knob_h / 2 * (1 + np.sin(ang))], 1)
    knob[[0, -1], 0] = 0.0
    parts.append(lathe_part("knob", knob, lid_mat, 24))

    # Spout on -x: a tapering tube from low on the wall, rising outwards.
    y0 = H * rng.uniform(0.2, 0.35)
    x0 = -float(np.interp(y0, wall[:, 1], wall[:, 0])) + 0.01
    reach = R * rng.uniform(0.7, 1.1)
    rise = H * rng.uniform(0.55, 0.8)
    s = np.linspace(0.0, 1.0, 14)
    path = np.stack([x0 - reach * s, y0 + rise * (1 - (1 - s) ** 2), np.zeros_like(s)], 1)
    radii = R * (rng.uniform(0.16, 0.22) * (1 - s) + rng.uniform(0.06, 0.09) * s)
    sv, sf = tube_sweep(path, radii, 14)
    parts.append(make_part("spout", sv, sf, lid_mat))

    # Handle on +x: a C-shaped tube from the shoulder to the lower wall.
    y_top = H * rng.uniform(0.75, 0.9)
    y_bot = H * rng.uniform(0.2, 0.35)
    xw = lambda y: float(np.interp(y, wall[:, 1], wall[:, 0])) - 0.004  # noqa: E731 - just inside the wall
    yc, ry = (y_top + y_bot) / 2, (y_top - y_bot) / 2
    hreach = R * rng.uniform(0.45, 0.75)
    a = np.linspace(np.pi / 2, -np.pi / 2, 21)
    path2 = np.stack([xw(yc) + hreach * np.cos(a), yc + ry * np.sin(a)], 1)
    path2[0, 0], path2[-1, 0] = xw(y_top), xw(y_bot)
    hpath = np.concatenate([path2, np.zeros((len(path2), 1))], 1)
    hv, hf = tube_sweep(hpath, R * rng.uniform(0.06, 0.1), 12, section_scale=(rng.uniform(0.6, 1.0), 1.0))
    parts.append(make_part("handle", hv, hf, lid_mat))
    params = dict(height=H, radius=R, spout_reach=reach, handle_reach=hreach, lid_height=lid_h)
    return Shape("teapot", style, parts, params)
