"""Run logs: one CSV row per epoch, appended as epochs end and cut back when a run resumes.

The columns are the caller's (the pose network's ``pipelines.training.loop.LOG_FIELDS``, the detectors' their
own); a row's missing fields are left empty. Cutting back rewrites the file atomically, so an interruption
keeps the old log whole.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from common.fileio import atomic_write_text


def append_log(path: Path, row: dict, fields: tuple[str, ...]) -> None:
    """Appends one row to a CSV log (header first when new)."""
    new = not path.is_file()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        if new:
            w.writeheader()
        w.writerow({k: row.get(k, "") for k in fields})


def truncate_log(path: Path, start: int, fields: tuple[str, ...]) -> None:
    """Drops the rows of epochs >= start (an interrupted epoch after the checkpoint a run resumes from)."""
    if path.is_file():
        rows = [r for r in csv.DictReader(path.open()) if int(r["epoch"]) < start]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in fields})
        atomic_write_text(path, buf.getvalue())  # an interruption here keeps the old log whole
