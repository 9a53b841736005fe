"""Mugs: straight, tapered and barrel bodies with wall thickness, and C, D or ear-shaped handles.

Built in metres, y up, the body's symmetry axis on y (x = z = 0), the handle on +x in the
z = 0 plane. ``Shape.body_axis_x`` (0 here) feeds SPD's mug frame (T0, s0) after normalisation.
"""

from __future__ import annotations

import numpy as np

from datagen import materials
from datagen.shapes.base import Material, Shape, arc, lathe_part, make_part, tube_sweep

STYLES = ("straight", "tapered", "barrel")
HANDLES = ("C", "D", "ear")


def _radius_fn(style: str, R: float, H: float, rng: np.random.Generator):
    if style == "straight":
        return lambda y: np.full_like(np.asarray(y, float), R)
    if style == "tapered":
        k = rng.uniform(0.08, 0.22)  # the top is wider than the bottom by 2k R
        return lambda y: R * (1 - k + 2 * k * np.asarray(y) / H)
    k = rng.uniform(0.04, 0.1)
    return lambda y: R * (1 - k + k * np.sin(np.pi * np.asarray(y) / H) * 1.6)


def generate(rng: np.random.Generator) -> Shape:
    style = str(rng.choice(STYLES))
    handle = str(rng.choice(HANDLES, p=[0.45, 0.4, 0.15]))
    H = rng.uniform(0.075, 0.11)
    R = H * rng.uniform(0.38, 0.5)
    th = R * rng.uniform(0.05, 0.11)
    floor = H * rng.uniform(0.05, 0.1)
    radius = _radius_fn(style, R, H, rng)

    ys = np.linspace(0.0, H, 24)
    r_out = radius(ys)
    fil = min(th, 0.1 * R)
    rim = arc(((r_out[-1] - th / 2), H), th / 2, 0.0, np.pi, 7)[1:-1]
    ys_in = np.linspace(H, floor, 20)
    r_in = radius(ys_in) - th
    profile = np.concatenate([
        [[0.0, 0.0], [r_out[0] - fil, 0.0]],
        np.stack([r_out, ys], 1)[1:],
        rim,
        np.stack([r_in, ys_in], 1),
        [[0.0, floor]],
    ])
    body_kind = rng.random()
    if body_kind < 0.75:
        mat = materials.ceramic(rng)
        mat = Material(mat.base_color, mat.metallic, mat.roughness, materials.print_texture(rng, mat.base_color))
        v = np.clip(profile[:, 1] / H, 0, 1)
    else:
        mat, v = (materials.metal(rng, tint=True) if body_kind < 0.9 else materials.plastic(rng)), None
    parts = [lathe_part("body", profile, mat, 48, v_coords=v)]

    # Handle: a tube in the z = 0 plane whose ends sink into the wall.
    y_top = H * rng.uniform(0.72, 0.88)
    y_bot = H * rng.uniform(0.12, 0.3) if handle != "ear" else H * rng.uniform(0.35, 0.5)
    reach = R * (rng.uniform(0.55, 0.95) if handle != "ear" else rng.uniform(0.4, 0.6))
    tube_r = R * rng.uniform(0.07, 0.12)
    x0 = lambda y: float(radius(y)) - th / 2  # noqa: E731 - wall mid-surface
    if handle == "D":
        corner = min(0.35 * (y_top - y_bot), 0.5 * reach)
        xo = x0((y_top + y_bot) / 2) + reach
        top = np.stack([np.linspace(x0(y_top), xo - corner, 8), np.full(8, y_top)], 1)
        c1 = arc((xo - corner, y_top - corner), corner, np.pi / 2, 0.0, 6)[1:]
        side = np.stack([np.full(6, xo), np.linspace(y_top - corner, y_bot + corner, 6)], 1)[1:]
        c2 = arc((xo - corner, y_bot + corner), corner, 0.0, -np.pi / 2, 6)[1:]
        bot = np.stack([np.linspace(xo - corner, x0(y_bot), 8), np.full(8, y_bot)], 1)[1:]
        path2 = np.concatenate([top, c1, side, c2, bot])
    else:
        yc = (y_top + y_bot) / 2
        ry = (y_top - y_bot) / 2
        xc = x0(yc)
        a = np.linspace(np.pi / 2, -np.pi / 2, 25)
        path2 = np.stack([xc + reach * np.cos(a), yc + ry * np.sin(a)], 1)
        path2[0, 0], path2[-1, 0] = x0(y_top), x0(y_bot)
    path = np.concatenate([path2, np.zeros((len(path2), 1))], 1)
    flat = rng.uniform(0.6, 1.0)  # handles are often flatter across z than along the path
    hv, hf = tube_sweep(path, tube_r, 12, section_scale=(flat, 1.0 / flat))
    hmat = Material(mat.base_color, mat.metallic, mat.roughness, None)
    parts.append(make_part("handle", hv, hf, hmat))
    params = dict(height=H, radius=R, thickness=th, handle=handle, reach=reach, tube_radius=tube_r)
    return Shape("mug", f"{style}-{handle}", parts, params, body_axis_x=0.0)
