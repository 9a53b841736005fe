"""One frame of a dataset config, made and written: ``FrameMaker`` (one per process: it owns a GL context).

``FrameMaker.make(split, index)`` samples the frame's layout (cached: ``scene.frames_per_layout``
consecutive frames share one) and view, renders it (render.py), puts in the background image and
the depth noise where the config asks for them, and labels it from the exact scene (datagen/labels.py);
``store`` encodes and writes it in the layout of nocs_io.py, in BOP's (bop.py) or both, as
``output.format`` says. A frame is a pure function of (config, seed, split, index), so its files
hold the same bytes whichever process makes it. Which frames a process makes: shard_writer.py.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from common.errors import UserError
from datagen import nocs_io
from datagen.dataset_config import DatasetConfig
from datagen.labels import make_labels
from datagen.library import MeshLibrary
from datagen.scene import STREAM_NOISE, Intrinsics, Layout, frame_rng, layout_index, sample_layout, sample_view


def frame_extras(cfg: DatasetConfig) -> tuple[str, ...]:
    """The optional files every frame of this config has."""
    out = []
    if cfg.output.float_nocs:
        out.append(nocs_io.FLOAT_NOCS_FILE)
    if cfg.noise.enabled and cfg.noise.keep_clean_depth:
        out.append(nocs_io.CLEAN_DEPTH_FILE)
    return tuple(out)


def no_instances(cfg: DatasetConfig, split: str) -> str:
    lib_split = cfg.library_split(split)
    return (f"mesh library {cfg.meshes} has no '{lib_split}' instances (make them with: "
            f"datagen meshes --split {lib_split} --out {cfg.meshes} ...)")


class FrameMaker:
    """Renders and labels frames of one dataset config; one per process (it owns a GL context)."""

    def __init__(self, cfg: DatasetConfig, library: MeshLibrary | None = None,
                 splits: list[str] | None = None):
        """splits: the splits this maker renders (default: every split of the config)."""
        from datagen.render import SceneRenderer

        self.cfg = cfg
        self.intr = Intrinsics.from_config(cfg.camera)
        self.library = library or MeshLibrary(cfg.meshes)
        splits = list(cfg.splits) if splits is None else splits
        unknown = [s for s in splits if s not in cfg.splits]
        if unknown:
            raise ValueError(f"splits {unknown} are not in the config (has {list(cfg.splits)})")
        self.pools = {s: self.library.instances(cfg.library_split(s), categories=cfg.category_set) for s in splits}
        for s, pool in self.pools.items():
            if not pool:
                raise UserError(no_instances(cfg, s))
        self.metas = {m.model_id: m for pool in self.pools.values() for m in pool}
        self.backgrounds = None
        if cfg.background.mode == "images":
            from datagen.backgrounds import list_backgrounds

            self.backgrounds = list_backgrounds(cfg.background.images)
        self.renderer = SceneRenderer(self.intr, cfg.camera.znear, cfg.camera.zfar, self.library)
        self._layouts: OrderedDict[tuple[str, int], Layout] = OrderedDict()
        self._bg_cache: OrderedDict[int, tuple] = OrderedDict()
        self._alone = None  # BOP's silhouettes (datagen.render.AloneRenderer), made when first needed
        self._bop_ids: dict[str, int] | None = None

    def close(self) -> None:
        """Releases the GL contexts."""
        self.renderer.close()
        if self._alone is not None:
            self._alone.close()
            self._alone = None

    def layout(self, split: str, index: int) -> Layout:
        """Layout ``index`` of ``split`` (cached: the frames of a folder share it)."""
        key = (split, index)
        if key not in self._layouts:
            n_bg = None if self.backgrounds is None else len(self.backgrounds)
            self._layouts[key] = sample_layout(self.cfg, split, index, self.pools[split],
                                               self.renderer.geometry, n_bg)
            while len(self._layouts) > 4:
                self._layouts.popitem(last=False)
        return self._layouts[key]

    def _background(self, k: int):
        from datagen.backgrounds import load_background

        if k not in self._bg_cache:
            rgb, dep = self.backgrounds[k]
            self._bg_cache[k] = load_background(rgb, dep, self.intr.width, self.intr.height)
            while len(self._bg_cache) > 8:
                self._bg_cache.popitem(last=False)
        return self._bg_cache[k]

    def make(self, split: str, index: int) -> tuple[nocs_io.FrameData, dict[str, float]]:
        """Frame ``index`` of ``split`` as FrameData, and the seconds each stage took."""
        from datagen.noise import apply_depth_noise

        if split not in self.pools:
            raise ValueError(f"split {split!r} is not one this maker renders ({list(self.pools)})")
        if not 0 <= index:
            raise ValueError(f"index must be >= 0, got {index}")
        cfg, intr = self.cfg, self.intr
        times: dict[str, float] = {}
        t = time.perf_counter()
        layout = self.layout(split, layout_index(index, cfg.scene.frames_per_layout))
        view = sample_view(cfg, layout, index, intr)
        times["scene_sample"] = time.perf_counter() - t
        res = self.renderer.render(layout, view, self.metas)
        times["scene_build"] = res.times.pop("scene")
        times.update(res.times)

        t = time.perf_counter()
        inst = res.inst
        objects = inst > 0
        color, depth_exact = res.color, res.depth
        background_name = None
        if self.backgrounds is not None:
            bg_rgb, bg_depth_mm = self._background(layout.background)
            background_name = self.backgrounds[layout.background][0].name
            color = np.where(objects[..., None], color, bg_rgb)
            if bg_depth_mm is None:
                bg_m = np.zeros_like(depth_exact)
            else:
                bg_m = bg_depth_mm.astype(np.float32) / 1000.0
            depth_exact = np.where(objects, depth_exact, bg_m).astype(np.float32)
        depth_written = depth_exact
        if cfg.noise.enabled:
            depth_written = apply_depth_noise(depth_exact, intr.fx, cfg.noise,
                                              frame_rng(cfg.seed, split, index, STREAM_NOISE), rgb=color,
                                              inst=np.where(objects, inst, 0))
        depth_mm = nocs_io.depth_to_mm(depth_written)
        mask = np.full(inst.shape, nocs_io.BACKGROUND_ID, dtype=np.uint8)
        mask[objects] = inst[objects]
        times["compose_noise"] = time.perf_counter() - t

        t = time.perf_counter()
        labels = make_labels(nocs_io.frame_name(split, index), intr, layout, view, res.inst, res.px_all,
                             res.bbox_all, res.handle, depth_mm, depth_exact, self.metas, self._sizes(layout),
                             cfg.output.handle_min_pixels, cfg.output.float_nocs, background_name)
        times["labels"] = time.perf_counter() - t
        frame = nocs_io.FrameData(
            color=np.ascontiguousarray(color, dtype=np.uint8), depth_mm=depth_mm, mask=mask, coord=res.nocs,
            meta=labels.meta, label=labels.label, gt_info=labels.gt_info, nocs_float=labels.nocs_float,
            depth_clean_mm=(nocs_io.depth_to_mm(depth_exact)
                            if nocs_io.CLEAN_DEPTH_FILE in frame_extras(cfg) else None))
        return frame, times

    def _sizes(self, layout: Layout) -> dict:
        """model_id -> the label's ``size`` (3,) of the category objects of a layout: 2 max |p| per axis
        of the model, mugs in SPD's mug frame (of the obj_models points, as SPD's preprocessing takes it)."""
        out = {}
        for o in layout.objects:
            if o.class_id > 0:
                m = self.metas[o.model_id]
                if o.category == "mug":
                    pts = m.mug_s0 * (self.library.points(m).astype(np.float64) + np.asarray(m.mug_T0))
                    out[o.model_id] = 2.0 * np.abs(pts).max(0)
                else:
                    out[o.model_id] = self.renderer.assets(m).nocs_size
        return out

    def write(self, root: str | Path, split: str, index: int) -> dict:
        """Renders, encodes and writes one frame; returns its summary (with stage times)."""
        frame, times = self.make(split, index)
        return self.store(root, split, index, frame, times)

    def store(self, root: str | Path, split: str, index: int, frame: nocs_io.FrameData,
              times: dict[str, float]) -> dict:
        """Encodes and writes a made frame (``make``); returns its summary (with stage times). Reads only
        ``frame``: another thread may run it while this maker makes the next frame."""
        fmt = self.cfg.output.format
        summary = frame_summary(frame.gt_info, frame.label)
        t = time.perf_counter()
        if fmt == "bop":  # the colour and depth images alone
            files = nocs_io.encode_frame_images(frame, self.cfg.output.png_compression)
        else:
            files = nocs_io.encode_frame(frame, self.cfg.output.png_compression)
        times["encode"] = time.perf_counter() - t
        t = time.perf_counter()
        if fmt != "bop":
            prefix = nocs_io.frame_prefix(root, split, index)
            nocs_io.remove_temporaries(prefix)
            nocs_io.write_encoded(prefix, files)
        times["write"] = time.perf_counter() - t
        if fmt != "nocs":
            t = time.perf_counter()
            self._bop_frame(root, split, index, frame, files, summary)
            times["bop"] = time.perf_counter() - t
        return summary | {"times": times}

    def _bop_frame(self, root, split: str, index: int, frame: nocs_io.FrameData, files: dict, summary: dict) -> None:
        """The frame in BOP's layout under ``root/bop`` (datagen/bop.py), its amodal masks rendered alone."""
        from datagen import bop
        from datagen.render import AloneRenderer

        if self._alone is None:
            self._alone = AloneRenderer(self.intr, self.library, znear=self.cfg.camera.znear,
                                        zfar=self.cfg.camera.zfar)
        if self._bop_ids is None:  # every split's instances, as models/ numbers them (shard_writer's _shared_files)
            cfg = self.cfg
            every = {m.model_id: m for s in sorted(cfg.splits)
                     for m in self.library.instances(cfg.library_split(s), categories=cfg.category_set)}
            self._bop_ids = bop.object_ids(every.values(), cfg.category_set)
        bop.write_frame(bop_scene(root, split, index), index % nocs_io.FRAMES_PER_FOLDER, files["color.png"],
                        files["depth.png"], frame.depth_mm, frame.mask, frame.gt_info["objects"], self._bop_ids,
                        self.metas, self._alone, self.intr.to_json(), frame.gt_info["frame"], summary=summary)


def bop_scene(root: str | Path, split: str, index: int) -> Path:
    """The BOP scene folder of frame ``index`` of a split rendered with data.output.format bop or both."""
    return Path(root) / "bop" / split / f"{index // nocs_io.FRAMES_PER_FOLDER:06d}"


def frame_summary(gt_info: dict, label: dict | None = None) -> dict:
    """What a manifest counts of one frame, from its gt_info."""
    objs = gt_info["objects"]
    return {"frame": gt_info["frame"], "layout": gt_info["layout"], "spd_valid": gt_info["spd_valid"],
            "label_instances": sum(1 for o in objs if o["in_label"]),
            "below_64px": sum(1 for o in objs
                              if o["class_id"] > 0 and o["px_count_visib"] > 0 and not o["in_label"]),
            "layout_retries": gt_info["layout_retries"], "objects_skipped": gt_info["objects_skipped"],
            "view_retries": gt_info["view_retries"]}
