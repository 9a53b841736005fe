"""Procedural materials and textures: ceramic, metal, plastic and glass looks, labels, keyboards.

Textures are (H, W, 3) uint8 RGB images drawn with OpenCV; they travel inside the instance's
model.glb as PBR base-colour textures. All randomness comes from the ``rng`` passed in.
"""

from __future__ import annotations

import colorsys

import cv2
import numpy as np

from datagen.shapes.base import Material

TEX = 256  # texture side in pixels: enough for a 640 x 480 frame, small on disk

_WORDS = ("AQUA", "COLA", "BREW", "FRESH", "NOVA", "PURE", "ZEST", "MILK", "SODA", "TONIC", "VITA", "OLIO",
          "BEAN", "CORN", "SOUP", "PEAS", "ROSSO", "BLANC", "LAGER", "SPRING", "ORGANIC", "CLASSIC")


def random_color(rng: np.random.Generator, sat: tuple[float, float] = (0.3, 0.9),
                 val: tuple[float, float] = (0.3, 0.95)) -> tuple[float, float, float]:
    h = rng.random()
    s = rng.uniform(*sat)
    v = rng.uniform(*val)
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h, s, v))


def ceramic(rng: np.random.Generator, texture: np.ndarray | None = None) -> Material:
    white = rng.random() < 0.35
    color = (rng.uniform(0.85, 0.97),) * 3 if white else random_color(rng, (0.2, 0.8), (0.4, 0.95))
    return Material(tuple(color), metallic=0.0, roughness=float(rng.uniform(0.15, 0.45)), texture=texture)


def metal(rng: np.random.Generator, tint: bool = False) -> Material:
    base = random_color(rng, (0.1, 0.5), (0.5, 0.9)) if tint else (rng.uniform(0.6, 0.9),) * 3
    return Material(tuple(float(c) for c in base), metallic=float(rng.uniform(0.7, 1.0)),
                    roughness=float(rng.uniform(0.2, 0.5)))


def plastic(rng: np.random.Generator, dark: bool = False) -> Material:
    color = (rng.uniform(0.03, 0.2),) * 3 if dark else random_color(rng)
    return Material(tuple(float(c) for c in color), metallic=0.0, roughness=float(rng.uniform(0.35, 0.8)))


def glass(rng: np.random.Generator) -> Material:
    # Opaque stand-in for glass: tinted green/brown/clear, glossy.
    tint = rng.choice(3)
    color = [(0.15, 0.45, 0.2), (0.4, 0.22, 0.08), (0.75, 0.82, 0.85)][tint]
    color = tuple(float(np.clip(c + rng.normal(0, 0.05), 0, 1)) for c in color)
    return Material(color, metallic=0.1, roughness=float(rng.uniform(0.05, 0.2)))


MATERIAL_KINDS = {"ceramic": ceramic, "metal": metal, "plastic": plastic, "glass": glass}  # name -> (rng) -> Material


def _bgr(c) -> tuple[int, int, int]:
    return tuple(int(255 * x) for x in c[::-1])


def _text(img: np.ndarray, rng: np.random.Generator, org: tuple[int, int], scale: float, color) -> None:
    word = str(rng.choice(_WORDS))
    cv2.putText(img, word, org, cv2.FONT_HERSHEY_DUPLEX, scale, _bgr(color), thickness=max(1, int(2 * scale)),
                lineType=cv2.LINE_AA)


