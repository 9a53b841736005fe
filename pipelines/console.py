"""The run's progress on stdout: one timestamped line a stage."""

from __future__ import annotations

import time


def stage(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)
