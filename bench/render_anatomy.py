"""Where a frame's rendering time goes: the colour pass taken apart, its fragment count, and the encoders.

    .venv/bin/python bench/render_anatomy.py                    # configs/default.yaml, 30 frames, 1 llvmpipe thread
    .venv/bin/python bench/render_anatomy.py --frames 60 --lp-threads 2

The colour pass of each frame is rendered again six ways (ms a frame, the mean):
  full            as the frame renders it;
  room / objects  the props alone, the objects (and distractors) alone;
  none            nothing visible (clear, read-back and pyrender's Python);
  scissor         the full pass with a 1 x 1 scissor: vertex shading, clipping and set-up, hardly a fragment;
then a GL_SAMPLES_PASSED query counts the fragments that pass the depth test (the ones shaded) in the full
pass and the objects-alone pass, beside the frame's pixels and its visible object pixels (the overdraw).
Last, each file's encoder on the same frames (ms a frame, one thread, nothing else running).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(REPO / "configs" / "default.yaml"))
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--lp-threads", type=int, default=1, help="llvmpipe's threads (LP_NUM_THREADS)")
    args = p.parse_args()
    os.environ["LP_NUM_THREADS"] = str(args.lp_threads)  # read when the GL context is made

    import numpy as np

    from datagen import nocs_io
    from datagen.dataset_config import load_dataset_config
    from datagen.frame_maker import FrameMaker
    from datagen.gl_context import GL  # PyOpenGL's GL, on the platform datagen.gl_context chose
    from datagen.scene import layout_index, sample_view

    cfg = load_dataset_config(args.config)
    maker = FrameMaker(cfg, splits=["train"])
    r = maker.renderer
    modes = ("full", "room", "objects", "none", "scissor")
    ms = dict.fromkeys(modes, 0.0)
    passed = {"full": 0, "objects": 0}
    visible, frames = 0, []

    def show(mode: str) -> None:
        r._show(colour=True)
        room = r._room_mesh
        for n in r._nodes:  # objects: the colour meshes and the distractors (the NOCS meshes stay hidden)
            if n.mesh is not room and n.mesh not in r._nocs_meshes:
                n.mesh.is_visible = mode not in ("room", "none")
        if room is not None:
            room.is_visible = mode not in ("objects", "none")

    def gl(fn):
        r._r._platform.make_current()
        try:
            return fn()
        finally:
            r._r._platform.make_uncurrent()

    def counted(mode: str) -> int:
        show(mode)
        q = gl(lambda: int(np.ravel(GL.glGenQueries(1))[0]))
        gl(lambda: GL.glBeginQuery(GL.GL_SAMPLES_PASSED, q))
        r._pass("colour")
        buf = np.zeros(1, np.uint32)
        gl(lambda: (GL.glEndQuery(GL.GL_SAMPLES_PASSED), GL.glGetQueryObjectuiv(q, GL.GL_QUERY_RESULT, buf),
                    GL.glDeleteQueries(1, [q])))
        return int(buf[0])

    warm = 2
    for i in range(args.frames + warm):
        layout = maker.layout("train", layout_index(i, cfg.scene.frames_per_layout))
        view = sample_view(cfg, layout, i, maker.intr)
        res = r.render(layout, view, maker.metas)
        for mode in modes:
            show("full" if mode == "scissor" else mode)
            if mode == "scissor":
                gl(lambda: (GL.glEnable(GL.GL_SCISSOR_TEST), GL.glScissor(0, 0, 1, 1)))
            t = time.perf_counter()
            r._pass("colour")
            dt = time.perf_counter() - t
            if mode == "scissor":
                gl(lambda: GL.glDisable(GL.GL_SCISSOR_TEST))
            if i >= warm:
                ms[mode] += 1e3 * dt / args.frames
        if i >= warm:
            for mode in passed:
                passed[mode] += counted(mode)
            visible += int((res.inst > 0).sum())
            frames.append(maker.make("train", i)[0])
        r._show(colour=True)
    r.close()

    h, w = maker.intr.height, maker.intr.width
    print(f"{args.frames} frames of {Path(args.config).name}, {w} x {h}, LP_NUM_THREADS={args.lp_threads}\n")
    print("| colour pass, rendered as | ms a frame |\n|---|---|")
    for mode in modes:
        print(f"| {mode} | {ms[mode]:.1f} |")
    n = args.frames
    print(f"\nfragments shaded a frame: full pass {passed['full'] // n} for {w * h} pixels "
          f"({passed['full'] / n / (w * h):.2f} x); objects alone {passed['objects'] // n} for "
          f"{visible // n} visible object pixels ({passed['objects'] / max(visible, 1):.2f} x)")

    enc = {"color.png": lambda f: nocs_io._png(f.color[:, :, ::-1], cfg.output.png_compression, rle=True),
           "coord.png": lambda f: nocs_io._png(f.coord[:, :, ::-1], cfg.output.png_compression, rle=True),
           "depth.png": lambda f: nocs_io._png(f.depth_mm, cfg.output.png_compression),
           "mask.png": lambda f: nocs_io._png(f.mask, cfg.output.png_compression, rle=True),
           "gt_info.json": lambda f: json.dumps(f.gt_info, indent=1, sort_keys=True).encode(),
           "label.pkl": lambda f: pickle.dumps(f.label, protocol=2),
           "all (encode_frame)": lambda f: nocs_io.encode_frame(f, cfg.output.png_compression)}
    print("\n| file | encoding, ms a frame |\n|---|---|")
    for name, fn in enc.items():
        t = time.perf_counter()
        for f in frames:
            fn(f)
        print(f"| {name} | {1e3 * (time.perf_counter() - t) / len(frames):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
