"""Attacks on the execution options: worker counts below 1 for every command that takes them,
``--dask-local`` below 1, scheduler addresses that are malformed or do not answer within
:data:`~kgdata.batch.executors.SCHEDULER_TIMEOUT`. Each gives one line naming the option or
the address, exit code 2 and no traceback, before anything is written; the user's files are
byte-identical afterwards."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from kgdata.batch.executors import DaskExecutor, LocalExecutor
from kgdata.errors import ConfigError
from kgdata_cli.main import app
from tests.run_fixtures import make_project


@pytest.fixture
def project(tmp_path) -> Path:
    """The small project (raw meshes, a background, a recipe writing ``out/``)."""
    return make_project(tmp_path)


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def invoke(project: Path, args: list[str]):
    """``kgdata ARGS`` in ``project``: the result, after checking that nothing changed there."""
    before = files(project)
    result = CliRunner().invoke(app, [a.format(root=project) for a in args])
    assert files(project) == before
    return result


#: Each command that takes --workers, as ``--workers N`` then its arguments ({root}: project).
COMMANDS = {
    "normalize": ["normalize", "{root}/raw", "--out", "{root}/models"],
    "prior build": ["prior", "build", "{root}/raw", "--out", "{root}/priors"],
    "prior update": ["prior", "update", "{root}/raw", "{root}/raw"],
    "grasp objects": ["grasp", "objects", "{root}/raw", "--out", "{root}/grasps"],
    "grasp scenes": ["grasp", "scenes", "{root}/raw", "--labels", "{root}/raw", "--out",
                     "{root}/graspness"],
    "render": ["render", "--out", "{root}/scenes", "--models", "{root}/raw"],
    "shard": ["shard", "{root}/raw", "--priors", "{root}/raw", "--out", "{root}/shards"],
    "verify": ["verify", "{root}/raw"],
    "run": ["run", "{root}/recipes/small.toml"],
}
WORKER_CASES = [pytest.param(name, count, id=f"{name} --workers {count}")
                for name in COMMANDS for count in ("0", "-1", "-100")]


@pytest.mark.parametrize(("name", "count"), WORKER_CASES)
def test_a_worker_count_below_one_is_one_line_naming_the_option(project, name, count):
    command = COMMANDS[name]
    depth = 2 if command[0] in ("prior", "grasp") else 1
    result = invoke(project, [*command[:depth], "--workers", count, *command[depth:]])
    assert result.exit_code == 2, result.output
    assert "--workers" in result.output and "Traceback" not in result.output
    assert not (project / "out").exists()


#: (case, the options of ``kgdata run``, words the one line must hold)
RUN_CASES = [
    ("--dask-local 0", ["--dask-local", "0"], "--dask-local"),
    ("--dask-local -1", ["--dask-local", "-1"], "--dask-local"),
    ("a scheduler that is not a url", ["--scheduler", "not a url"], "'not a url'"),
    ("an empty scheduler", ["--scheduler", ""], "scheduler ''"),
    ("a scheduler without a port", ["--scheduler", "tcp://127.0.0.1"], "tcp://127.0.0.1'"),
    ("a scheduler port beyond 65535", ["--scheduler", "tcp://127.0.0.1:99999"],
     "tcp://127.0.0.1:99999"),
    ("a scheduler of another protocol", ["--scheduler", "http://127.0.0.1:8786"],
     "http://127.0.0.1:8786"),
    ("a scheduler that does not answer", ["--scheduler", "tcp://127.0.0.1:1"],
     "tcp://127.0.0.1:1"),
]


@pytest.mark.parametrize(("case", "options", "words"), RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_a_bad_cluster_option_is_one_line_before_anything_is_written(project, case, options,
                                                                     words):
    result = invoke(project, ["run", "{root}/recipes/small.toml", *options])
    printed = " ".join(result.output.split())  # the terminal wraps the line
    assert result.exit_code == 2, result.output
    assert words in printed and "Traceback" not in printed, printed
    assert not (project / "out").exists()


@pytest.mark.parametrize(("make", "words"), [
    (lambda: LocalExecutor(0), "workers: 0"),
    (lambda: LocalExecutor(-3), "workers: -3"),
    (lambda: DaskExecutor(n_workers=0), "n_workers: 0"),
    (lambda: DaskExecutor(n_workers=-1), "n_workers: -1"),
    (lambda: DaskExecutor("not a url"), "scheduler 'not a url'"),
], ids=["LocalExecutor(0)", "LocalExecutor(-3)", "DaskExecutor(n_workers=0)",
        "DaskExecutor(n_workers=-1)", "DaskExecutor('not a url')"])
def test_the_executors_refuse_what_the_options_refuse(make, words):
    with pytest.raises(ConfigError, match=words):
        make()
