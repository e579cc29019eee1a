"""Content hashes of files (provenance records, resume checks, shard checksums) and the input
hash a work unit records so that a rerun skips it when nothing it depends on changed."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes, read in 1 MiB blocks (bounded memory for large files)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def array_digest(array: np.ndarray) -> str:
    """Hex sha256 of an array's dtype, shape and bytes (C order)."""
    array = np.ascontiguousarray(array)
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.tobytes())
    return digest.hexdigest()


def payload_digest(payload: Any, files: Sequence[str | Path] = ()):
    """sha256 (a ``hashlib`` object, to update further) of ``payload`` as JSON with sorted
    keys, then of the bytes of ``files`` in order."""
    digest = hashlib.sha256(json.dumps(payload, sort_keys=True).encode())
    for path in files:
        with open(path, "rb") as handle:
            while block := handle.read(1 << 20):
                digest.update(block)
    return digest


def input_hash(payload: Any, files: Sequence[str | Path] = ()) -> str:
    """Hex :func:`payload_digest`: what a unit records of its inputs (options, format and
    version in ``payload``; source files by content)."""
    return payload_digest(payload, files).hexdigest()
