"""Shared fixtures: the third-party test data set and small temporary inputs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_data_root() -> Path:
    """``$KGDATA_TEST_DATA``, default ``../shared/data`` beside the checkout, as an absolute
    path (tests link its folders into temporary trees: a relative target would dangle)."""
    return Path(os.environ.get("KGDATA_TEST_DATA", REPO.parent / "shared" / "data")).resolve()


@pytest.fixture(scope="session")
def test_data() -> Path:
    """The real third-party data; tests that need it skip cleanly when it is absent."""
    root = test_data_root()
    if not (root / "meshes").is_dir():
        pytest.skip(f"third-party test data not found at {root} (set KGDATA_TEST_DATA)")
    return root


def link_sample_meshes(root: Path, names) -> Path:
    """``root/<category>/<instance>`` links to those of ``samples/meshes``: a small raw tree."""
    for name in names:
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).symlink_to(REPO / "samples" / "meshes" / name)
    return root
