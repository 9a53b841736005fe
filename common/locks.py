"""One writer per folder: a lock file that names its holder, released when the holder exits.

``FolderLock(folder, what)`` takes ``folder/.lock`` (or ``name``) with an exclusive ``flock``: the kernel
drops it when the holding process ends in any way (kill -9 included), so a lock left by a dead process
is stale by construction and the next writer takes it over. The file holds the holder's host, pid,
start time and command, for the one line a second writer stops with::

    run folder runs/default is being written by pid 4242 on host ws1 since 2026-12-22 10:00:01
    (pipeline run train-eval ...); wait for it to end or stop it (lock file runs/default/.lock)

With ``wait`` a second process waits for the holder instead (a reader that needs what the holder
writes: a training run whose frames another run is checking or rendering), saying so once.

Release removes the file. One left by a process that was killed names a pid that is no longer alive on
this host: it is stale, and the next writer takes it over (and says so). A forked child (a DataLoader or
pose worker) shares its parent's lock and never takes or releases one itself. ``flock`` needs a local
file system (or NFS v4); the lock is for writers on one host.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path

from common.errors import UserError

LOCK_FILE = ".lock"


class FolderLock:
    """An exclusive writer's lock on a folder (see the module doc); a context manager."""

    def __init__(self, folder: str | Path, what: str = "folder", name: str = LOCK_FILE, wait: bool = False):
        self.folder = Path(folder)
        self.path = self.folder / name
        self.what = what
        self.wait = wait  # a held lock: wait for its holder to end (saying so once) instead of stopping
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        import fcntl

        self.folder.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read(fd)
                if not self.wait:
                    os.close(fd)
                    raise UserError(f"{self.what} {self.folder} is being written by {_describe(holder)}; wait for it "
                                    f"to end or stop it (lock file {self.path})") from None
                print(f"{self.what} {self.folder} is being written by {_describe(holder)}: waiting for it",
                      file=sys.stderr, flush=True)
                fcntl.flock(fd, fcntl.LOCK_EX)
            try:  # the holder before may have removed the file between our open and flock: lock the one there now
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        old = _read(fd)
        if old.get("pid") and old.get("host") == socket.gethostname() and not pid_alive(int(old["pid"])):
            print(f"{self.path}: taking over the lock of pid {old['pid']}, which is no longer running",
                  file=sys.stderr)
        me = {"host": socket.gethostname(), "pid": os.getpid(), "since": time.strftime("%Y-%m-%d %H:%M:%S"),
              "command": " ".join(sys.argv)[:300]}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(me) + "\n").encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.unlink(self.path)  # while still held: the next writer opens a new file
            except FileNotFoundError:
                pass
            os.close(self._fd)  # closing drops the flock
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read(fd: int) -> dict:
    try:
        return json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (ValueError, OSError):
        return {}


def pid_alive(pid: int) -> bool:
    """Whether a process of this pid runs on this host."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _describe(holder: dict) -> str:
    if not holder:
        return "another process"
    return (f"pid {holder.get('pid')} on host {holder.get('host')} since {holder.get('since')} "
            f"({holder.get('command', '')})")
