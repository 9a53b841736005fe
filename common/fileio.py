"""Atomic writes: a file appears under its final name only when it is complete.

Everything is written to a temporary name in the same folder and then renamed, so that an
interrupted run never leaves a half-written file that a later run would take for complete.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from common.errors import UserError


@contextlib.contextmanager
def atomic_dir(final: str | Path) -> Iterator[Path]:
    """A temporary folder beside ``final`` to fill; when the block ends without error it takes ``final``'s place
    (an older ``final`` removed), else it is removed: a folder appears under its final name only when whole."""
    final = Path(final)
    ensure_dir(final.parent)
    tmp = Path(tempfile.mkdtemp(prefix="." + final.name + ".", dir=final.parent))
    try:
        yield tmp
        if final.exists():  # an older or incomplete folder
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def ensure_dir(path: str | Path) -> Path:
    """Creates ``path`` (and parents); fails with one clear line when it cannot be written."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create output folder {path}: {e.strerror}") from None
    if not os.access(path, os.W_OK):
        raise UserError(f"output folder is not writable: {path}")
    return path


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> None:
    """Calls ``write(tmp_path)`` and renames the result onto ``path``."""
    path = Path(path)
    ensure_dir(path.parent)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write(path, lambda p: p.write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text))


def atomic_pickle(path: str | Path, obj: Any) -> None:
    # protocol 2 keeps the files readable by the Python 2 NOCS tools as well as by SPD's code
    atomic_write_bytes(path, pickle.dumps(obj, protocol=2))
