"""`datagen` command-line errors: one clear line, exit status 2, no traceback, nothing half-written."""

from __future__ import annotations

import subprocess
import sys

import pytest


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "datagen.cli", *args], capture_output=True, text=True,
                          timeout=120)


def _one_line_error(proc: subprocess.CompletedProcess, needle: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert "Traceback" not in proc.stderr
    assert needle in lines[-1], proc.stderr
    assert sum("error" in ln for ln in lines) == 1


def test_unknown_category(tmp_path):
    _one_line_error(run("meshes", "--category", "teapot", "--count", "1", "--out", str(tmp_path)),
                    "unknown category 'teapot'")
    assert not any(tmp_path.iterdir())


def test_unknown_split(tmp_path):
    _one_line_error(run("meshes", "--split", "dev", "--count", "1", "--out", str(tmp_path)), "unknown split 'dev'")


@pytest.mark.parametrize("count", ["0", "-3", "two"])
def test_non_positive_count(tmp_path, count):
    _one_line_error(run("meshes", "--count", count, "--out", str(tmp_path)), "positive integer")


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _one_line_error(run("meshes", "--category", "can", "--count", "1", "--out", str(blocker / "lib")),
                    "cannot create output folder")


def test_priors_bad_count_and_suffix(tmp_path):
    _one_line_error(run("priors", "--per-category", "0", "--out", str(tmp_path / "p.npy")), "positive integer")
    _one_line_error(run("priors", "--per-category", "1", "--out", str(tmp_path / "p.txt")), ".npy")


def test_meshes_cli_writes_library(tmp_path):
    proc = run("meshes", "--category", "laptop", "--split", "test", "--count", "1", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "obj_models" / "test.pkl").is_file()
    assert (tmp_path / "models" / "test" / "laptop" / "laptop_test_s0_0000" / "model.glb").is_file()
