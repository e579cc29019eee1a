"""The contract tests' shared fixtures: the consumers' code (``../shared/consumers``, or
``$KGDATA_CONSUMERS``) and one run of the demo recipe that every consumer reads.

The consumers are the field's own readers (SPD, NOCS, graspnetAPI), unmodified: these tests
run them on kgdata's outputs, and when their code fails on an output, the output is wrong.
Every test here is marked ``contracts`` and skips, saying why, when the folder is absent.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

#: A file each consumer folder must hold (a folder without it is missing or too old).
CONSUMER_FILES = {
    "object-deformnet": "preprocess/shape_data.py",
    "NOCS_CVPR2019": "dataset.py",
    "graspnetAPI": "graspnet_eval.py",
}


def consumers_root() -> Path:
    """``$KGDATA_CONSUMERS``, default ``../shared/consumers`` beside the checkout (absolute)."""
    return Path(os.environ.get("KGDATA_CONSUMERS",
                               REPO.parent / "shared" / "consumers")).resolve()


def consumer(name: str) -> Path:
    """The folder of one consumer; skips (saying why) when it is absent or lacks its code."""
    folder = consumers_root() / name
    marker = folder / CONSUMER_FILES[name]
    if not marker.is_file():
        pytest.skip(f"consumer {name} not found ({marker} is missing; set KGDATA_CONSUMERS "
                    "to the folder that holds SPD, NOCS and graspnetAPI)")
    return folder


def pytest_collection_modifyitems(items):
    here = Path(__file__).parent
    for item in items:
        if here in Path(item.fspath).parents:
            item.add_marker(pytest.mark.contracts)


def run_kgdata(*args: str, cwd: Path = REPO, timeout: float = 900) -> subprocess.CompletedProcess:
    """``kgdata ARGS`` in a fresh process (as a user runs it); fails the test with its output
    when it exits non-zero."""
    done = subprocess.run([sys.executable, "-m", "kgdata", *args], cwd=cwd, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=timeout)
    if done.returncode != 0:
        pytest.fail(f"kgdata {' '.join(args)} exited {done.returncode}:\n{done.stdout[-4000:]}")
    return done


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory) -> Path:
    """The demo recipe's run (``recipes/demo.toml`` on ``samples/``), made once per session."""
    out = tmp_path_factory.mktemp("contracts") / "demo-out"
    run_kgdata("run", "recipes/demo.toml", "--out", str(out))
    return out
