"""One writer per run folder: two `pipeline train` into one --out, the second stops at once with one line naming
the folder, the holder's host and pid, and the first's log is whole; after kill -9 the lock it left is stale and
`--resume` takes it over."""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time

from tests.helpers import write_config


def _train(path, run, *extra):
    return [sys.executable, "-m", "pipelines.cli", "train", "--config", str(path), "--out", str(run), *extra]


def _wait_for(path, proc, seconds=120.0):
    t = time.time()
    while not path.exists():
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert time.time() - t < seconds, f"{path} did not appear"
        time.sleep(0.1)


def _epochs(run):
    with open(run / "train_log.csv") as fh:
        return [int(r["epoch"]) for r in csv.DictReader(fh)]


def test_a_second_writer_stops_at_once_and_the_log_stays_whole(tiny_world, tmp_path):
    path = write_config(tiny_world, train={"epochs": 12, "val_frames": 0})
    run = tmp_path / "run"
    first = subprocess.Popen(_train(path, run), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(run / ".lock", first)
    second = subprocess.run(_train(path, run), capture_output=True, text=True, timeout=300)
    still_running = first.poll() is None
    out, err = first.communicate(timeout=600)
    assert first.returncode == 0, err[-2000:]
    assert still_running, "the first run ended before the second started: the test proves nothing"
    assert second.returncode == 2
    line = second.stderr.strip().splitlines()[-1]
    assert line.startswith(f"error: run folder {run} is being written by pid {first.pid} on host "
                           f"{socket.gethostname()} since "), line
    assert _epochs(run) == list(range(12)) and not (run / ".lock").exists()


def test_after_kill_9_the_stale_lock_is_taken_over_and_training_resumes(tiny_world, tmp_path):
    path = write_config(tiny_world, train={"epochs": 8, "val_frames": 0})
    run = tmp_path / "run"
    proc = subprocess.Popen(_train(path, run), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    _wait_for(run / "checkpoints" / "last.pt", proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert f'"pid": {proc.pid}' in (run / ".lock").read_text()  # left behind, naming a dead pid
    resumed = subprocess.run(_train(path, run, "--resume"), capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"taking over the lock of pid {proc.pid}, which is no longer running" in resumed.stderr
    assert _epochs(run) == list(range(8)) and not (run / ".lock").exists()
