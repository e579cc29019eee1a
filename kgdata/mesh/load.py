"""Finding and loading the mesh files of object instances.

Input layout: ``<category>/<instance>/...`` with any nesting below the instance folder (GSO's
``meshes/model.obj``), or a mesh file directly under a category folder (an instance named by
its stem), or a single mesh file.

Symbolic links: a category or instance that is a link to raw meshes elsewhere is followed; one
that points into the source tree itself (a loop, a second copy) or into a kgdata output tree (a
folder holding a run's lock, ``run.json`` or a stage's ``report.json``) is skipped with a
warning. Inside an instance folder, links to folders are never entered and links to files are
used only when they stay inside the instance folder; the others are listed in ``ignored``
(:data:`LINK_NOT_FOLLOWED`) with a warning. So a ``..`` link cannot merge a tree into one
instance, nor a link to the output make a second run read its own models.

An instance folder may hold several mesh files. Collision proxies (V-HACD hulls, ``*_col.obj``)
are ignored; the remaining files are either *alternatives* of one object (a visual mesh and a
simplified one: they overlap almost entirely) or *parts* of one object (a bottle body, its cork
and its label: they do not). Alternatives resolve to the most detailed; parts are merged.
"""

from __future__ import annotations

import fnmatch
import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from kgdata.errors import InputError
from kgdata.mesh.appearance import missing_textures

MESH_SUFFIXES: frozenset[str] = frozenset({".obj", ".ply", ".stl", ".off", ".glb", ".gltf", ".dae"})

# Stems (or folder names) that mark collision proxies rather than the object's surface.
_PROXY_PATTERN = re.compile(r"(collision|vhacd|coacd|convex|(^|[_\-.])(col|coll|cvx)([_\-.]|$))")

# Two files are alternatives of one object when their bounding boxes overlap this much (IoU).
ALTERNATIVE_BBOX_IOU = 0.5

#: Why a link inside an instance folder was not followed (its ``ignored`` reason).
LINK_NOT_FOLLOWED = "symbolic link, not followed"
#: Files that mark a kgdata output folder: a run's lock and record, a stage's report.
OUTPUT_MARKERS = (".kgdata.lock", "run.json")

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InstanceSource:
    """Where one instance comes from.

    Attributes
    ----------
    category
        Category name (the folder name, or ``--category``).
    instance
        Instance name (folder name, or file stem for a bare mesh file).
    root
        The instance folder, or the mesh file itself.
    """

    category: str
    instance: str
    root: Path

    @property
    def key(self) -> str:
        """``category/instance``: the instance's unique key and output sub-path."""
        return f"{self.category}/{self.instance}"


@dataclass
class LoadedMesh:
    """A loaded (possibly merged) instance mesh in its source units and axes.

    Attributes
    ----------
    mesh
        The merged triangle mesh, unprocessed.
    files
        The files the mesh was built from, in merge order.
    ignored
        Mesh files present but not used, with the reason (``proxy`` or ``alternative``).
    warnings
        Non-fatal problems (missing textures, ...).
    """

    mesh: trimesh.Trimesh
    files: list[Path]
    ignored: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def is_collision_proxy(path: Path, root: Path) -> bool:
    """Whether ``path`` (inside ``root``) names a collision proxy by its stem or a folder."""
    parts = [p.lower() for p in path.relative_to(root).parts[:-1]] + [path.stem.lower()]
    return any(_PROXY_PATTERN.search(p) for p in parts)


def discover_instances(src: Path, category: str | None = None) -> list[InstanceSource]:
    """List the instances under ``src``.

    Parameters
    ----------
    src
        A folder of ``<category>/<instance>/...``; with ``category`` given, a folder of
        ``<instance>/...`` of that category; or a single mesh file.
    category
        Category of all instances, overriding folder names.

    Returns
    -------
    Instances sorted by key. Folders that hold no mesh file at all are returned too, so that the
    batch reports them as failed rather than silently dropping them.
    """
    src = Path(src)
    if not src.exists():
        raise InputError(src, "does not exist")
    if src.is_file():
        return [InstanceSource(category or src.parent.name, src.stem, src)]
    category_dirs = [(category, src)] if category else [
        (d.name, d) for d in sorted(src.iterdir())
        if d.is_dir() and not d.name.startswith(".") and _followed(d, src)
    ]
    instances = []
    for name, folder in category_dirs:
        for entry in sorted(folder.iterdir()):
            if entry.name.startswith(".") or not _followed(entry, src):
                continue
            if entry.is_dir():
                instances.append(InstanceSource(name, entry.name, entry))
            elif entry.suffix.lower() in MESH_SUFFIXES:
                instances.append(InstanceSource(name, entry.stem, entry))
    if not instances:
        raise InputError(src, "no instance folders or mesh files found")
    return sorted(instances, key=lambda s: s.key)


