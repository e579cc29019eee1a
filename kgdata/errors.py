"""Exceptions raised by kgdata.

Every error caused by bad input names the offending file and the reason, so that a batch
report can list it and a user can fix it without reading a traceback.
"""

from __future__ import annotations

from pathlib import Path


class KgdataError(Exception):
    """Base class of all errors kgdata raises on purpose."""


class PathError(KgdataError):
    """An error about one file or folder.

    Parameters
    ----------
    path
        The file or folder at fault.
    reason
        What is wrong with it, in words a user can act on.
    """

    def __init__(self, path: str | Path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self):  # keep the two fields when crossing process boundaries
        return (type(self), (self.path, self.reason))


class InputError(PathError):
    """An input file or folder that cannot be used."""


class OutputError(PathError):
    """An output that cannot be written: disk full, an I/O error, a read-only folder.

    Raised by :mod:`kgdata.io.atomic` in place of the ``OSError``; the temporary file is
    removed, so nothing half-written stays behind.
    """


class ConfigError(KgdataError):
    """A recipe or option that fails validation; the message names the key."""
