"""Rendering a dataset in shards: which frames a shard owns, resume, manifests, workers.

``render_shard(config, shard, num_shards, out, ...)`` renders shard I of N of every split the
config names (or of one split) into the dataset root ``out``, in the layout of nocs_io.py.

Ownership (datagen/sharding.py): whole scene folders of 10 frames, round robin over the N shards.
Each shard writes only its frames, so any number of shards can run at once (a job array) into one
folder; the union of the shards is byte-identical whatever N is. ``datagen verify`` checks it.

Files shared by the shards (``intrinsics.json``, ``dataset.json``, ``datagen_config.yaml``,
``<split>_list.txt``, ``obj_models/<split>.pkl``, ``obj_models/mug_meta.pkl``, and for a category set
other than the NOCS six ``categories.json``: its categories in class-id order) depend only on the
config and the library, so every shard writes the same bytes (atomically). ``dataset.json``
holds the hash of everything that decides a frame's content (the config without frame counts,
the seed, the library's instance metadata): a run into a folder made with another content hash
stops with an error instead of mixing two datasets. The list file names every frame of the
split in index order (SPD's ``<split>_list.txt``); ``is_frame_complete`` tells which exist yet.

Resume. Complete frames are skipped; temporaries of incomplete ones are removed and the frame
is rendered again. Killing a render loses at most the frames in flight.

Labels come from the exact scene (datagen/labels.py, which states their pose convention: mugs in
SPD's mug frame). ``FORMAT`` versions that convention: a folder written with another format is
refused with a line that says to re-render, and pipelines' loaders refuse it too.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing as mp
import os
import platform
import queue as queue_mod
import sys
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, ThreadPoolExecutor, wait
from pathlib import Path

import numpy as np
import yaml

from common.configtools import config_hash, to_dict
from common.errors import UserError
from common.fileio import atomic_pickle, atomic_write_text, ensure_dir
from common.locks import FolderLock
from datagen import nocs_io
from datagen.categories import NOCS, SPLITS
from datagen.dataset_config import DatasetConfig, load_dataset_config
from datagen.labels import make_labels
from datagen.library import MeshLibrary
from datagen.scene import STREAM_NOISE, Intrinsics, Layout, frame_rng, layout_index, sample_layout, sample_view
from datagen.sharding import owned_frames

log = logging.getLogger(__name__)
FORMAT = nocs_io.FORMAT


def frame_extras(cfg: DatasetConfig) -> tuple[str, ...]:
    """The optional files every frame of this config has."""
    out = []
    if cfg.output.float_nocs:
        out.append(nocs_io.FLOAT_NOCS_FILE)
    if cfg.noise.enabled and cfg.noise.keep_clean_depth:
        out.append(nocs_io.CLEAN_DEPTH_FILE)
    return tuple(out)


# ---------------------------------------------------------------------------------------------
# One frame


def _no_instances(cfg: DatasetConfig, split: str) -> str:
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
                raise UserError(_no_instances(cfg, s))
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
                                              frame_rng(cfg.seed, split, index, STREAM_NOISE))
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
        if self._bop_ids is None:  # from every split's instances, as models/ numbers them (_shared_files)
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


def _frame_done(cfg: DatasetConfig, root: Path, split: str, i: int, extras: tuple[str, ...]) -> bool:
    """Whether frame i is whole in every layout the config writes."""
    from datagen.bop import frame_done

    fmt = cfg.output.format
    if fmt != "bop" and not nocs_io.is_frame_complete(nocs_io.frame_prefix(root, split, i), extras):
        return False
    return fmt == "nocs" or frame_done(bop_scene(root, split, i), i % nocs_io.FRAMES_PER_FOLDER)


def frame_summary(gt_info: dict, label: dict | None = None) -> dict:
    """What a manifest counts of one frame, from its gt_info."""
    objs = gt_info["objects"]
    return {"frame": gt_info["frame"], "layout": gt_info["layout"], "spd_valid": gt_info["spd_valid"],
            "label_instances": sum(1 for o in objs if o["in_label"]),
            "below_64px": sum(1 for o in objs
                              if o["class_id"] > 0 and o["px_count_visib"] > 0 and not o["in_label"]),
            "layout_retries": gt_info["layout_retries"], "objects_skipped": gt_info["objects_skipped"],
            "view_retries": gt_info["view_retries"]}


# ---------------------------------------------------------------------------------------------
# Workers (spawned processes, one GL context each)

_WORKER: dict = {}


def _init_worker(cfg: DatasetConfig, splits: list[str], root: str, progress, lp_threads: int) -> None:
    import cv2

    cv2.setNumThreads(1)
    # llvmpipe's rasteriser threads: share the cores among the workers (read at context creation)
    os.environ.setdefault("LP_NUM_THREADS", str(lp_threads))
    _WORKER["maker"] = FrameMaker(cfg, splits=splits)
    _WORKER["root"] = root
    _WORKER["progress"] = progress


def write_frames(maker: FrameMaker, root: str | Path, split: str, indices: list[int],
                 done: Callable[[dict], None]) -> None:
    """Makes the frames in order, each one's encoding and writing (a thread: PNG encoding and file writes let go
    of the GIL) overlapping the next one's rendering, the same bytes; ``done`` gets each summary in order. A
    frame already made when an error stops the loop is still written whole."""
    with ThreadPoolExecutor(1, thread_name_prefix="frame-writer") as writer:
        pending = None
        for i in indices:
            frame, times = maker.make(split, i)
            if pending is not None:
                done(pending.result())
                pending = None
            if maker.cfg.output.format == "nocs":
                pending = writer.submit(maker.store, root, split, i, frame, times)
            else:  # BOP's silhouettes render with GL: on this thread, as the frames do
                done(maker.store(root, split, i, frame, times))
        if pending is not None:
            done(pending.result())


def _run_group(split: str, indices: list[int]) -> list[dict]:
    maker, root, progress = _WORKER["maker"], _WORKER["root"], _WORKER["progress"]
    out: list[dict] = []

    def done(s: dict) -> None:
        progress.put(1)
        out.append(s)

    write_frames(maker, root, split, indices, done)
    return out


def _groups(split: str, todo: list[int]) -> list[tuple[str, list[int]]]:
    """The frames to render, grouped by scene folder (a worker renders a folder: its layout cache pays)."""
    groups: OrderedDict[int, list[int]] = OrderedDict()
    for i in todo:
        groups.setdefault(i // nocs_io.FRAMES_PER_FOLDER, []).append(i)
    return [(split, g) for g in groups.values()]


def _run(cfg: DatasetConfig, root: Path, jobs: list[tuple[str, list[int]]], workers: int, bar) -> list[dict]:
    if not jobs:
        return []
    splits = sorted({s for s, _ in jobs}, key=list(cfg.splits).index)
    if workers == 1:
        import cv2

        cv2.setNumThreads(1)
        maker = FrameMaker(cfg, splits=splits)
        try:
            out: list[dict] = []

            def done(s: dict) -> None:
                out.append(s)
                bar.update(1)

            for split, indices in jobs:
                write_frames(maker, root, split, indices, done)
            return out
        finally:
            maker.close()
    ctx = mp.get_context("spawn")
    progress = ctx.Queue()
    lp_threads = max(1, (os.cpu_count() or 1) // workers)
    out: list[dict] = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(cfg, splits, str(root), progress, lp_threads)) as pool:
        futures = {pool.submit(_run_group, s, g) for s, g in jobs}
        try:
            while futures:
                done, futures = wait(futures, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(progress, bar)
                for f in done:
                    out.extend(f.result())  # re-raises a worker's error (UserError stays one line)
            _drain(progress, bar)
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return out


def _drain(progress, bar) -> None:
    while True:
        try:
            bar.update(progress.get_nowait())
        except queue_mod.Empty:
            return


# ---------------------------------------------------------------------------------------------
# Shared files


def _versions() -> dict[str, str]:
    import cv2
    import OpenGL
    import trimesh

    out = {"python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__,
           "pyopengl": OpenGL.__version__, "trimesh": trimesh.__version__,
           "platform": os.environ.get("PYOPENGL_PLATFORM", "osmesa")}
    try:
        from importlib.metadata import version

        out["pyrender"] = version("pyrender")
        out["nocs-vit"] = version("nocs-vit")
    except Exception:  # not installed as a distribution
        pass
    from datagen.library import LIBRARY_VERSION

    out["library"] = LIBRARY_VERSION
    out["format"] = FORMAT
    return out


def content_hash(cfg: DatasetConfig, pools: dict[str, list]) -> str:
    """Hash of what decides frame content: the config without frame counts or paths, and the
    metadata of the library's instances."""
    data = to_dict(cfg)
    data["splits"] = {k: {"instances": cfg.library_split(k)} for k in sorted(cfg.splits)}
    data.pop("meshes")
    if data["background"]["images"] is not None:
        data["background"]["images"] = Path(data["background"]["images"]).name
    lib = hashlib.sha256()
    for s in sorted(pools):
        for m in pools[s]:
            lib.update(json.dumps(dataclasses.asdict(m), sort_keys=True).encode())
    data["library"] = lib.hexdigest()
    return config_hash(data)


