"""Renders and writes one shard of a dataset: its frames, the shared files, resume, manifests.

``render_shard(config, shard, num_shards, out, ...)`` renders shard I of N of every split the
config names (or of one split) into the dataset root ``out``, in the layout of nocs_io.py; each
frame is made and written by a ``FrameMaker`` (frame_maker.py), one per process.

Ownership (datagen/shard_plan.py): whole scene folders of 10 frames, round robin over the N shards.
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
from datagen.dataset_config import DatasetConfig, content_dict, load_dataset_config
from datagen.frame_maker import FrameMaker, bop_scene, frame_extras, frame_summary, no_instances
from datagen.library import MeshLibrary
from datagen.scene import Intrinsics
from datagen.shard_plan import owned_frames

log = logging.getLogger(__name__)
FORMAT = nocs_io.FORMAT


# ---------------------------------------------------------------------------------------------
# Frames already written (resume)


def _frame_done(cfg: DatasetConfig, root: Path, split: str, i: int, extras: tuple[str, ...]) -> bool:
    """Whether frame i is whole in every layout the config writes."""
    from datagen.bop import frame_done

    fmt = cfg.output.format
    if fmt != "bop" and not nocs_io.is_frame_complete(nocs_io.frame_prefix(root, split, i), extras):
        return False
    return fmt == "nocs" or frame_done(bop_scene(root, split, i), i % nocs_io.FRAMES_PER_FOLDER)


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
    data = content_dict(cfg)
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
                 split: str | None = None, wait: bool = False) -> list[dict]:
    """Renders shard ``shard`` of ``num_shards`` of the dataset ``config`` describes into ``out``.

    config: a YAML file (its ``data:`` section) or a DatasetConfig. frames: overrides every
    split's frame count. workers: rendering processes. seed: overrides the config's seed.
    split: render only this split. wait: where another process holds the shard, wait for it to end (then
    skip what it completed) instead of stopping. Returns the manifests written (one per split).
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
            raise UserError(no_instances(cfg, s))
    if cfg.background.mode == "images":
        from datagen.backgrounds import list_backgrounds

        list_backgrounds(cfg.background.images)
    root = ensure_dir(out)
    # one writer a shard: shards render side by side, a second process on the same shard stops at once (or waits)
    with FolderLock(root, f"shard {shard} of {num_shards} of the dataset",
                    name=f".lock-shard-{shard:04d}-of-{num_shards:04d}", wait=wait):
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
