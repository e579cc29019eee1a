"""What the exports share: finding a run's stage folders, placing files by hard link or copy,
and writing the whole export into a temporary folder that is renamed into place at the end.

An export is all or nothing: everything is written under ``<out parent>/.<out name>.partial-
<pid>`` and renamed to ``<out>`` only when every file is there, so a killed or failed export
never leaves a folder that looks complete.

An export never destroys what it did not make. Before anything is written (the temporary
folder included) it refuses an ``<out>`` that is, contains or lies inside one of its input
trees (the run, its scenes, labels, graspness or model folders), and an existing ``<out>``
unless ``force``; even then it replaces only a folder whose ``export.json`` records an export
of the same format, and only after the new export is complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path

from kgdata.errors import InputError, KgdataError
from kgdata.io import nocs
from kgdata.io.lock import tree_relation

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


def refuse_overlap(out: Path, inputs: Iterable[Path]) -> None:
    """Refuse an output folder that is, contains or lies inside an input tree (links resolved):
    writing or replacing it would destroy the input.

    Raises
    ------
    ExportError
        Naming both folders.
    """
    for source in inputs:
        if source is None or not Path(source).exists():
            continue
        relation = tree_relation(out, source)
        if relation is not None:
            raise ExportError(f"{out}: the export's output {relation} its input {source}; "
                              "write the export to a folder outside the run")


def refuse_replacing(out: Path, export_format: str) -> None:
    """Refuse to replace an existing ``out`` that is not an export of ``export_format`` (its
    ``export.json`` says what made it): ``--force`` replaces only kgdata's own exports.

    Raises
    ------
    ExportError
        ``out`` is a file, or a folder without a readable ``export.json`` of that format.
    """
    if not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder; remove it or choose another --out")
    record = out / "export.json"
    try:
        found = json.loads(record.read_text("utf-8")).get("format")
    except (OSError, ValueError, AttributeError):
        found = None
    if found != export_format:
        what = f"an export of {found}" if isinstance(found, str) else "not a kgdata export"
        raise ExportError(f"{out}: --force replaces only a {export_format} export, and this "
                          f"folder is {what} ({record} does not record one); remove it "
                          "yourself or choose another --out")


@contextlib.contextmanager
def staged_output(out: Path, export_format: str, inputs: Iterable[Path | None],
                  force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; rename it to ``out`` when the block succeeds
    (removing it when the block fails).

    Parameters
    ----------
    out
        The export's folder.
    export_format
        The ``format`` its ``export.json`` records (what ``force`` may replace).
    inputs
        The folders the export reads (``None`` entries are ignored).

    Raises
    ------
    ExportError
        ``out`` overlaps an input, or exists and ``force`` is false or it is not an export of
        ``export_format`` (raised before anything is written).
    """
    out = Path(out).absolute()
    refuse_overlap(out, [p for p in inputs if p is not None])
    if out.exists() or out.is_symlink():
        if not force:
            raise ExportError(f"{out}: exists; remove it or pass --force to replace it")
        refuse_replacing(out, export_format)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
    except OSError as exc:
        raise ExportError(f"{out.parent}: cannot write the export here ({exc.strerror})") from None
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
