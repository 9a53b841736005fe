"""bench/record.py: history rows land in their own table, in order, and a missing table is created."""

from __future__ import annotations

import pytest

from bench.record import append_row


def test_rows_go_to_the_end_of_their_table(tmp_path):
    path = tmp_path / "B.md"
    path.write_text("# B\n\n<!-- history:a -->\n| date | machine | x |\n|---|---|---|\n| old | m | 1 |\n\ntext after\n")
    append_row("a", ["x"], [2], path)
    append_row("a", ["x"], ["3|4"], path)
    lines = path.read_text().splitlines()
    i = lines.index("<!-- history:a -->")
    assert lines[i + 3] == "| old | m | 1 |"
    assert lines[i + 4].endswith("| 2 |") and lines[i + 5].endswith("| 3/4 |")
    assert lines[i + 6] == "" and lines[i + 7] == "text after"


def test_a_new_table_is_added_with_its_header(tmp_path):
    path = tmp_path / "B.md"
    path.write_text("# B\n")
    append_row("speed", ["fps", "load"], [9.5, "low"], path)
    append_row("speed", ["fps", "load"], [9.7, "low"], path)
    text = path.read_text()
    assert text.count("<!-- history:speed -->") == 1
    assert "| date | machine | fps | load |" in text
    rows = [line for line in text.splitlines() if line.startswith("| 20")]
    assert [r.split(" | ")[-2] for r in rows] == ["9.5", "9.7"]


def test_columns_and_values_must_match(tmp_path):
    with pytest.raises(ValueError, match="2 columns but 1 values"):
        append_row("a", ["x", "y"], [1], tmp_path / "B.md")
