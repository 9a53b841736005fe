"""The instance cache: every training instance decoded and cropped once; each sample is drawn from it.

Without it, each training sample decodes its frame's four PNGs and label and crops one instance,
on the same two cores that train the network. The cache holds, for every frame of the training
sources, its labelled instances with at least 64 valid pixels as ``samples.Instance`` records: the
crop window, the crop resized to ``img_size`` (uint8), the valid pixels' crop indices, depths and
raw coord values, and the label (category, model, s, R, t). A sample then costs a random subset,
colour jitter of a small crop and a few vector operations (``samples.instance_sample``); it is the
same sample, bit for bit, as the one built from the files with the same seed.

Key. ``<cache_dir>/instances-<key>/`` with key = SHA-256 of RECIPE_VERSION, img_size and, per
source, its kind, resolved root and, per frame, the prefix and the size and mtime of each file the
recipe reads: a re-rendered or edited frame, another crop size or another recipe builds a new cache.

Writes. Built in a temporary folder beside it and renamed when complete, so an interrupted build
leaves no cache that looks whole (its temporary folder is removed by the next build); readers
memory-map the arrays, so DataLoader workers share one copy.

Layout (.npy): frames (F, 3) int64 = first instance, instances kept, instances in the label (-1 when
the frame failed to load); label_index, category (M,) int64; window (M, 4) int64; scale (M,),
rotation (M, 3, 3), translation (M, 3) float64; handle (M,) bool (handle visible); model (M,) str;
rgb (M, S, S, 3) uint8; pix_start (M + 1,) int64; pixels (P,) int32; depth (P,) uint16; coord (P, 3) uint8
(BGR, as stored).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import torch

from common.errors import UserError
from common.locks import pid_alive
from pipelines.data.datasets import worker_init
from pipelines.data.frames import FrameSource, frames_of, read_frame
from pipelines.data.samples import Crop, Instance, decode_instance

RECIPE_VERSION = 2  # bump when what an Instance holds, or how it is decoded, changes
_FILES = ("color.png", "depth.png", "mask.png", "coord.png", "label.pkl")


def cache_key(sources: list[FrameSource], img_size: int) -> str:
    h = hashlib.sha256(json.dumps([RECIPE_VERSION, img_size]).encode())
    for src, prefix in frames_of(sources):
        h.update(f"{src.name}\0{Path(src.root).resolve()}\0{prefix}".encode())
        for f in _FILES:
            try:
                st = os.stat(f"{src.root / prefix}_{f}")
                h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
            except OSError:
                h.update(b"missing")
    return h.hexdigest()[:20]


class _Decode(torch.utils.data.Dataset):
    """Frame k -> (instances, label index of each, instances in the label) or None (frame failed)."""

    def __init__(self, frames: list[tuple[FrameSource, str]], img_size: int):
        self.frames, self.img_size = frames, img_size

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, k: int):
        src, prefix = self.frames[k]
        try:
            frame = read_frame(str(src.root / prefix), len(src.categories))
        except (UserError, OSError, ValueError, KeyError, pickle.UnpicklingError, EOFError):
            return None
        n = len(frame.label["instance_ids"])
        kept = [(i, inst) for i in range(n) if (inst := decode_instance(frame, i, self.img_size, frame.coord_bgr))]
        return kept, n


def build(sources: list[FrameSource], img_size: int, folder: Path, workers: int = 0, progress: bool = True) -> None:
    """Decodes every instance of the sources' frames into ``folder`` (atomically: a temporary folder renamed)."""
    from tqdm import tqdm

    frames = frames_of(sources)
    loader = torch.utils.data.DataLoader(_Decode(frames, img_size), batch_size=None, num_workers=workers,
                                         worker_init_fn=worker_init)
    rows, insts, label_index = [], [], []
    for got in tqdm(loader, total=len(frames), desc="instance cache", unit="frame", disable=not progress,
                    leave=False):
        if got is None:
            rows.append((len(insts), 0, -1))
            continue
        kept, n = got
        rows.append((len(insts), len(kept), n))
        label_index += [i for i, _ in kept]
        insts += [inst for _, inst in kept]
    counts = [len(i.crop.pixels) for i in insts]
    arrays = {
        "frames": np.array(rows, dtype=np.int64).reshape(-1, 3),
        "label_index": np.array(label_index, dtype=np.int64),
        "category": np.array([i.cat for i in insts], dtype=np.int64),
        "window": np.array([i.crop.window for i in insts], dtype=np.int64).reshape(-1, 4),
        "scale": np.array([i.scale for i in insts], dtype=np.float64),
        "rotation": np.array([i.rotation for i in insts], dtype=np.float64).reshape(-1, 3, 3),
        "translation": np.array([i.translation for i in insts], dtype=np.float64).reshape(-1, 3),
        "handle": np.array([i.handle_visible for i in insts], dtype=bool),
        "model": np.array([i.model for i in insts], dtype=str),
        "rgb": np.array([i.crop.rgb for i in insts], dtype=np.uint8).reshape(-1, img_size, img_size, 3),
        "pix_start": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        "pixels": np.concatenate([i.crop.pixels for i in insts] or [np.zeros(0)]).astype(np.int32),
        "depth": np.concatenate([i.crop.depth for i in insts] or [np.zeros(0)]).astype(np.uint16),
        "coord": np.concatenate([i.coord for i in insts] or [np.zeros((0, 3))]).astype(np.uint8),
    }
    tmp = folder.parent / f".{folder.name}.{os.getpid()}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, a in arrays.items():
        np.save(tmp / f"{name}.npy", a)
    (tmp / "info.json").write_text(json.dumps({"version": RECIPE_VERSION, "img_size": img_size,
                                               "frames": len(frames), "instances": len(insts),
                                               "pixels": int(sum(counts))}, indent=1) + "\n")
    try:
        os.replace(tmp, folder)
    except OSError:  # another process finished the same cache first: theirs is as good
        shutil.rmtree(tmp, ignore_errors=True)


