"""The layering of ARCHITECTURE.md, checked on the source: no import climbs a layer, no cycles
of modules or of folders. The layer table is read from ARCHITECTURE.md, where it is written once.

Imports are read with :mod:`ast` (never executed), function-level imports included: an import
deferred into a function is still a dependency. Also checked here: every package folder is
listed in pyproject.toml (its package list is explicit because of the ``kgdata_cli`` mapping) and
every test under tests/real/ carries the ``real`` marker.
"""

from __future__ import annotations

import ast
import fnmatch
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

ARCHITECTURE = ROOT / "ARCHITECTURE.md"


def read_layers(text: str) -> list[tuple[str, tuple[str, ...]]]:
    """The layer table of ARCHITECTURE.md (between its ``layers`` markers), top to bottom:
    (layer, module patterns)."""
    block = text.split("<!-- layers: top to bottom -->", 1)[1].split("<!-- /layers -->", 1)[0]
    rows = [line.strip().strip("|").split("|") for line in block.strip().splitlines()[2:]]
    return [(name.strip(), tuple(p.strip("` ") for p in patterns.split())) for name, patterns
            in rows]


#: Top to bottom; a module may import its own layer and the layers below. The first pattern
#: that matches a module decides its layer (so the stage entry points come before their
#: packages' wildcards).
LAYERS: list[tuple[str, tuple[str, ...]]] = read_layers(ARCHITECTURE.read_text("utf-8"))
RANK = {name: rank for rank, (name, _) in enumerate(reversed(LAYERS))}

#: Climbs that remain, each in a file whose owner moves it (then delete the entry here):
ALLOWED_CLIMBS: set[tuple[str, str]] = set()
#: Import cycles that remain (as the sorted modules of the cycle):
ALLOWED_CYCLES: set[tuple[str, ...]] = set()


def module_files() -> dict[str, Path]:
    """Every module of the library and the CLI by its import name (cli/ installs as kgdata_cli)."""
    modules = {}
    for folder, package in (("kgdata", "kgdata"), ("cli", "kgdata_cli")):
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = [package, *path.relative_to(ROOT / folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports (``from a import b`` is ``a.b`` when that is a
    module, else ``a``)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in modules else source
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # a.b.c (attribute) -> a.b
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def layer_of(name: str) -> str:
    for layer, patterns in LAYERS:
        if any(fnmatch.fnmatchcase(name, p) for p in patterns):
            return layer
    raise AssertionError(f"{name} is in no layer: add it to LAYERS and ARCHITECTURE.md")


def graph() -> dict[str, set[str]]:
    modules = module_files()
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def strongly_connected(edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's components with more than one module (the import cycles)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in sorted(edges.get(node, ())):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return out


def test_every_module_has_a_layer():
    for name in graph():
        layer_of(name)


def test_no_module_imports_a_layer_above_it():
    climbs = climbs_of(graph())
    new = sorted(climbs - ALLOWED_CLIMBS)
    assert not new, "imports that climb a layer (ARCHITECTURE.md):\n" + "\n".join(
        f"  {a} ({layer_of(a)}) imports {b} ({layer_of(b)})" for a, b in new)
    fixed = sorted(ALLOWED_CLIMBS - climbs)
    assert not fixed, f"no longer climbing, delete from ALLOWED_CLIMBS: {fixed}"


def test_no_import_cycles():
    cycles = {tuple(c) for c in strongly_connected(graph())}
    new = sorted(cycles - ALLOWED_CYCLES)
    assert not new, f"import cycles: {new}"
    fixed = sorted(ALLOWED_CYCLES - cycles)
    assert not fixed, f"no longer a cycle, delete from ALLOWED_CYCLES: {fixed}"


def folder_of(name: str) -> str:
    """The folder a module lives in (``kgdata.render`` for ``kgdata.render.frame``); a module at
    the top of the package is a room of its own (``kgdata.geometry``)."""
    parts = name.split(".")
    return "kgdata_cli" if parts[0] == "kgdata_cli" else ".".join(parts[:2])


def folder_graph(edges: dict[str, set[str]]) -> dict[str, set[str]]:
    """Folder -> the other folders its modules import."""
    folders: dict[str, set[str]] = {}
    for name, targets in edges.items():
        folders.setdefault(folder_of(name), set()).update(
            folder_of(t) for t in targets if folder_of(t) != folder_of(name))
    return folders


def climbs_of(edges: dict[str, set[str]]) -> set[tuple[str, str]]:
    return {(name, target) for name, targets in edges.items() for target in targets
            if RANK[layer_of(target)] > RANK[layer_of(name)]}


def test_no_folder_imports_itself_round():
    cycles = strongly_connected(folder_graph(graph()))
    assert not cycles, f"folders that import each other (move a module): {cycles}"


def test_the_layer_table_is_read_from_architecture_md():
    assert [name for name, _ in LAYERS] == ["interface", "orchestration", "stages", "execution",
                                            "synth", "domain", "io", "shapes", "mesh", "core"]
    assert "kgdata.geometry" in dict(LAYERS)["core"]


def test_a_deliberate_climb_and_a_folder_cycle_are_caught():
    real = graph()
    climbing = {**real, "kgdata.io.nocs": real["kgdata.io.nocs"] | {"kgdata.render.frame"}}
    assert climbs_of(climbing) - climbs_of(real) == {("kgdata.io.nocs", "kgdata.render.frame")}
    looping = {**real, "kgdata.mesh.sample": real["kgdata.mesh.sample"] | {"kgdata.shapes"}}
    assert ["kgdata.mesh", "kgdata.shapes"] in strongly_connected(folder_graph(looping))


def test_the_checker_sees_a_climb_and_a_cycle():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert strongly_connected(edges) == [["a", "b", "c"]]
    assert RANK[layer_of("kgdata.geometry")] < RANK[layer_of("kgdata.synth.background")]
    assert layer_of("kgdata.prior.stage") == "stages" and layer_of("kgdata.prior.kgm") == "domain"


def test_every_package_is_listed_in_pyproject():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    folders = {".".join(p.parent.relative_to(ROOT).parts)
               for p in (ROOT / "kgdata").rglob("__init__.py")}
    assert folders <= listed, f"add to [tool.setuptools] packages: {sorted(folders - listed)}"
    assert config["package-dir"]["kgdata_cli"] == "cli" and "kgdata_cli" in listed


@pytest.mark.parametrize("path", sorted((ROOT / "tests" / "real").glob("test_*.py")),
                         ids=lambda p: p.name)
def test_real_data_tests_carry_the_real_marker(path):
    assert "pytestmark = pytest.mark.real" in path.read_text(), f"{path.name}: mark it real"
