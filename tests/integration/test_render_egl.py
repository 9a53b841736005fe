"""The EGL path (a GPU's OpenGL) against the OSMesa reference: the same frames, geometry within a pixel's edge.

Runs where NVIDIA's EGL driver and a GPU are present, and is skipped elsewhere. The platform is chosen once per
process before pyrender is imported (datagen/gl_context.py), so the EGL shard renders in a subprocess; the reference
is the session's OSMesa shard of configs/tiny.yaml. Colour differs between rasterisers (multisampling, shading
precision), so it is compared loosely; depth, instance masks and NOCS maps must agree but for edge pixels.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from common.configtools import to_dict


def _egl_gpu() -> bool:
    if shutil.which("nvidia-smi") is None:
        return False
    out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    return "libEGL_nvidia" in out


pytestmark = pytest.mark.skipif(not _egl_gpu(), reason="needs NVIDIA's EGL driver and a GPU")


def test_egl_frames_match_the_osmesa_frames(tiny_config, tiny_dataset, tmp_path: Path) -> None:
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump({"data": to_dict(tiny_config)}))
    out = tmp_path / "egl"
    env = dict(os.environ, PYOPENGL_PLATFORM="egl")
    code = ("import sys; from datagen.dataset_config import load_dataset_config; from datagen.shard_writer import "
            "render_shard; render_shard(load_dataset_config(sys.argv[1]), shard=0, num_shards=1, out=sys.argv[2])")
    subprocess.run([sys.executable, "-c", code, str(cfg), str(out)], check=True, env=env,
                   cwd=Path(__file__).resolve().parents[2])
    prefixes = [n for split in ("train", "val") for n in (tiny_dataset / f"{split}_list.txt").read_text().split()]
    assert prefixes
    for prefix in prefixes:
        ref = {k: cv2.imread(str(tiny_dataset / f"{prefix}_{k}.png"), cv2.IMREAD_UNCHANGED)
               for k in ("color", "depth", "mask", "coord")}
        got = {k: cv2.imread(str(out / f"{prefix}_{k}.png"), cv2.IMREAD_UNCHANGED) for k in ref}
        for k in ref:
            assert got[k] is not None and got[k].shape == ref[k].shape, (prefix, k)
        edge = cv2.dilate((cv2.Canny(ref["mask"].astype(np.uint8), 0, 0) > 0).astype(np.uint8), np.ones((3, 3)))
        inner = edge == 0
        assert (ref["mask"] == got["mask"])[inner].mean() > 0.999, prefix
        dz = np.abs(ref["depth"].astype(np.int32) - got["depth"].astype(np.int32))
        assert (dz <= 1)[inner & (ref["depth"] > 0)].mean() > 0.99, prefix  # millimetres
        dn = np.abs(ref["coord"].astype(np.int32) - got["coord"].astype(np.int32)).max(-1)
        assert (dn <= 2)[inner & (ref["mask"] < 255)].mean() > 0.99, prefix
        dc = np.abs(ref["color"].astype(np.int32) - got["color"].astype(np.int32))
        assert dc.mean() < 8, prefix