def _shared_files(cfg: DatasetConfig, root: Path, library: MeshLibrary, pools: dict[str, list],
                  splits: list[str], chash: str) -> None:
    ident = {"format": FORMAT, "content_hash": chash, "seed": cfg.seed}
    path = root / "dataset.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            old = {}
        if old.get("format") != FORMAT:
            raise UserError(f"{root} holds a dataset of format {old.get('format')} (this version writes {FORMAT}: "
                            f"mug labels in SPD's mug frame); render into a new --out folder or delete it")
        if old.get("content_hash") != chash:
            raise UserError(f"{root} holds a dataset rendered with another config or library (content hash "
                            f"{old.get('content_hash')}, this run {chash}); render into a new --out folder")
    else:
        atomic_write_text(path, json.dumps(ident, indent=1, sort_keys=True) + "\n")
    intr = Intrinsics.from_config(cfg.camera)
    atomic_write_text(root / "intrinsics.json", json.dumps(intr.to_json(), indent=1) + "\n")
    if cfg.output.format != "nocs":  # BOP's shared files: camera.json, models/, obj_categories.json
        from datagen import bop

        metas = {m.model_id: m for s in sorted(pools) for m in pools[s]}
        bop.write_models(cfg.category_set, root / "bop", library, metas)
        atomic_write_text(root / "bop" / "camera.json", json.dumps(bop.camera_json(intr.to_json()), indent=1) + "\n")
    atomic_write_text(root / "datagen_config.yaml", yaml.safe_dump({"data": to_dict(cfg)}, sort_keys=False))
    if not cfg.category_set.same_as(NOCS):  # class id k + 1 = entry k; absent: the NOCS six as built in
        atomic_write_text(root / "categories.json", json.dumps(cfg.category_set.describe(), indent=1) + "\n")
    for s in splits:
        models = {}
        for meta in pools[s]:
            pts = library.points(meta).astype(np.float32)
            if meta.category == "mug":
                pts = (meta.mug_s0 * (pts + np.asarray(meta.mug_T0))).astype(np.float32)
            models[meta.model_id] = pts
        atomic_pickle(root / "obj_models" / f"{s}.pkl", models)
    mug_meta = {}
    for s in sorted(pools):
        for meta in pools[s]:
            if meta.category == "mug":
                mug_meta[meta.model_id] = [np.asarray(meta.mug_T0, dtype=np.float64), float(meta.mug_s0)]
    atomic_pickle(root / "obj_models" / "mug_meta.pkl", dict(sorted(mug_meta.items())))


