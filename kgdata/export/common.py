"""What the exports share: finding a run's stage folders, placing files by hard link or copy,
and writing the whole export into a temporary folder that is renamed into place at the end.

An export is all or nothing: everything is written under ``<out parent>/.<out name>.partial-
<pid>`` and renamed to ``<out>`` only when every file is there, so a killed or failed export
never leaves a folder that looks complete. An existing ``<out>`` is refused unless ``force``,
and then replaced only after the new export is complete.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from kgdata.errors import InputError, KgdataError
from kgdata.io import nocs

LINK_MODES = ("hardlink", "copy")


class ExportError(KgdataError):
    """An export that cannot be made as asked (before any file is written)."""


def scenes_folder(run: Path) -> Path:
    """The render output of a run folder (``<run>/scenes``), or ``run`` itself when it holds
    scene folders. Raises :class:`InputError` when neither does."""
    run = Path(run)
    for candidate in (run / "scenes", run):
        if candidate.is_dir() and nocs.scene_dirs(candidate):
            return candidate
    raise InputError(run, "no rendered scenes (<scene:05d>/ folders in the run or in its "
                     "scenes/): the render stage is missing; run kgdata render first")


def stage_folder(run: Path, name: str) -> Path | None:
    """``<run>/<name>`` when it is a folder, else ``None``."""
    path = Path(run) / name
    return path if path.is_dir() else None


def place_file(source: Path, target: Path, mode: str) -> str:
    """Put ``source``'s bytes at ``target``: a hard link (``mode`` "hardlink", falling back to a
    copy where the file system refuses one) or a copy. Returns "link" or "copy"."""
    target.parent.mkdir(parents=True, exist_ok=True)
    if mode == "hardlink":
        try:
            os.link(source, target)
            return "link"
        except OSError:
            pass
    shutil.copyfile(source, target)
    return "copy"


@contextlib.contextmanager
def staged_output(out: Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; rename it to ``out`` when the block succeeds
    (removing it when the block fails).

    Raises
    ------
    ExportError
        ``out`` exists and ``force`` is false (raised before anything is written).
    """
    out = Path(out).absolute()
    if out.exists() and not force:
        raise ExportError(f"{out}: exists; remove it or pass --force to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        old = out.parent / f".{out.name}.replaced-{os.getpid()}"
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
