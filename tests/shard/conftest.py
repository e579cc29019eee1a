"""The shard tests' small run: two sample models rendered into two frames, with priors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig, RenderConfig
from kgdata.io.priors import write_category
from kgdata.normalize.stage import run_normalize
from kgdata.render.stage import run_render
from tests.conftest import REPO, link_sample_meshes
from tests.prior_fixtures import synthetic_prior


@pytest.fixture(scope="package")
def original(tmp_path_factory) -> Path:
    """``<tmp>/run/scenes`` rendered from models in ``<tmp>/elsewhere/models`` (so the labels
    point out of the run), with priors in ``<tmp>/run/priors``."""
    root = tmp_path_factory.mktemp("relocate")
    raw = link_sample_meshes(root / "raw", ("mug/mug_000", "bowl/bowl_000"))
    models = root / "elsewhere" / "models"
    assert run_normalize(NormalizeConfig(points=512), raw, models, LocalExecutor(1),
                         figure=False)["counts"]["failed"] == 0
    render = RenderConfig(models=[models], backgrounds=[REPO / "samples" / "backgrounds" /
                                                          "table_000"], frames=2,
                          frames_per_scene=2, objects=2, min_visible_px=150, seed=3,
                          contact_sheet=False, textures="flat", shadows=False)
    assert run_render(render, root / "run" / "scenes", LocalExecutor(1))["frames_written"] == 2
    rng = np.random.default_rng(0)
    for name in ("mug", "bowl"):
        write_category(root / "run" / "priors" / name,
                       synthetic_prior(name, rng.uniform(-0.3, 0.3, (32, 3))))
    return root
