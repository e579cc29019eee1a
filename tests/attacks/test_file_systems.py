"""Attacks through the file system: output folders that are files, lie under files or cannot be
written (read-only mounts simulated: tests run as root), a recipe writing into its own sources,
and symbolic links in mesh trees that loop, leave the instance or point at kgdata's output.
Each is one line (or one skipped link with a warning) naming the folder or link, before
anything is written; the user's files are byte-identical afterwards."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from kgdata.errors import ConfigError
from kgdata.mesh.load import LINK_NOT_FOLLOWED, candidate_files, discover_instances
from kgdata.pipeline.recipe import load_recipe
from kgdata_cli.main import app
from tests.conftest import link_sample_meshes
from tests.run_fixtures import make_project


@pytest.fixture
def project(tmp_path) -> Path:
    return make_project(tmp_path)


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not p.is_symlink()}


def a_file(project: Path) -> Path:
    (project / "notes.txt").write_text("the user's")
    return project / "notes.txt"


def under_a_file(project: Path) -> Path:
    return a_file(project) / "out"


def read_only(project: Path, monkeypatch) -> Path:
    """A folder the process may not write (root ignores chmod: os.access is patched)."""
    folder = project / "mounted"
    folder.mkdir()
    real = os.access
    monkeypatch.setattr(os, "access", lambda path, mode, **kw: False
                        if Path(path) == folder and mode & os.W_OK else real(path, mode, **kw))
    return folder / "out"


#: Commands that write an output folder: their arguments with {out} for it.
WRITERS = {
    "run": ["run", "{root}/recipes/small.toml", "--out", "{out}"],
    "normalize": ["normalize", "{root}/raw", "--out", "{out}"],
    "prior build": ["prior", "build", "{root}/raw", "--out", "{out}"],
    "grasp objects": ["grasp", "objects", "{root}/raw", "--out", "{out}"],
    "render": ["render", "--out", "{out}", "--models", "{root}/raw", "--backgrounds",
               "{root}/backgrounds/table_000"],
    "shard": ["shard", "{root}/raw", "--priors", "{root}/raw", "--out", "{out}"],
}
OUTPUTS = {"a file": a_file, "a folder under a file": under_a_file, "read-only": read_only}
CASES = [pytest.param(command, kind, id=f"{command} --out {kind}")
         for command in WRITERS for kind in OUTPUTS]


@pytest.mark.parametrize(("command", "kind"), CASES)
def test_an_unwritable_output_is_one_line_naming_the_folder(project, monkeypatch, command,
                                                            kind):
    make = OUTPUTS[kind]
    out = make(project, monkeypatch) if kind == "read-only" else make(project)
    before = files(project)
    args = [a.format(root=project, out=out) for a in WRITERS[command]]
    result = CliRunner().invoke(app, args)
    printed = " ".join(result.output.split())
    assert result.exit_code == 2, result.output
    assert str(out) in printed and "Traceback" not in printed, printed
    assert files(project) == before


@pytest.mark.parametrize("out", ["../raw", "../raw/out", "../raw/mug/out",
                                 "../backgrounds/table_000/out"])
def test_a_recipe_writing_into_its_sources_is_refused_before_anything_is_written(project, out):
    recipe = project / "recipes" / "small.toml"
    recipe.write_text(recipe.read_text().replace('out = "../out"', f'out = "{out}"'))
    before = files(project)
    result = CliRunner().invoke(app, ["run", str(recipe)])
    printed = " ".join(result.output.split())
    assert result.exit_code == 2 and "out:" in printed and "lies inside" in printed, printed
    assert files(project) == before
    assert not any(p.name in ("run.json", "run.log", ".kgdata.lock")
                   for p in project.rglob("*"))


def test_a_recipe_out_linked_into_its_sources_is_refused(project):
    (project / "elsewhere").symlink_to(project / "raw")
    with pytest.raises(ConfigError, match="lies inside normalize.src"):
        load_recipe(project / "recipes" / "small.toml", project / "elsewhere" / "out")


# --- links in mesh trees ----------------------------------------------------------------------

@pytest.fixture
def raw(tmp_path) -> Path:
    """raw/bowl/{bowl_001, bowl_002} (links to the samples, as users link datasets in) and
    raw/mug/mug_000 (a copy-free link too)."""
    return link_sample_meshes(tmp_path / "raw", ["bowl/bowl_001", "bowl/bowl_002",
                                                 "mug/mug_000"])


def output_tree(tmp_path: Path) -> Path:
    """A kgdata normalize output with one model in it."""
    out = tmp_path / "out" / "models"
    (out / "bowl" / "bowl_001").mkdir(parents=True)
    (out / "bowl" / "bowl_001" / "model.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (out / "report.json").write_text(json.dumps({"stage": "normalize", "counts": {}}))
    return out


def own_tree(raw: Path) -> Path:
    """A private instance folder with one mesh, where links can be planted."""
    folder = raw / "can" / "can_a"
    folder.mkdir(parents=True)
    (folder / "can.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    return folder


#: (case, plant(raw, tmp_path) -> the link planted, inside an instance folder)
INSIDE = [
    ("a .. link", lambda raw, tmp: own_tree(raw) / "up", lambda raw, tmp: ".."),
    ("a link to the whole tree", lambda raw, tmp: own_tree(raw) / "all", lambda raw, tmp: raw),
    ("a link to itself", lambda raw, tmp: own_tree(raw) / "loop", lambda raw, tmp: "."),
    ("a link to the output", lambda raw, tmp: own_tree(raw) / "out",
     lambda raw, tmp: output_tree(tmp)),
    ("a mesh file linked from outside", lambda raw, tmp: own_tree(raw) / "stolen.obj",
     lambda raw, tmp: output_tree(tmp) / "bowl" / "bowl_001" / "model.obj"),
]


@pytest.mark.parametrize(("case", "link", "target"), INSIDE, ids=[c[0] for c in INSIDE])
def test_links_inside_an_instance_are_not_followed(raw, tmp_path, case, link, target, caplog):
    path = link(raw, tmp_path)
    path.symlink_to(target(raw, tmp_path))
    before = files(tmp_path)
    sources = {s.key: s for s in discover_instances(raw)}
    chosen, ignored = candidate_files(sources["can/can_a"])
    assert [p.name for p in chosen] == ["can.obj"]
    assert ignored[path.name] == LINK_NOT_FOLLOWED
    assert path.name in caplog.text
    assert files(tmp_path) == before


#: (case, link planted at the category or instance level, its target)
OUTER = [
    ("an instance linked to another of the tree", lambda raw: raw / "bowl" / "copy",
     lambda raw, tmp: raw / "bowl" / "bowl_002"),
    ("a category linked to the tree", lambda raw: raw / "loop", lambda raw, tmp: raw),
    ("a category linked to the output", lambda raw: raw / "models",
     lambda raw, tmp: output_tree(tmp)),
    ("an instance linked to an output model", lambda raw: raw / "bowl" / "again",
     lambda raw, tmp: output_tree(tmp) / "bowl" / "bowl_001"),
    ("a broken link", lambda raw: raw / "bowl" / "gone", lambda raw, tmp: tmp / "nowhere"),
]


@pytest.mark.parametrize(("case", "link", "target"), OUTER, ids=[c[0] for c in OUTER])
def test_links_into_the_tree_or_the_output_are_skipped_with_a_warning(raw, tmp_path, case, link,
                                                                      target, caplog):
    path = link(raw)
    path.symlink_to(target(raw, tmp_path))
    before = files(tmp_path)
    keys = [s.key for s in discover_instances(raw)]
    assert keys == ["bowl/bowl_001", "bowl/bowl_002", "mug/mug_000"]
    assert str(path) in caplog.text
    assert files(tmp_path) == before
