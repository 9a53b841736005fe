"""``datagen verify``: is a rendered dataset whole, which shards must run again, and its checksum.

After every shard of a render (a Slurm array, a Kubernetes Indexed Job, or one machine), verify
reads each frame the config names and reports, per split, the frames that are missing (no file of
the frame) or incomplete (a file missing, a PNG truncated or corrupt, a label, gt_info, meta or
float-NOCS file that does not parse), and which shards own them: re-running those shards renders
just those frames (datagen resumes). It also checks the shared files (dataset.json's format and
content hash against the config and library, the intrinsics, the frame lists, the object models).

Checksum. SHA-256 over the sorted relative paths and SHA-256s of every frame file and shared file
(manifests excluded: they record who rendered what). Since the union of the shards is
byte-identical whatever their number, the checksum of a complete dataset is the same for 1 or N
shards, on any machine that renders the same bytes. It is computed only for a complete dataset.

PNG integrity is checked chunk by chunk (length, CRC-32, IEND last), without decoding.

Repair. A render skips frames whose files all exist, so a damaged file (datagen writes atomically:
damage comes from outside, a full disk or a copy cut short) would survive a re-run. With
``remove_incomplete`` verify deletes the files of incomplete frames (never of complete ones); the
re-run of the shards it names then renders exactly those frames again, byte for byte.
"""

from __future__ import annotations

import hashlib
import json
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from common import safe_pickle
from common.errors import UserError
from datagen import nocs_io
from datagen.dataset_config import DatasetConfig
from datagen.shard_plan import shard_of

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
LABEL_KEYS = ("class_ids", "instance_ids", "model_list", "scales", "rotations", "translations", "bboxes")


def png_problem(data: bytes) -> str | None:
    """Why ``data`` is not a whole PNG (None when it is): signature, each chunk's length and CRC, IEND."""
    if not data.startswith(PNG_SIGNATURE):
        return "not a PNG (bad signature)"
    pos, n = len(PNG_SIGNATURE), len(data)
    while pos + 12 <= n:
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        ctype = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > n:
            return f"truncated inside a {ctype.decode('latin1')} chunk"
        (crc,) = struct.unpack(">I", data[end - 4:end])
        if zlib.crc32(data[pos + 4:end - 4]) != crc:
            return f"CRC mismatch in a {ctype.decode('latin1')} chunk"
        if ctype == b"IEND":
            return None if end == n else "bytes after IEND"
        pos = end
    return "truncated (no IEND chunk)"


def _file_problem(suffix: str, data: bytes) -> str | None:
    """Why the bytes of a frame file with this suffix are not a whole file of its kind (None: they are)."""
    if suffix.endswith(".png"):
        return png_problem(data)
    try:
        if suffix == nocs_io.LABEL_FILE:
            label = safe_pickle.loads(data, "label")
            missing = [k for k in LABEL_KEYS if k not in label]
            return f"label has no {missing[0]}" if missing else None
        if suffix.endswith(".json"):
            json.loads(data)
        elif suffix == "meta.txt":
            for line in data.decode().splitlines():
                if line.split() and (len(line.split()) not in (3, 4) or not line.split()[0].isdigit()):
                    return f"meta line {line!r} is not 'inst_id class_id [synset] model_id'"
        elif suffix.endswith(".npy"):
            import io

            import numpy as np

            np.load(io.BytesIO(data), allow_pickle=False)
    except safe_pickle.UnsafePickle as e:  # a payload: named, never run
        return str(e)
    except Exception as e:  # each parser has its own error types; the kind is what the user needs
        return f"does not parse ({type(e).__name__})"
    return None


@dataclass
class SplitReport:
    split: str
    expected: int
    complete: int = 0
    missing: list[int] = field(default_factory=list)
    incomplete: dict[int, str] = field(default_factory=dict)  # frame index -> first problem

    def bad_shards(self, num_shards: int) -> list[int]:
        return sorted({shard_of(i, num_shards) for i in (*self.missing, *self.incomplete)})


@dataclass
class VerifyReport:
    root: Path
    num_shards: int
    splits: list[SplitReport]
    shared_problems: list[str]
    checksum: str | None  # None unless complete
    removed: int = 0  # incomplete frames whose files were deleted (remove_incomplete)

    @property
    def ok(self) -> bool:
        return not self.shared_problems and all(not s.missing and not s.incomplete for s in self.splits)

    def bad_shards(self) -> list[int]:
        return sorted({k for s in self.splits for k in s.bad_shards(self.num_shards)})

    def text(self, max_listed: int = 10) -> str:
        lines = [f"{self.root}: {'complete' if self.ok else 'INCOMPLETE'}"]
        for p in self.shared_problems:
            lines.append(f"  shared files: {p}")
        for s in self.splits:
            lines.append(f"  {s.split}: {s.complete} / {s.expected} frames complete, {len(s.missing)} missing, "
                         f"{len(s.incomplete)} incomplete")
            for shard in s.bad_shards(self.num_shards):
                frames = [i for i in (*s.missing, *s.incomplete) if shard_of(i, self.num_shards) == shard]
                shown = []
                for i in sorted(frames)[:max_listed]:
                    why = s.incomplete.get(i, "missing")
                    shown.append(f"{nocs_io.frame_name(s.split, i)} ({why})")
                more = f", and {len(frames) - max_listed} more" if len(frames) > max_listed else ""
                lines.append(f"    shard {shard} of {self.num_shards}: {len(frames)} frames: {', '.join(shown)}{more}")
        if self.removed:
            lines.append(f"  removed the files of {self.removed} incomplete frames")
        if self.ok:
            lines.append(f"  checksum sha256:{self.checksum}")
        else:
            bad = self.bad_shards()
            if bad:
                hint = "" if self.removed or not any(s.incomplete for s in self.splits) else \
                    ", after --remove-incomplete (a render skips frames whose files exist)"
                lines.append(f"  re-run shards {', '.join(map(str, bad))} of {self.num_shards} "
                             f"(datagen render --shard I --num-shards {self.num_shards}; complete frames are skipped)"
                             + hint)
        return "\n".join(lines)


