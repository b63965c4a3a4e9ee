"""The per-process scratch folder in TMPDIR: `process_folder()`, `remove_stale()`.

What a process writes for a while (the FMU extractions of orchestrator/fmi/files.py, the
copies out of SSP archives of orchestrator/ssp/reader.py) lives in one folder
`<PREFIX>*` holding a file `.lock` the process holds an flock on while it lives. The
folder is removed when the process exits; a process that is killed cannot, so
`remove_stale` removes every such folder whose lock nobody holds (called by every process
at exit and by a sweep at its end).
"""
from __future__ import annotations

import atexit
import errno
import fcntl
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

PREFIX = "usv-cosim-run-"
_LOCK = ".lock"
_root: tuple[int, Path, Any] | None = None  # (pid, folder, the open lock file) of this process


def process_folder() -> Path:
    """This process's scratch folder (created and locked at the first call; a process
    forked from one that had a folder gets its own)."""
    global _root
    if _root is None or _root[0] != os.getpid():
        folder = Path(tempfile.mkdtemp(prefix=PREFIX))
        lock = (folder / _LOCK).open("w")
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        _root = (os.getpid(), folder, lock)
    return _root[1]


def remove_stale() -> list[Path]:
    """Remove the scratch folders in TMPDIR left by processes that were killed (no process
    holds their lock; a folder without a lock file counts once it is a minute old). Returns them."""
    removed = []
    for folder in Path(tempfile.gettempdir()).glob(f"{PREFIX}*"):
        try:
            lock = (folder / _LOCK).open("r+")
        except FileNotFoundError:  # being created right now, or broken
            try:
                stale = time.time() - folder.stat().st_mtime > 60
            except OSError:
                continue
            if stale:
                shutil.rmtree(folder, ignore_errors=True)
                removed.append(folder)
            continue
        except OSError:  # another user's, or not a folder
            continue
        with lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # held: its process is alive
                continue
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def tmpdir_problem(exc: OSError) -> str:
    """What a failed write into TMPDIR means for the user: the disk is full, else the OS's
    reason; and the fix."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"the disk is full ({exc.strerror}): free space there, or set TMPDIR to a folder on a disk with "
                "room")
    return f"{exc.strerror or exc}: check that folder (permissions, space), or set TMPDIR to another one"


@atexit.register
def _cleanup() -> None:
    if _root is not None and _root[0] == os.getpid():
        shutil.rmtree(_root[1], ignore_errors=True)
        _root[2].close()
    remove_stale()