def is_kgdata_output(folder: Path) -> bool:
    """Whether ``folder`` is a kgdata output: a run's lock or ``run.json``, or a stage's
    ``report.json`` (a JSON object with ``stage`` and ``counts``)."""
    if any((folder / name).is_file() for name in OUTPUT_MARKERS):
        return True
    try:
        report = json.loads((folder / "report.json").read_text("utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(report, dict) and {"stage", "counts"} <= set(report)


def link_problem(entry: Path, src: Path) -> str | None:
    """Why the category or instance ``entry`` of the source tree ``src`` is not to be followed,
    or ``None`` (no link, or a link to raw meshes elsewhere)."""
    if not entry.is_symlink():
        return None
    target, base = entry.resolve(), src.resolve()
    if not target.exists():
        return "a broken link"
    hop = Path(os.path.abspath(entry.parent / os.readlink(entry)))  # before further links
    for lands, tree in ((target, base), (hop, Path(os.path.abspath(src)))):
        if lands.is_relative_to(tree) or tree.is_relative_to(lands):
            return f"a link into the source tree ({lands}): a loop or a second copy"
    if any(is_kgdata_output(folder) for folder in (target, *target.parents)):
        return f"a link into the kgdata output {target}"
    return None


def _followed(entry: Path, src: Path) -> bool:
    problem = link_problem(entry, src)
    if problem is not None:
        log.warning("%s: skipped, %s", entry, problem)
    return problem is None


def mesh_files(root: Path) -> tuple[list[Path], dict[str, str]]:
    """Mesh files under the instance folder ``root`` (sorted), walked without following links
    to folders; a link to a file is kept only when it resolves inside ``root``. Returns the
    files and the links skipped, {path relative to ``root``: reason}."""
    inside = root.resolve()
    files, skipped = [], {}
    for folder, dirs, names in os.walk(root):  # linked folders are listed, never entered
        here = Path(folder)
        for name in [*dirs, *names]:
            path = here / name
            if name in names and path.suffix.lower() not in MESH_SUFFIXES:
                continue
            if path.is_symlink() and (name in dirs or not path.resolve().is_relative_to(inside)):
                skipped[str(path.relative_to(root))] = LINK_NOT_FOLLOWED
            elif name in names and path.is_file():
                files.append(path)
    for name, reason in skipped.items():
        log.warning("%s: %s skipped (%s)", root, name, reason)
    return sorted(files), skipped


def candidate_files(source: InstanceSource,
                    mesh_glob: str | None = None) -> tuple[list[Path], dict[str, str]]:
    """Mesh files of an instance that may be its surface, and those ignored as proxies.

    With ``mesh_glob`` only files whose path relative to the instance folder matches are used
    (and all of them are merged).
    """
    if source.root.is_file():
        return [source.root], {}
    files, links = mesh_files(source.root)
    if mesh_glob is not None:
        chosen = [p for p in files if fnmatch.fnmatch(str(p.relative_to(source.root)), mesh_glob)]
        ignored = {str(p.relative_to(source.root)): "mesh-glob" for p in files if p not in chosen}
        return chosen, {**links, **ignored}
    chosen = [p for p in files if not is_collision_proxy(p, source.root)]
    ignored = {str(p.relative_to(source.root)): "collision proxy" for p in files if p not in chosen}
    return chosen, {**links, **ignored}


class _CollectWarnings(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def load_mesh_file(path: Path) -> tuple[trimesh.Trimesh, list[str]]:
    """Load one mesh file as a single triangle mesh in its own units and axes.

    Scenes (GLB/GLTF/DAE/multi-object OBJ) are flattened with their node transforms and merged.
    Missing textures only warn.

    Returns
    -------
    mesh
        Unprocessed triangle mesh.
    warnings
        What the loader complained about, plus missing texture files.

    Raises
    ------
    InputError
        The file is empty, unreadable, not a mesh, or has no triangles.
    """
    path = Path(path)
    if path.stat().st_size == 0:
        raise InputError(path, "file is empty")
    collector = _CollectWarnings()
    trimesh_logger = logging.getLogger("trimesh")
    trimesh_logger.addHandler(collector)
    try:
        loaded = trimesh.load(path, process=False, skip_materials=True)
    except InputError:
        raise
    except Exception as exc:  # every loader error becomes one clear message
        raise InputError(path, f"cannot be read as a mesh ({type(exc).__name__}: {exc})") from None
    finally:
        trimesh_logger.removeHandler(collector)
    if isinstance(loaded, trimesh.Scene):
        geometries = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
        loaded = trimesh.util.concatenate(geometries) if geometries else None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(path, "contains no triangles (not a mesh, or a point cloud)")
    warnings = [f"{path.name}: {m}" for m in collector.messages]
    warnings += [f"{path.name}: texture {t} is missing; the appearance is unknown"
                 for t in missing_textures(path)]
    return loaded, warnings


def _bbox_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two axis-aligned boxes given as (2, 3) [min, max] arrays."""
    lo, hi = np.maximum(a[0], b[0]), np.minimum(a[1], b[1])
    inter = float(np.prod(np.clip(hi - lo, 0, None)))
    union = float(np.prod(a[1] - a[0]) + np.prod(b[1] - b[0])) - inter
    return inter / union if union > 0 else 0.0


def load_instance(source: InstanceSource, mesh_glob: str | None = None) -> LoadedMesh:
    """Load the surface mesh of one instance, resolving alternatives and merging parts.

    The most detailed file (most faces) is the main mesh; each other file is an alternative of
    it when their bounding boxes overlap with IoU >= ``ALTERNATIVE_BBOX_IOU`` (ignored), else a
    part (merged). With ``mesh_glob`` every matching file is merged.

    Raises
    ------
    InputError
        No usable mesh file, or every candidate fails to load (the first error is raised).
    """
    files, ignored = candidate_files(source, mesh_glob)
    if not files:
        reason = "no mesh files" if not ignored else "only collision proxies or unmatched files"
        raise InputError(source.root, f"{reason} ({', '.join(sorted(MESH_SUFFIXES))})")
    loaded, errors = [], []
    warnings = [f"skipped {name} ({reason})" for name, reason in ignored.items()
                if reason == LINK_NOT_FOLLOWED]
    for path in files:
        try:
            mesh, mesh_warnings = load_mesh_file(path)
        except InputError as exc:
            errors.append(exc)
            continue
        loaded.append((path, mesh))
        warnings += mesh_warnings
    if not loaded:
        raise errors[0]
    warnings += [f"skipped unreadable file: {e}" for e in errors]
    loaded.sort(key=lambda item: (-len(item[1].faces), str(item[0])))
    main_path, main_mesh = loaded[0]
    used = [(main_path, main_mesh)]
    for path, mesh in loaded[1:]:
        alternative = _bbox_iou(main_mesh.bounds, mesh.bounds) >= ALTERNATIVE_BBOX_IOU
        if alternative and mesh_glob is None:
            ignored[_relative(path, source)] = "alternative (less detailed)"
        else:
            used.append((path, mesh))
    mesh = used[0][1] if len(used) == 1 else trimesh.util.concatenate([m for _, m in used])
    return LoadedMesh(mesh=mesh, files=[p for p, _ in used], ignored=ignored, warnings=warnings)


def _relative(path: Path, source: InstanceSource) -> str:
    return str(path.relative_to(source.root)) if source.root.is_dir() else path.name


def check_obj_complete(path: Path) -> None:
    """Refuse an OBJ file cut short inside its face list (trimesh loads what is there).

    A face line with fewer than three vertices, an unreadable or out-of-range vertex reference,
    or a last line without its end of line that breaks the pattern of the face before it (fewer
    vertices, or references of another form: ``7`` after ``1/2/3``) are the marks of a
    truncated file. Many exporters end the last line without a newline; that alone is fine.

    Raises
    ------
    InputError
        Naming the file, the line and what is wrong.
    """
    path = Path(path)
    if path.suffix.lower() != ".obj":
        return
    data = path.read_bytes()
    lines = data.splitlines()
    vertices, faces = 0, []

    def form(refs: list[bytes]) -> list[tuple[bool, ...]]:
        return [tuple(bool(part) for part in ref.split(b"/")) for ref in refs]

    for number, line in enumerate(lines, 1):
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] == b"v":
            vertices += 1
        elif tokens[0] == b"f":
            refs = tokens[1:]
            faces.append((number, refs))
            if len(refs) < 3:
                raise InputError(path, f"line {number}: a face with {len(refs)} vertices "
                                 "(truncated file?)")
            for ref in refs:
                try:
                    index = int(ref.split(b"/")[0])
                except ValueError:
                    text = ref.decode(errors="replace")
                    raise InputError(path, f"line {number}: bad vertex reference {text!r} "
                                     "(truncated file?)") from None
                if index == 0 or index > vertices or -index > vertices:
                    raise InputError(path, f"line {number}: vertex {index} of {vertices} "
                                     "(truncated file?)")
    if len(faces) >= 2 and not data.endswith(b"\n") and faces[-1][0] == len(lines):
        (_, last), (_, before) = faces[-1], faces[-2]
        if len(last) < len(before) or any(f != form(before)[0] for f in form(last)):
            raise InputError(path, "the file ends inside its face list (the last face is "
                             "cut short): truncated? export it again")