def _remove_temporaries(root: Path, split: str, owned: list[int]) -> None:
    """Deletes what interrupted writes left in this shard's scene folders (every frame of a
    folder belongs to the same shard, so no other running shard writes there)."""
    n = 0
    for folder in sorted({i // nocs_io.FRAMES_PER_FOLDER for i in owned}):
        d = root / split / f"{folder:05d}"
        if d.is_dir():
            for p in d.glob(".*.tmp"):
                p.unlink(missing_ok=True)
                n += 1
    if n:
        log.info("removed %d temporary files of interrupted writes in %s", n, root / split)


def _write_list(root: Path, split: str, n_frames: int) -> None:
    text = "".join(nocs_io.frame_name(split, i) + "\n" for i in range(n_frames))
    atomic_write_text(root / f"{split}_list.txt", text)


# ---------------------------------------------------------------------------------------------
# The entry point


def resolve_config(config: str | Path | DatasetConfig, frames: int | None = None, seed: int | None = None,
                   split: str | None = None) -> DatasetConfig:
    """The config with the command line's overrides applied (and ``split`` checked)."""
    cfg = config if isinstance(config, DatasetConfig) else load_dataset_config(config)
    if split is not None:
        if split not in SPLITS:
            raise UserError(f"unknown split '{split}' (expected one of: {', '.join(SPLITS)})")
        if split not in cfg.splits:
            raise UserError(f"split '{split}' is not in the config (it has: {', '.join(cfg.splits)})")
    if frames is not None:
        if frames < 1:
            raise UserError(f"--frames must be >= 1, got {frames}")
        splits = {k: dataclasses.replace(v, frames=frames) for k, v in cfg.splits.items()}
        cfg = dataclasses.replace(cfg, splits=splits)
    if seed is not None:
        if not 0 <= seed < 2**32:
            raise UserError(f"--seed must be in [0, 2**32), got {seed}")
        cfg = dataclasses.replace(cfg, seed=seed)
    return cfg


def render_shard(config: str | Path | DatasetConfig, shard: int, num_shards: int, out: str | Path,
                 frames: int | None = None, workers: int = 1, seed: int | None = None,
                 split: str | None = None) -> list[dict]:
    """Renders shard ``shard`` of ``num_shards`` of the dataset ``config`` describes into ``out``.

    config: a YAML file (its ``data:`` section) or a DatasetConfig. frames: overrides every
    split's frame count. workers: rendering processes. seed: overrides the config's seed.
    split: render only this split. Returns the manifests written (one per split).
    """
    if num_shards < 1 or not 0 <= shard < num_shards:
        raise UserError(f"--shard must be in [0, --num-shards = {num_shards}), got {shard}")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    cfg = resolve_config(config, frames, seed, split)
    splits = [split] if split is not None else list(cfg.splits)
    library = MeshLibrary(cfg.meshes)
    pools = {s: library.instances(cfg.library_split(s), categories=cfg.category_set) for s in cfg.splits}
    for s in splits:
        if not pools[s]:
            raise UserError(_no_instances(cfg, s))
    if cfg.background.mode == "images":
        from datagen.backgrounds import list_backgrounds

        list_backgrounds(cfg.background.images)
    root = ensure_dir(out)
    # one writer a shard: shards render side by side, a second process on the same shard stops at once
    with FolderLock(root, f"shard {shard} of {num_shards} of the dataset",
                    name=f".lock-shard-{shard:04d}-of-{num_shards:04d}"):
        return _render_owned(cfg, root, library, pools, splits, shard, num_shards, workers)


def _render_owned(cfg: DatasetConfig, root: Path, library: MeshLibrary, pools: dict, splits: list[str], shard: int,
                  num_shards: int, workers: int) -> list[dict]:
    from tqdm import tqdm

    chash = content_hash(cfg, pools)
    _shared_files(cfg, root, library, pools, splits, chash)

    extras = frame_extras(cfg)
    plan = {}
    for s in splits:
        owned = owned_frames(cfg.splits[s].frames, shard, num_shards)
        _remove_temporaries(root, s, owned)
        todo = [i for i in owned if not _frame_done(cfg, root, s, i, extras)]
        plan[s] = (owned, todo)
    total = sum(len(t) for _, t in plan.values())
    jobs = [g for s in splits for g in _groups(s, plan[s][1])]
    t0 = time.perf_counter()
    with tqdm(total=total, unit="frame", desc=f"render shard {shard}/{num_shards}", dynamic_ncols=True,
              mininterval=0.5, file=sys.stderr) as bar:
        results = _run(cfg, root, jobs, workers, bar)
    elapsed = time.perf_counter() - t0

    manifests = []
    versions = _versions()
    for s in splits:
        owned, todo = plan[s]
        _write_list(root, s, cfg.splits[s].frames)
        done = {r["frame"]: r for r in results if r["frame"].startswith(s + "/")}
        summaries = []
        for i in owned:
            name = nocs_io.frame_name(s, i)
            if name in done:
                summaries.append(done[name])
            elif cfg.output.format == "bop":  # the summary its BOP fragment keeps
                from datagen.bop import frame_summary as bop_summary

                summaries.append(bop_summary(bop_scene(root, s, i), i % nocs_io.FRAMES_PER_FOLDER))
            else:
                summaries.append(frame_summary(nocs_io.read_gt_info(f"{root / name}_gt_info.json")))
        layouts = {r["layout"]: r for r in summaries}
        rendered = [done[nocs_io.frame_name(s, i)] for i in todo]
        stage = {}
        for r in rendered:
            for k, v in r["times"].items():
                stage[k] = stage.get(k, 0.0) + v
        manifest = {
            "split": s, "shard": shard, "num_shards": num_shards, "seed": cfg.seed,
            "config_hash": config_hash(cfg), "content_hash": chash, "frames_in_split": cfg.splits[s].frames,
            "frames_owned": len(owned), "frames_rendered": len(todo),
            "frames_skipped_complete": len(owned) - len(todo),
            "frames_spd_invalid": sum(1 for r in summaries if not r["spd_valid"]),
            "spd_invalid_frames": [r["frame"] for r in summaries if not r["spd_valid"]],
            "label_instances": sum(r["label_instances"] for r in summaries),
            "instances_below_64px": sum(r["below_64px"] for r in summaries),
            "view_retries": sum(r["view_retries"] for r in summaries),
            "layouts": len(layouts), "layout_retries": sum(r["layout_retries"] for r in layouts.values()),
            "objects_skipped": sum(r["objects_skipped"] for r in layouts.values()),
            "workers": workers, "seconds": round(elapsed, 3),
            "frames_per_second": round(total / elapsed, 3) if total and elapsed > 0 else None,
            "stage_seconds_per_frame": {k: round(v / len(rendered), 5) for k, v in stage.items()},
            "versions": versions,
        }
        atomic_write_text(root / "manifests" / f"{s}_shard-{shard:04d}-of-{num_shards:04d}.json",
                          json.dumps(manifest, indent=1) + "\n")
        manifests.append(manifest)
    if cfg.output.format != "nocs":  # each scene folder's JSON from its frames' fragments, then the val targets
        from datagen import bop

        for s in splits:
            for scene in sorted({i // nocs_io.FRAMES_PER_FOLDER for i in plan[s][0]}):
                d = bop_scene(root, s, scene * nocs_io.FRAMES_PER_FOLDER)
                if d.is_dir():
                    bop.write_scene(d)
        bop.write_targets(root / "bop")
    return manifests
