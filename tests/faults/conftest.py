"""The fault tests' small recipe: every stage on four sample meshes."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.run_fixtures import make_project


@pytest.fixture
def small_recipe(tmp_path) -> Path:
    """Every stage on four sample meshes: two scenes of two frames, a coarse grasp grid."""
    return make_project(tmp_path / "project") / "recipes" / "small.toml"
