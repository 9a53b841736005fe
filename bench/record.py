"""Dated, machine-described rows appended to the history tables of BENCHMARKS.md.

Each bench script prints its own table, then calls ``append_row(table, columns, values)``. In
BENCHMARKS.md a history table starts at the marker line ``<!-- history:<table> -->``, followed by
its header and separator rows; a new row goes after the table's last row. A table that is not
there yet is added at the end of the file under a "History: <table>" heading. The file is
rewritten atomically (temporary name, then rename), so an interrupted script never truncates it.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BENCHMARKS = REPO / "BENCHMARKS.md"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_gib() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        return 0.0


def machine() -> str:
    """One line: CPU model and count, memory, GPU (if torch sees one), Python and torch versions."""
    parts = [f"{os.cpu_count()} x {_cpu_model()}", f"{_memory_gib():.0f} GiB"]
    torch = sys.modules.get("torch")
    if torch is not None:
        if torch.cuda.is_available():
            parts.append(torch.cuda.get_device_name(0))
        parts.append(f"torch {torch.__version__}")
    parts.append(f"Python {platform.python_version()}")
    return ", ".join(parts)


def load_note() -> str:
    """The 1-minute load average against the core count: how shared the machine was."""
    return f"load {os.getloadavg()[0]:.1f} / {os.cpu_count()} cores"


def append_row(table: str, columns: Sequence[str], values: Sequence[object], path: Path = BENCHMARKS) -> None:
    """Appends ``date | machine | values...`` to the history table ``table`` of ``path``."""
    if len(columns) != len(values):
        raise ValueError(f"append_row: {len(columns)} columns but {len(values)} values")
    cells = [time.strftime("%Y-%m-%d %H:%M"), machine(), *(str(v) for v in values)]
    row = "| " + " | ".join(c.replace("|", "/") for c in cells) + " |"
    marker = f"<!-- history:{table} -->"
    text = path.read_text() if path.is_file() else "# Benchmarks\n"
    lines = text.splitlines()
    if marker in lines:
        i = lines.index(marker) + 1
        while i < len(lines) and lines[i].startswith("|"):
            i += 1
        lines.insert(i, row)
    else:
        header = ["date", "machine", *columns]
        lines += ["", f"### History: {table}", "", marker, "| " + " | ".join(header) + " |",
                  "|" + "---|" * len(header), row]
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)
    print(f"appended a row to {path.name} ({table})")
