"""Shared fixtures: the third-party test data set and small temporary inputs; the expensive inputs
of tests in several folders come from the fixture modules listed in :data:`pytest_plugins`."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The sample background most tests render on.
TABLE = REPO / "samples" / "backgrounds" / "table_000"

#: Expensive inputs that tests in several folders share, each built once per session (a module
#: another one imports comes first, so that its asserts are rewritten).
pytest_plugins = [
    "tests.prior_fixtures",
    "tests.appearance_fixtures",
    "tests.export_fixtures",
    "tests.render_fixtures",
    "tests.run_fixtures",
    "tests.shard_fixtures",
    "tests.trainer_fixtures",
]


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


def normalized_models(raw: Path, out: Path, seed: int = 0) -> Path:
    """The meshes of ``raw`` normalised (default options, ``seed``) into
    ``out/models/<raw folder name>``, for a render into ``out``: a copy of the render's folder
    then takes its models along (frames name their model by a path relative to the folder)."""
    from kgdata.batch.executors import LocalExecutor
    from kgdata.config import NormalizeConfig
    from kgdata.normalize.stage import run_normalize

    models = out / "models" / raw.name
    report = run_normalize(NormalizeConfig(seed=seed), raw, models, LocalExecutor(1))
    assert not report["failed"], report["failed"]
    return models


def warm_up_in_a_new_process(module: str) -> float:
    """Seconds ``python -m <module>`` (a kernel warm-up) says it spent compiling, run in a
    process of its own: what it loads from numba's on-disk cache costs nothing."""
    import re
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", module], capture_output=True, text=True,
                            timeout=600, check=True)
    return float(re.search(r"([\d.]+) s compiling", result.stderr).group(1))