def _manifest_shard_counts(root: Path, splits: list[str]) -> set[int]:
    counts = set()
    for s in splits:
        for p in (root / "manifests").glob(f"{s}_shard-*-of-*.json"):
            try:
                counts.add(int(p.stem.rsplit("-of-", 1)[1]))
            except ValueError:
                continue
    return counts


def _check_shared(cfg: DatasetConfig, root: Path, splits: list[str]) -> tuple[list[str], list[Path]]:
    """Problems of the files every shard writes, and those files (for the checksum)."""
    from datagen.shard_writer import content_hash

    problems, files = [], []
    ident = root / "dataset.json"
    try:
        info = json.loads(ident.read_text())
    except (OSError, ValueError):
        return [f"{ident} is missing or not JSON: no shard finished its start, or this is not a dataset"], []
    if info.get("format") != nocs_io.FORMAT:
        problems.append(f"format {info.get('format')}, this version writes {nocs_io.FORMAT}: re-render")
    if Path(cfg.meshes).is_dir():
        from datagen.library import MeshLibrary

        lib = MeshLibrary(cfg.meshes)
        pools = {s: lib.instances(cfg.library_split(s), categories=cfg.category_set) for s in cfg.splits}
        want = content_hash(cfg, pools)
        if info.get("content_hash") != want:
            problems.append(f"content hash {info.get('content_hash')} is not this config's and library's ({want}): "
                            f"the folder was rendered from another config")
    names = ["dataset.json", "intrinsics.json", "datagen_config.yaml", "obj_models/mug_meta.pkl"]
    for s in splits:
        names += [f"{s}_list.txt", f"obj_models/{s}.pkl"]
        lst = root / f"{s}_list.txt"
        if lst.is_file():
            want = [nocs_io.frame_name(s, i) for i in range(cfg.splits[s].frames)]
            if lst.read_text().split() != want:
                problems.append(f"{lst.name} does not list the {len(want)} frames of the config's split")
    for name in names:
        p = root / name
        if not p.is_file():
            problems.append(f"{name} is missing")
        else:
            files.append(p)
    return problems, files


def verify_dataset(cfg: DatasetConfig, root: str | Path, splits: list[str] | None = None,
                   num_shards: int | None = None, remove_incomplete: bool = False) -> VerifyReport:
    """Checks the dataset ``cfg`` describes in ``root`` (see the module docstring).

    splits: the splits to check (default: every split of the config). num_shards: how many shards
    rendered it, for the report's "re-run shards" (default: read from the manifests, else 1).
    remove_incomplete: delete the files of incomplete frames (see Repair above).
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"dataset folder not found: {root}")
    splits = list(cfg.splits) if splits is None else splits
    for s in splits:
        if s not in cfg.splits:
            raise UserError(f"split '{s}' is not in the config (it has: {', '.join(cfg.splits)})")
    if num_shards is None:
        counts = _manifest_shard_counts(root, splits)
        num_shards = counts.pop() if len(counts) == 1 else 1
    if num_shards < 1:
        raise UserError(f"--num-shards must be >= 1, got {num_shards}")
    from datagen.frame_maker import frame_extras

    suffixes = [*nocs_io.BASE_FILES, *frame_extras(cfg), nocs_io.LABEL_FILE]  # nocs_io.frame_files' order
    shared_problems, shared = _check_shared(cfg, root, splits)
    digests: dict[str, str] = {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in shared}
    reports = []
    for s in splits:
        rep = SplitReport(s, cfg.splits[s].frames)
        for i in range(rep.expected):
            name = nocs_io.frame_name(s, i)
            present, problem = 0, None
            for suf in suffixes:
                path = root / f"{name}_{suf}"
                try:
                    data = path.read_bytes()
                except FileNotFoundError:
                    problem = problem or f"no _{suf}"
                    continue
                present += 1
                problem = problem or (f"_{suf}: {why}" if (why := _file_problem(suf, data)) else None)
                digests[f"{name}_{suf}"] = hashlib.sha256(data).hexdigest()
            if present == 0:
                rep.missing.append(i)
            elif problem:
                rep.incomplete[i] = problem
            else:
                rep.complete += 1
        reports.append(rep)
    report = VerifyReport(root, num_shards, reports, shared_problems, None)
    if remove_incomplete:
        for rep in reports:
            for i in rep.incomplete:
                for suf in suffixes:
                    (root / f"{nocs_io.frame_name(rep.split, i)}_{suf}").unlink(missing_ok=True)
                report.removed += 1
    if report.ok:
        h = hashlib.sha256()
        for rel in sorted(digests):
            h.update(f"{rel}\0{digests[rel]}\n".encode())
        report.checksum = h.hexdigest()
    return report
