"""Signed distance grids in SDFGen's text format (``.sdf``), the one dex-net reads
(``meshpy.SdfFile``) and GraspNet's evaluation loads beside each ``textured.obj``.

Format (ASCII, one item per line)::

    nx ny nz                 grid dimensions (nodes per axis)
    ox oy oz                 position of node (0, 0, 0), the mesh's units (here metres)
    h                        node spacing (the same on every axis)
    d(0,0,0)                 then nx * ny * nz values, one per line, x fastest:
    d(1,0,0)                 for k in z: for j in y: for i in x: d(i, j, k)
    ...

Node (i, j, k) sits at ``origin + h * (i, j, k)``; d is the signed distance from it to the
surface, negative inside. dex-net reads the grid as ``data[i][j][k]`` with that loop order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kgdata.io.atomic import write_bytes


def encode_sdf(values: np.ndarray, origin: np.ndarray, spacing: float) -> bytes:
    """The ``.sdf`` text of a grid.

    Parameters
    ----------
    values
        (nx, ny, nz) signed distances (negative inside), indexed [i, j, k] = node
        ``origin + spacing * (i, j, k)``.
    origin
        (3,) position of node (0, 0, 0).
    spacing
        Node spacing, the unit of ``origin`` and ``values``.
    """
    values = np.asarray(values, np.float64)
    if values.ndim != 3:
        raise ValueError(f"expected an (nx, ny, nz) grid, got shape {values.shape}")
    header = (" ".join(str(n) for n in values.shape) + "\n"
              + " ".join(f"{v:.9g}" for v in np.asarray(origin, np.float64)) + "\n"
              + f"{float(spacing):.9g}\n")
    lines = np.char.mod("%.6g", values.ravel(order="F"))  # x fastest, then y, then z
    return header.encode() + "\n".join(lines.tolist()).encode() + b"\n"


def write_sdf(path: Path, values: np.ndarray, origin: np.ndarray, spacing: float) -> None:
    """Write a grid as ``.sdf`` atomically (:func:`encode_sdf`)."""
    write_bytes(path, encode_sdf(values, origin, spacing))
