"""Atomic file writes.

Files are written to a temporary name in the destination folder and renamed into place, so a
killed run never leaves a half-written file under its final name (``os.replace`` is atomic on
POSIX within one file system).
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from kgdata.errors import OutputError

# mkstemp creates files readable by the owner only; outputs get the usual umask permissions.
_UMASK = os.umask(0)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK


#: ``errno`` values of a failed write that are the disk's or the folder's fault, not a bug.
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS, errno.EFBIG,
                          errno.EACCES, errno.EPERM})
#: Names :func:`atomic_path` gives its temporary files: ``.<stem>.<8 random>.tmp<suffix>``.
TEMP_NAME = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[^.]+)?$")


def write_failure(exc: BaseException) -> str | None:
    """A one-line reason when ``exc`` is a write failure of the disk or folder (disk full, I/O
    error, read-only, permission), else ``None``. HDF5 reports ENOSPC in its message only (as
    an ``OSError`` or a ``RuntimeError``)."""
    text = str(exc)
    code = getattr(exc, "errno", None)
    if isinstance(exc, OSError) and code in WRITE_ERRNOS:
        return f"cannot write: {exc.strerror or os.strerror(code)}"
    if "No space left" in text or "file write failed" in text:
        return "cannot write: No space left on device" if "No space" in text else \
            f"cannot write: {text.splitlines()[0][:200]}"
    return None


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` when the block succeeds.

    The temporary name keeps the suffix of ``path`` so that writers choosing a format by
    extension (trimesh, cv2) still work. A write failure of the disk or folder (disk full, I/O
    error, read-only) becomes an :class:`~kgdata.errors.OutputError` naming ``path``; the
    temporary file is removed.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}",
                                   dir=path.parent)
        os.close(fd)
        os.chmod(tmp, _FILE_MODE)
    except OSError as exc:
        reason = write_failure(exc)
        if reason is None:
            raise
        raise OutputError(path, reason) from None
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except (OSError, RuntimeError) as exc:
        tmp_path.unlink(missing_ok=True)
        reason = write_failure(exc)
        if reason is None:
            raise
        raise OutputError(path, reason) from None
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def clean_temp_files(folder: str | Path) -> list[Path]:
    """Remove the temporary files a killed or failed write left under ``folder`` (recursively;
    only names :func:`atomic_path` makes). Returns what was removed."""
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for path in folder.rglob(".*.tmp*"):
        if TEMP_NAME.match(path.name) and path.is_file() and not path.is_symlink():
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON (stable bytes for equal content)."""
    write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def write_npy(path: str | Path, array: np.ndarray) -> None:
    """Write one array in ``.npy`` format atomically."""
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array), allow_pickle=False)
    write_bytes(path, buffer.getvalue())


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
