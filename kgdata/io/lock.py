"""The lock of an output tree: ``<out>/.kgdata.lock``, held by a running ``kgdata run``; and
the check that an output folder can be written at all (:func:`refuse_unwritable`).

A run holds the file exclusively (``fcntl.flock``) for its whole life and writes its holder
(host and pid) into it; its lock covers every folder below ``<out>``. Stage commands and the
library's stages check it before writing (:func:`refuse_if_running`), so nothing writes into a
tree another process's run is writing.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from collections.abc import Iterator
from pathlib import Path

from kgdata.errors import KgdataError, OutputError

LOCK_NAME = ".kgdata.lock"

#: Lock files this process holds (its own stages may write under them).
HELD: set[Path] = set()


class RunLocked(KgdataError):
    """Another kgdata run holds the output folder."""


def refuse_unwritable(folder: Path) -> None:
    """Refuse an output folder that cannot be written, before anything is: the folder, or the
    nearest folder above it that exists, is a file, on a read-only file system, or not writable
    by this user.

    Raises
    ------
    OutputError
        Naming the folder and why.
    """
    folder = Path(os.path.abspath(folder))
    existing = next(p for p in (folder, *folder.parents) if p.exists())
    if not existing.is_dir():
        raise OutputError(folder, f"cannot be made: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        read_only = os.statvfs(existing).f_flag & os.ST_RDONLY
        why = "on a read-only file system" if read_only else "not writable by this user"
        raise OutputError(folder, f"cannot be written: {existing} is {why}")


def refuse_if_running(folder: Path) -> None:
    """Refuse to write into ``folder`` while a ``kgdata run`` of another process holds it or
    any folder above it (the run's lock covers its whole output tree).

    Raises
    ------
    RunLocked
        Naming the folder, the run's output folder and the holder.
    """
    folder = Path(os.path.abspath(folder))
    for parent in (folder, *folder.parents):
        lock = parent / LOCK_NAME
        if lock in HELD or not lock.is_file():
            continue
        try:
            handle = open(lock)
        except OSError:
            continue
        with handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = handle.read().strip() or "another process"
                where = "here" if parent == folder else f"into {parent}"
                raise RunLocked(f"{folder}: a kgdata run is writing {where} ({holder}); wait "
                                "for it to finish or stop it, then run again") from None
            fcntl.flock(handle, fcntl.LOCK_UN)


@contextlib.contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """Hold the exclusive lock of an output folder for the block (refused while another run
    holds it or a folder above it, and when it cannot be written: nothing is made then)."""
    out = Path(os.path.abspath(out))
    refuse_unwritable(out)
    if out.parent != out:
        refuse_if_running(out.parent)
    out.mkdir(parents=True, exist_ok=True)
    handle = open(out / LOCK_NAME, "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise RunLocked(f"{out}: another kgdata run is writing here ({holder}); wait for it "
                        "to finish or stop it, then run again") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
    handle.flush()
    HELD.add(out / LOCK_NAME)
    try:
        yield
    finally:
        HELD.discard(out / LOCK_NAME)
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


def tree_relation(out: Path, source: Path, as_written: bool = False) -> str | None:
    """How the folder ``out`` stands to the tree ``source``, with links resolved: ``"is"``,
    ``"lies inside"``, ``"contains"``, or ``None`` when they are apart. With ``as_written``
    the absolute paths as given are compared too (a link inside ``source`` that leads out of
    it still counts as inside). What a command may not write over is its own input."""
    pairs = [(Path(os.path.realpath(out)), Path(os.path.realpath(source)))]
    if as_written:
        pairs.insert(0, (Path(os.path.abspath(out)), Path(os.path.abspath(source))))
    for target, tree in pairs:
        if target == tree:
            return "is"
        if tree in target.parents:
            return "lies inside"
        if target in tree.parents:
            return "contains"
    return None
