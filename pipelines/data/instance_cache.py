"""The instance cache: every training instance decoded and cropped once; each sample is drawn from it.

Without it, each training sample decodes its frame's four PNGs and label and crops one instance,
on the same two cores that train the network. The cache holds, for every frame of the training
sources, its labelled instances with at least 64 valid pixels as ``samples.Instance`` records: the
crop window, the crop resized to ``img_size`` (uint8), the valid pixels' crop indices, depths and
raw coord values, and the label (category, model, s, R, t). A sample then costs a random subset,
colour jitter of a small crop and a few vector operations (``samples.instance_sample``); it is the
same sample, bit for bit, as the one built from the files with the same seed.

Sensor depth (``train.sensor.depth``). Built with the sensor's noise parameters and seed, the cache holds
beside each instance its pixels, depths and coord values in the frame's sensor copy
(``sensor.sensor_frame``; rendered sources only), in arrays of their own (``sensor_*``); an instance that
keeps fewer than 64 valid pixels there has an empty range and is drawn clean.

Key. ``<cache_dir>/instances-<key>/`` with key = SHA-256 of RECIPE_VERSION, img_size, the sensor's parameters
and seed (when given) and, per source, its kind, resolved root and, per frame, the prefix and the size and
mtime of each file the recipe reads: a re-rendered or edited frame, another crop size or another recipe
builds a new cache.

Writes. Built in a temporary folder beside it and renamed when complete, so an interrupted build
leaves no cache that looks whole (its temporary folder is removed by the next build); readers
memory-map the arrays, so DataLoader workers share one copy.

Layout (.npy): frames (F, 3) int64 = first instance, instances kept, instances in the label (-1 when
the frame failed to load); label_index, category (M,) int64; window (M, 4) int64; scale (M,),
rotation (M, 3, 3), translation (M, 3) float64; handle (M,) bool (handle visible); model (M,) str;
rgb (M, S, S, 3) uint8; pix_start (M + 1,) int64; pixels (P,) int32; depth (P,) uint16; coord (P, 3) uint8
(BGR, as stored); with the sensor: sensor_pix_start (M + 1,), sensor_pixels, sensor_depth, sensor_coord likewise.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from common.configtools import to_dict
from common.errors import UserError
from common.locks import pid_alive
from pipelines.data.datasets import worker_init
from pipelines.data.frames import FrameSource, frames_of, read_frame
from pipelines.data.samples import Crop, Instance, decode_instance
from pipelines.data.sensor import sensor_frame, takes_sensor

RECIPE_VERSION = 2  # bump when what an Instance holds, or how it is decoded, changes
_FILES = ("color.png", "depth.png", "mask.png", "coord.png", "label.pkl")


@dataclass(frozen=True)
class SensorDraw:
    """What a cache's sensor copies are drawn with: a datagen NoiseConfig and the run's seed."""

    noise: object
    seed: int


def cache_key(sources: list[FrameSource], img_size: int, sensor: SensorDraw | None = None) -> str:
    head = [RECIPE_VERSION, img_size]
    if sensor is not None:
        head += [sensor.seed, to_dict(sensor.noise)]
    h = hashlib.sha256(json.dumps(head, sort_keys=True).encode())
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
    """Frame k -> (instances, label index of each, instances in the label, sensor copies or None) or None
    (frame failed)."""

    def __init__(self, frames: list[tuple[FrameSource, str]], img_size: int, sensor: SensorDraw | None = None):
        self.frames, self.img_size, self.sensor = frames, img_size, sensor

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
        noisy = None
        if self.sensor is not None:
            nf = sensor_frame(frame, src.K[0], self.sensor.noise, self.sensor.seed, prefix) if takes_sensor(src) \
                else None
            noisy = [decode_instance(nf, i, self.img_size, frame.coord_bgr) if nf is not None else None
                     for i, _ in kept]
        return kept, n, noisy


def _pixel_arrays(insts: list, prefix: str = "") -> dict[str, np.ndarray]:
    """The pixel tables of instances (None: an empty range): pix_start, pixels, depth, coord, names prefixed."""
    counts = [0 if i is None else len(i.crop.pixels) for i in insts]
    got = [i for i in insts if i is not None]
    return {
        prefix + "pix_start": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        prefix + "pixels": np.concatenate([i.crop.pixels for i in got] or [np.zeros(0)]).astype(np.int32),
        prefix + "depth": np.concatenate([i.crop.depth for i in got] or [np.zeros(0)]).astype(np.uint16),
        prefix + "coord": np.concatenate([i.coord for i in got] or [np.zeros((0, 3))]).astype(np.uint8),
    }


def build(sources: list[FrameSource], img_size: int, folder: Path, workers: int = 0, progress: bool = True,
          sensor: SensorDraw | None = None) -> None:
    """Decodes every instance of the sources' frames into ``folder`` (atomically: a temporary folder renamed)."""
    from tqdm import tqdm

    frames = frames_of(sources)
    loader = torch.utils.data.DataLoader(_Decode(frames, img_size, sensor), batch_size=None, num_workers=workers,
                                         worker_init_fn=worker_init)
    rows, insts, label_index, noisy = [], [], [], []
    for got in tqdm(loader, total=len(frames), desc="instance cache", unit="frame", disable=not progress,
                    leave=False):
        if got is None:
            rows.append((len(insts), 0, -1))
            continue
        kept, n, sensor_copies = got
        rows.append((len(insts), len(kept), n))
        label_index += [i for i, _ in kept]
        insts += [inst for _, inst in kept]
        noisy += sensor_copies or []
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
        **_pixel_arrays(insts),
    }
    if sensor is not None:
        arrays.update(_pixel_arrays(noisy, "sensor_"))
    tmp = folder.parent / f".{folder.name}.{os.getpid()}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, a in arrays.items():
        np.save(tmp / f"{name}.npy", a)
    (tmp / "info.json").write_text(json.dumps({"version": RECIPE_VERSION, "img_size": img_size,
                                               "frames": len(frames), "instances": len(insts),
                                               "pixels": int(sum(counts)), "sensor": sensor is not None},
                                              indent=1) + "\n")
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

    def instance(self, r: int, sensor: bool = False) -> Instance:
        """Instance row r; with ``sensor`` its sensor copy's pixels where it has one (else the clean ones)."""
        a = self.arrays
        p = "sensor_" if sensor and int(a["sensor_pix_start"][r + 1]) > int(a["sensor_pix_start"][r]) else ""
        lo, hi = int(a[p + "pix_start"][r]), int(a[p + "pix_start"][r + 1])
        crop = Crop(np.array(a["window"][r]), np.array(a["rgb"][r]), a[p + "pixels"][lo:hi].astype(np.int64),
                    np.array(a[p + "depth"][lo:hi]))
        return Instance(crop, np.array(a[p + "coord"][lo:hi]), int(a["category"][r]), str(a["model"][r]),
                        float(a["scale"][r]), np.array(a["rotation"][r]), np.array(a["translation"][r]),
                        bool(a["handle"][r]))


def ensure_cache(sources: list[FrameSource], img_size: int, cache_dir: str | Path, workers: int = 0,
                 progress: bool = True, build_it: bool = True, sensor: SensorDraw | None = None) -> InstanceCache:
    """The cache of these sources and crop size (and sensor copies), built first when missing (``build_it``
    False: only open it)."""
    folder = Path(cache_dir) / f"instances-{cache_key(sources, img_size, sensor)}"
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
        build(sources, img_size, folder, workers, progress, sensor)
    return InstanceCache(folder)
