"""Packaging as users install it: every third-party module that ``kgdata/`` and ``cli/`` import
is declared in pyproject.toml, so a plain ``pip install kgdata`` (no extras) runs every command.

Imports are read with :mod:`ast`, function-level ones included (a deferred import still runs
when the command does). A module counts as declared when the distribution that provides it in
this environment is a core dependency, or belongs to an extra that only the code it names uses
(:data:`OPTIONAL`). The end-to-end half of the check, the demo recipe in a clean virtual
environment with no extras, runs in ``.ci/run``.
"""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRST_PARTY = {"kgdata", "kgdata_cli"}
#: Imports an extra provides, and the only modules allowed to import them.
OPTIONAL = {"torch": ("torch", {"kgdata/io/trainer_torch.py"})}


def normalized(name: str) -> str:
    """A distribution's name as PEP 503 compares them."""
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement_name(requirement: str) -> str:
    return normalized(re.match(r"[A-Za-z0-9_.\-]+", requirement.strip()).group(0))


def third_party_imports() -> dict[str, set[str]]:
    """Top-level module name -> the source files (relative) that import it."""
    found: dict[str, set[str]] = {}
    for folder in ("kgdata", "cli"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text("utf-8"), str(path))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top not in FIRST_PARTY and top not in sys.stdlib_module_names:
                        found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_imported_module_is_a_declared_dependency():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text("utf-8"))["project"]
    core = {requirement_name(r) for r in project["dependencies"]}
    extras = {extra: {requirement_name(r) for r in reqs}
              for extra, reqs in project["optional-dependencies"].items()}
    providers = packages_distributions()
    undeclared = []
    for module, files in sorted(third_party_imports().items()):
        dists = {normalized(d) for d in providers.get(module, [])}
        if not dists:
            undeclared.append(f"{module} (imported by {', '.join(sorted(files))}) is not "
                              "installed here, so no declared distribution provides it")
            continue
        if dists & core:
            continue
        extra, allowed = OPTIONAL.get(module, (None, set()))
        if extra and dists & extras.get(extra, set()) and files <= allowed:
            continue
        undeclared.append(f"{module} (from {', '.join(sorted(dists))}; imported by "
                          f"{', '.join(sorted(files))}) is not in [project] dependencies")
    assert not undeclared, "undeclared imports:\n" + "\n".join(undeclared)


def test_the_check_sees_function_level_imports():
    imports = third_party_imports()
    assert "kgdata/batch/executors.py" in imports["distributed"]  # inside a method
    assert {"numpy", "cv2", "trimesh"} <= set(imports)
