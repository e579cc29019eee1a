"""Priors without a prior stage (a synthetic :class:`~kgdata.io.priors.CategoryPrior`, a mug's
point cloud of known bbox) and normalised procedural instances for the prior stage, built once
per session (a plugin of tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig, PriorConfig
from kgdata.io.priors import CategoryPrior
from kgdata.normalize.stage import run_normalize
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import generate_instance


def synthetic_prior(category: str, points: np.ndarray) -> CategoryPrior:
    deltas = np.zeros((2, len(points), 3), np.float32)
    return CategoryPrior(category, points.astype(np.float32), points.astype(np.float32),
                         np.zeros((2, len(points), 3), np.float32), deltas,
                         np.zeros((len(points), 3)), np.zeros((len(points), 3)),
                         [{"key": "a", "points_sha256": "0"}, {"key": "b", "points_sha256": "1"}],
                         {"options": PriorConfig(points=len(points)).model_dump(mode="json")})


def mug_points(n: int = 4000, seed: int = 0) -> np.ndarray:
    """A mug in the NOCS frame, from geometry: body a cylinder of radius 0.3 and height 0.7
    about y through (0, 0, 0), handle a bar from x = 0.3 to 0.5 (then bbox-centred and scaled
    to diagonal 1)."""
    rng = np.random.default_rng(seed)
    angle, height = rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.35, 0.35, n)
    body = np.column_stack([0.3 * np.cos(angle), height, 0.3 * np.sin(angle)])
    handle = np.column_stack([rng.uniform(0.3, 0.5, n // 4), rng.uniform(-0.15, 0.15, n // 4),
                              rng.uniform(-0.03, 0.03, n // 4)])
    points = rng.permutation(np.vstack([body, handle]))
    return (points - MUG_CENTRE) / MUG_DIAGONAL


#: The bbox of that mug before normalisation: x -0.3..0.5, y -0.35..0.35, z -0.3..0.3.
MUG_CENTRE, MUG_DIAGONAL = np.array([0.1, 0.0, 0.0]), float(np.linalg.norm([0.8, 0.7, 0.6]))
NP = 128


def write_meshes(root: Path, category: str, count: int, seed: int = 0) -> None:
    for k in range(count):
        mesh = generate_instance(category, unit_rng(seed, "test-prior", f"{category}/{k}"))
        path = root / category / f"{category}_{k:03d}" / "model.obj"
        path.parent.mkdir(parents=True, exist_ok=True)
        mesh.export(path)


def normalized(root: Path, src: Path, points: int = 2 * NP) -> Path:
    run_normalize(NormalizeConfig(orient="none", points=points), src, root, LocalExecutor(1))
    return root


@pytest.fixture(scope="session")
def models(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("raw")
    write_meshes(src, "mug", 6)
    write_meshes(src, "can", 4)
    return normalized(tmp_path_factory.mktemp("models"), src)
