"""The export tests' run folder: 24 frames rendered 6 per scene (not CAMERA's 10) and priors,
built once per session (a plugin of tests/conftest.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import RenderConfig
from kgdata.io.priors import write_category
from kgdata.render.stage import run_render
from tests.conftest import TABLE, link_sample_meshes, normalized_models
from tests.prior_fixtures import mug_points, synthetic_prior

SUBSET = ("bottle/bottle_001", "bowl/bowl_000", "camera/camera_000", "can/can_001",
          "laptop/laptop_000", "mug/mug_000")


#: ShapeNet synsets of the six categories (the released CAMERA meta.txt column 3).
SHAPENET = {"bottle": "02876657", "bowl": "02880940", "camera": "02942699", "can": "02946921",
            "laptop": "03642806", "mug": "03797390"}


@pytest.fixture(scope="session")
def run(tmp_path_factory) -> tuple[Path, dict]:
    """A run folder: 24 frames rendered 6 per scene (not CAMERA's 10), and priors."""
    raw = link_sample_meshes(tmp_path_factory.mktemp("raw") / "meshes", SUBSET)
    root = tmp_path_factory.mktemp("run")
    config = RenderConfig(models=[normalized_models(raw, root / "scenes", seed=4)],
                          backgrounds=[TABLE], frames=24, frames_per_scene=6,
                          objects=4, min_visible_px=150, seed=4, contact_sheet=False)
    report = run_render(config, root / "scenes", LocalExecutor(2))
    assert report["frames_written"] == 24
    rng = np.random.default_rng(1)
    for name in SHAPENET:
        points = mug_points(32, 3)[:32] if name == "mug" else rng.uniform(-0.3, 0.3, (32, 3))
        write_category(root / "priors" / name, synthetic_prior(name, points))
    return root, report


def _copy_scenes(run_root: Path, tmp_path: Path) -> Path:
    """A copy of the run's scenes (``tmp_path/run/scenes``, frame files linked), to damage."""
    copy = tmp_path / "run"
    shutil.copytree(run_root / "scenes", copy / "scenes", symlinks=True)
    return copy