def label_texture(rng: np.random.Generator, body_color, v_lo: float, v_hi: float) -> np.ndarray:
    """A wrap-around label between texture rows v_lo..v_hi (v = 0 at the bottom of the profile).

    Outside the label the texture is the body colour, so one texture carries body and label.
    """
    img = np.empty((TEX, TEX, 3), np.uint8)
    img[:] = _bgr(body_color)
    y0, y1 = int((1 - v_hi) * TEX), int((1 - v_lo) * TEX)  # image rows run top -> bottom
    if y1 - y0 >= 4:
        bg = random_color(rng, (0.2, 1.0), (0.5, 1.0))
        img[y0:y1] = _bgr(bg)
        ink = random_color(rng, (0.5, 1.0), (0.05, 0.5))
        h = y1 - y0
        for _ in range(int(rng.integers(1, 4))):  # stripes
            a = y0 + int(rng.integers(0, h))
            cv2.rectangle(img, (0, a), (TEX, min(y1 - 1, a + int(rng.integers(1, max(2, h // 6))))),
                          _bgr(random_color(rng)), -1)
        for k in range(2):  # the brand twice around the label
            _text(img, rng, (int(10 + k * TEX / 2 + rng.integers(0, 20)), y0 + int(h * rng.uniform(0.45, 0.8))),
                  float(np.clip(h / 60, 0.3, 1.2)), ink)
        if rng.random() < 0.6:  # a logo disc
            cx, cy = int(rng.integers(20, TEX - 20)), y0 + h // 2
            cv2.circle(img, (cx, cy), max(2, h // 5), _bgr(random_color(rng)), -1, lineType=cv2.LINE_AA)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def print_texture(rng: np.random.Generator, body_color) -> np.ndarray:
    """A ceramic print: plain, bands, dots or a word on the side."""
    img = np.empty((TEX, TEX, 3), np.uint8)
    img[:] = _bgr(body_color)
    kind = rng.choice(["plain", "bands", "dots", "word"])
    ink = random_color(rng)
    if kind == "bands":
        for _ in range(int(rng.integers(1, 4))):
            a = int(rng.integers(TEX // 8, TEX - TEX // 8))
            cv2.rectangle(img, (0, a), (TEX, a + int(rng.integers(3, 20))), _bgr(ink), -1)
    elif kind == "dots":
        step = int(rng.integers(16, 40))
        for y in range(step // 2, TEX, step):
            for x in range(step // 2, TEX, step):
                cv2.circle(img, (x, y), step // 5, _bgr(ink), -1, lineType=cv2.LINE_AA)
    elif kind == "word":
        _text(img, rng, (int(rng.integers(5, 60)), TEX // 2), 1.0, ink)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def keyboard_texture(rng: np.random.Generator, deck_color, rows: int = 6, cols: int = 14) -> np.ndarray:
    """A keyboard deck seen from above: key grid in the back 60 %, touchpad in front.

    Texture u runs along the laptop's width (z), v from the front edge (0) to the hinge (1).
    """
    img = np.empty((TEX, TEX, 3), np.uint8)
    img[:] = _bgr(deck_color)
    key = (rng.uniform(0.02, 0.15),) * 3 if rng.random() < 0.7 else (rng.uniform(0.75, 0.95),) * 3
    top, bottom = int(0.04 * TEX), int(0.58 * TEX)
    left, right = int(0.05 * TEX), int(0.95 * TEX)
    kh = (bottom - top) / rows
    kw = (right - left) / cols
    gap = max(1, int(0.12 * kw))
    for r in range(rows):
        y = int(top + r * kh)
        if r == rows - 1:  # space bar row
            cv2.rectangle(img, (left, y + gap), (int(left + 3 * kw) - gap, int(y + kh) - gap), _bgr(key), -1)
            cv2.rectangle(img, (int(left + 3.5 * kw), y + gap), (int(left + 9.5 * kw), int(y + kh) - gap),
                          _bgr(key), -1)
            cv2.rectangle(img, (int(left + 10 * kw), y + gap), (right - gap, int(y + kh) - gap), _bgr(key), -1)
            continue
        for c in range(cols):
            x = int(left + c * kw)
            cv2.rectangle(img, (x + gap, y + gap), (int(x + kw) - gap, int(y + kh) - gap), _bgr(key), -1)
    pad = tuple(float(np.clip(c * 0.85, 0, 1)) for c in deck_color)
    cv2.rectangle(img, (int(0.36 * TEX), int(0.64 * TEX)), (int(0.64 * TEX), int(0.94 * TEX)), _bgr(pad), -1)
    # the texture's top row is v = 1 (hinge); flip so that v = 0 is the front edge
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def screen_texture(rng: np.random.Generator) -> np.ndarray:
    """A screen: off (near black) or showing a desktop with a few windows."""
    img = np.zeros((TEX, TEX, 3), np.uint8)
    if rng.random() < 0.4:
        img[:] = int(rng.integers(5, 25))
        return img
    img[:] = _bgr(random_color(rng, (0.3, 0.8), (0.3, 0.8)))
    for _ in range(int(rng.integers(1, 4))):
        x0, y0 = int(rng.integers(0, TEX - 60)), int(rng.integers(0, TEX - 60))
        x1, y1 = x0 + int(rng.integers(40, 160)), y0 + int(rng.integers(40, 160))
        cv2.rectangle(img, (x0, y0), (x1, y1), (235, 235, 235), -1)
        cv2.rectangle(img, (x0, y0), (x1, y0 + 10), _bgr(random_color(rng)), -1)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def ring_texture(rng: np.random.Generator, base) -> np.ndarray:
    """Lens barrel: knurled rings and a coloured stripe, varying along v."""
    img = np.empty((TEX, TEX, 3), np.uint8)
    img[:] = _bgr(base)
    for _ in range(int(rng.integers(2, 5))):
        a = int(rng.integers(0, TEX - 20))
        b = a + int(rng.integers(6, 30))
        shade = tuple(float(np.clip(c * rng.uniform(0.4, 1.6), 0, 1)) for c in base)
        cv2.rectangle(img, (0, a), (TEX, b), _bgr(shade), -1)
        for x in range(0, TEX, 4):
            cv2.line(img, (x, a), (x, b), _bgr(tuple(c * 0.6 for c in shade)), 1)
    if rng.random() < 0.5:
        a = int(rng.integers(0, TEX - 4))
        cv2.rectangle(img, (0, a), (TEX, a + 3), _bgr(random_color(rng, (0.8, 1), (0.7, 1))), -1)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