class InstanceCache:
    """The arrays of a built cache, memory-mapped; ``instance(frame, label_idx)`` gives an Instance."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.info = json.loads((folder / "info.json").read_text())
        self.arrays = {p.stem: np.load(p, mmap_mode="r") for p in folder.glob("*.npy")}
        self.frames = self.arrays["frames"]

    def frame(self, k: int) -> tuple[dict[int, int], int] | None:
        """{label index: instance row} of frame k and its label's instance count; None when it failed to load."""
        first, kept, n = (int(v) for v in self.frames[k])
        if n < 0:
            return None
        rows = range(first, first + kept)
        return {int(self.arrays["label_index"][r]): r for r in rows}, n

    def instance(self, r: int) -> Instance:
        a = self.arrays
        lo, hi = int(a["pix_start"][r]), int(a["pix_start"][r + 1])
        crop = Crop(np.array(a["window"][r]), np.array(a["rgb"][r]), a["pixels"][lo:hi].astype(np.int64),
                    np.array(a["depth"][lo:hi]))
        return Instance(crop, np.array(a["coord"][lo:hi]), int(a["category"][r]), str(a["model"][r]),
                        float(a["scale"][r]), np.array(a["rotation"][r]), np.array(a["translation"][r]),
                        bool(a["handle"][r]))


def ensure_cache(sources: list[FrameSource], img_size: int, cache_dir: str | Path, workers: int = 0,
                 progress: bool = True, build_it: bool = True) -> InstanceCache:
    """The cache of these sources and crop size, built first when missing (``build_it`` False: only open it)."""
    folder = Path(cache_dir) / f"instances-{cache_key(sources, img_size)}"
    if not (folder / "info.json").is_file():
        if not build_it:
            raise UserError(f"instance cache {folder} is missing (rank 0 builds it)")
        folder.parent.mkdir(parents=True, exist_ok=True)
        for old in folder.parent.glob(f".{folder.name}.*.tmp"):  # an interrupted build, not one in progress
            pid = int(old.name.rsplit(".", 2)[-2])
            if not pid_alive(pid) or pid == os.getpid():
                shutil.rmtree(old, ignore_errors=True)
        if progress:
            print(f"instance cache: decoding {len(frames_of(sources))} frames once into {folder}", flush=True)
        build(sources, img_size, folder, workers, progress)
    return InstanceCache(folder)
