"""A folder lock held by another process: a writer stops at once with one line, a waiting reader takes it when
the holder lets go (and not before), and the file it then holds is the live one."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from common.errors import UserError
from common.locks import FolderLock

HOLD = """
import sys, time
from common.locks import FolderLock
with FolderLock(sys.argv[1], "shard 0 of 1 of the dataset", name=".lock-shard"):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
    print("releasing", time.time(), flush=True)
"""


def test_a_waiting_reader_takes_the_lock_when_its_holder_lets_go(tmp_path) -> None:
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path), "1.5"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(UserError, match=rf"shard 0 of 1 of the dataset {tmp_path} is being written by pid "
                                            rf"{holder.pid} on host"):
            FolderLock(tmp_path, "shard 0 of 1 of the dataset", name=".lock-shard").acquire()
        lock = FolderLock(tmp_path, "shard 0 of 1 of the dataset", name=".lock-shard", wait=True).acquire()
        acquired = time.time()
        releasing = float(holder.stdout.readline().split()[1])
        assert acquired >= releasing  # it waited for the holder to let go
        assert f'"pid": {os.getpid()}' in (tmp_path / ".lock-shard").read_text()  # the live file, naming it
        lock.release()
        assert not (tmp_path / ".lock-shard").exists()
    finally:
        holder.wait(timeout=30)
