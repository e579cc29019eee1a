"""Raw meshes written for the normalize tests, and a digest of a normalised tree."""

from __future__ import annotations

import hashlib
from pathlib import Path

import trimesh


def export(mesh: trimesh.Trimesh, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def tree_digest(root: Path, names=("model.obj", "bbox.txt", "points.npy", "meta.json")) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.name in names}
