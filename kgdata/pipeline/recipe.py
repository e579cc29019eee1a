"""Pipeline recipes: one TOML file that names the stages to run and their settings.

::

    seed = 0                      # the seed of every stage without its own
    out = "../demo-out"           # output folder (``kgdata run --out`` overrides it)
    stages = ["normalize", "prior", "grasp_objects", "render", "grasp_scenes", "shard", "verify"]

    [normalize]                   # NormalizeConfig fields, plus the raw mesh folder
    src = "../samples/meshes"
    [prior]                       # PriorConfig fields
    [grasp_objects]               # GraspObjectsConfig fields
    [render]                      # RenderConfig fields; models default to <out>/models
    [grasp_scenes]                # GraspScenesConfig fields
    [shard]                       # ShardConfig fields; more scene folders, weighted:
    sources = [{name = "camera", scenes = "../nocs-run/scenes", weight = 3}]
    [verify]                      # tolerances of kgdata verify

Paths are relative to the recipe file. Every stage writes under ``<out>``: ``models/``,
``priors/``, ``grasps/``, ``scenes/``, ``graspness/``, ``shards/``. Validation
happens before any work: an unknown key, a wrong type or a missing folder raises
:class:`~kgdata.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kgdata.config import build_config
from kgdata.errors import ConfigError
from kgdata.io.lock import tree_relation
from kgdata.stages import NORMALIZE, PIPELINE, STAGES

#: Stages in the order a pipeline runs them (their recipe keys).
STAGE_ORDER: tuple[str, ...] = tuple(stage.key for stage in PIPELINE)
_TOP_LEVEL = {"seed", "out", "stages", *STAGE_ORDER}


@dataclass(frozen=True)
class Recipe:
    """A validated recipe.

    Attributes
    ----------
    path
        The recipe file.
    out
        The output folder.
    seed
        The recipe seed.
    stages
        The stages to run, in pipeline order.
    settings
        Per stage, the validated config (a pydantic model) or, for ``normalize``, a
        ``(src, NormalizeConfig)`` pair.
    """

    path: Path
    out: Path
    seed: int
    stages: tuple[str, ...]
    settings: dict[str, Any]

    def output(self, stage: str) -> Path:
        """The folder ``stage`` writes to (for ``verify``, which writes nothing, the folder it
        reads)."""
        entry = STAGES[stage]
        return self.out / (entry.output or STAGES[entry.inputs[0]].output)


def _absolute(path: str | Path) -> Path:
    """``path`` made absolute against the current folder, with ``..`` collapsed (no symlinks
    resolved): units carry such paths, so a worker in another folder finds the same files."""
    return Path(os.path.abspath(path))


def _resolve(base: Path, value: str | Path) -> Path:
    path = Path(value)
    return _absolute(path if path.is_absolute() else base / path)


def read_recipe(path: Path) -> dict[str, Any]:
    """The TOML table of a recipe file (not validated yet).

    Raises
    ------
    ConfigError
        The file cannot be read or is not TOML (the message starts with the path).
    """
    try:
        return tomllib.loads(Path(path).read_text("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the recipe ({exc})") from None


def stage_config(path: Path | None, name: str, **overrides) -> Any:
    """The config of one stage from the ``[name]`` table of a recipe, validated as
    :func:`load_recipe` validates it, with command-line ``overrides`` on top (``None``: not
    given; their paths relative to the current folder).

    The recipe may be a whole pipeline or hold that table alone; without ``path`` the config
    is the overrides. Relative paths of the table are relative to the recipe, a top-level
    ``seed`` applies when the table has none, and a ``[render]`` table without models renders
    the normalize stage's output under ``out``.

    Raises
    ------
    ConfigError
        Unreadable TOML, unknown keys, wrong types, missing input folders; the message starts
        with the recipe path and names the key.
    """
    from kgdata import config as configs

    given = {k: v for k, v in overrides.items() if v is not None}
    if path is None:
        return _stage_settings(name, given, 0, Path.cwd(), None, (name,), configs)
    path = _absolute(path)
    table = read_recipe(path)
    base = path.parent
    try:
        if name in table and not isinstance(table[name], dict):
            raise ConfigError(f"{name}: give a table ([{name}]), not {table[name]!r}")
        seed = table.get("seed", 0)
        if not isinstance(seed, int) or seed < 0:
            raise ConfigError("seed: a non-negative integer")
        out = _resolve(base, table["out"]) if "out" in table else None
        stages = tuple(table.get("stages", [s for s in STAGE_ORDER if s in table]))
        settings = dict(table.get(name, {}))
        return _stage_settings(name, settings, seed, base, out, stages, configs, given)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_recipe(path: Path, out: Path | None = None) -> Recipe:
    """Read and validate a recipe; ``out`` overrides its output folder.

    Raises
    ------
    ConfigError
        Unreadable TOML, unknown keys or stages, wrong types, missing input folders. The
        message starts with the recipe path and names the key.
    """
    from kgdata import config as configs

    path = _absolute(path)
    table = read_recipe(path)
    base = path.parent
    try:
        unknown = sorted(set(table) - _TOP_LEVEL)
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown key "
                              f"(known: {', '.join(sorted(_TOP_LEVEL))})")
        stages = table.get("stages", [s for s in STAGE_ORDER if s in table])
        if not isinstance(stages, list) or not stages:
            raise ConfigError("stages: give a non-empty list of stage names")
        for name in stages:
            if name not in STAGE_ORDER:
                raise ConfigError(f"stages: unknown stage {name!r} "
                                  f"(known: {', '.join(STAGE_ORDER)})")
        stages = tuple(s for s in STAGE_ORDER if s in stages)
        seed = table.get("seed", 0)
        if not isinstance(seed, int) or seed < 0:
            raise ConfigError("seed: a non-negative integer")
        out_dir = out if out is not None else table.get("out")
        if out_dir is None:
            raise ConfigError("out: no output folder (give it in the recipe or with --out)")
        out_dir = _resolve(base, out_dir) if out is None else _absolute(out)
        for name in STAGE_ORDER:
            if name in table and not isinstance(table[name], dict):
                raise ConfigError(f"{name}: give a table ([{name}]), not {table[name]!r}")
        settings = {name: _stage_settings(name, dict(table.get(name, {})), seed, base, out_dir,
                                          stages, configs) for name in stages}
        _check_inputs(stages, out_dir)
        _check_out_outside_sources(settings, out_dir)
        _check_references(settings)
        _check_across_stages(settings)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return Recipe(path=path, out=out_dir, seed=seed, stages=stages, settings=settings)


def _stage_settings(name: str, table: dict, seed: int, base: Path, out: Path | None,
                    stages: tuple[str, ...], configs, overrides: dict | None = None) -> Any:
    """Validate one stage table, with the pipeline's defaults for its inputs (``out``: the
    recipe's output folder, when it has one) and ``overrides`` on top of the table."""
    models = out / NORMALIZE.output if out is not None else None
    overrides = overrides or {}
    if name == "normalize":
        if "src" not in table:
            raise ConfigError("normalize.src: the folder of raw meshes is missing")
        src = _resolve(base, table.pop("src"))
        if not src.exists():
            raise ConfigError(f"normalize.src: {src} does not exist")
        table.setdefault("seed", seed)
        return src, build_config(configs.NormalizeConfig, {**table, **overrides}, name)
    if name == "render":
        table.setdefault("seed", seed)
        table["models"] = [_resolve(base, p) for p in table.get("models", [])] or (
            [models] if models is not None else [])
        table["backgrounds"] = [_resolve(base, p) for p in table.get("backgrounds", [])]
        table.update({k: [_absolute(p) for p in v] if k in ("models", "backgrounds") else v
                      for k, v in overrides.items()})
        for key in ("models", "backgrounds"):
            for folder in table[key]:
                produced = folder == models and "normalize" in stages
                if not produced and not Path(folder).exists():
                    raise ConfigError(f"render.{key}: {folder} does not exist")
        return build_config(configs.RenderConfig, table, name)
    if name == "verify":
        return build_config(configs.VerifyConfig, {**table, **overrides}, name)
    model = {"prior": configs.PriorConfig, "grasp_objects": configs.GraspObjectsConfig,
             "grasp_scenes": configs.GraspScenesConfig,
             "shard": configs.ShardConfig}[name]
    if "seed" in model.model_fields:
        table.setdefault("seed", seed)
    # file-valued options, like the folders above, are relative to the recipe
    if isinstance(table.get("reference"), str):
        table["reference"] = str(_resolve(base, table["reference"]))
    if name == "shard" and isinstance(table.get("sources"), list):
        table["sources"] = [{**entry, "scenes": str(_resolve(base, entry["scenes"]))}
                            if isinstance(entry, dict) and isinstance(entry.get("scenes"), str)
                            else entry for entry in table["sources"]]
    gripper = table.get("gripper")
    if isinstance(gripper, str) and (gripper.endswith(".toml") or "/" in gripper):
        table["gripper"] = str(_resolve(base, gripper))
    return build_config(model, {**table, **overrides}, name)


def _check_inputs(stages: tuple[str, ...], out: Path) -> None:
    """Every stage's input is made by an earlier stage of the recipe or is already there."""
    for name in stages:
        for source in STAGES[name].inputs:
            folder = out / STAGES[source].output
            if source not in stages and not folder.is_dir():
                raise ConfigError(f"stages: {name} reads {folder}, which neither exists nor is "
                                  f"made by this recipe (add {source!r} to the stages)")


def _source_folders(settings: dict[str, Any]) -> list[tuple[str, Path]]:
    """The folders the recipe names as inputs: (key, folder). (``render.models`` by default
    is ``<out>/models``, which cannot hold ``out``.)"""
    folders = [("normalize.src", settings["normalize"][0])] if "normalize" in settings else []
    render = settings.get("render")
    if render is not None:
        folders += [("render.backgrounds", Path(f)) for f in render.backgrounds]
        folders += [("render.models", Path(f)) for f in render.models]
    return folders


def _check_out_outside_sources(settings: dict[str, Any], out: Path) -> None:
    """``out`` is neither a folder the recipe reads nor inside one (links resolved): the run
    would write its records, lock and outputs into the user's sources. Checked when the recipe
    is loaded, before anything is written."""
    for key, folder in _source_folders(settings):
        if tree_relation(out, folder) in ("is", "lies inside"):
            raise ConfigError(f"out: {out} lies inside {key} {folder}: the run would write into "
                              "its own inputs; give an output folder outside them")


def _check_references(settings: dict[str, Any]) -> None:
    """Files and folders the options name: grippers, backgrounds, the reference prior."""
    from kgdata.errors import KgdataError

    for name in ("grasp_objects", "grasp_scenes"):
        config = settings.get(name)
        if config is None or config.gripper is None:
            continue
        try:
            from kgdata.grasp.gripper import gripper_geometry, load_gripper

            gripper_geometry(load_gripper(config.gripper))
        except KgdataError as exc:
            raise ConfigError(f"{name}.gripper: {exc}") from None
    render = settings.get("render")
    if render is not None:
        from kgdata.render.background import find_backgrounds

        for folder in render.backgrounds:
            try:
                find_backgrounds(folder)
            except KgdataError as exc:
                raise ConfigError(f"render.backgrounds: {exc}") from None
        known = {c.name for c in _categories()}
        for key in ("categories", "distractor_categories"):
            unknown = sorted(set(getattr(render, key) or ()) - known)
            if key == "categories" and unknown:
                raise ConfigError(f"render.{key}: {unknown[0]!r} is not a NOCS category "
                                  f"({', '.join(sorted(known))})")
    prior = settings.get("prior")
    if prior is not None and prior.reference is not None and not Path(prior.reference).is_file():
        raise ConfigError(f"prior.reference: {prior.reference} does not exist")


def _categories():
    from kgdata.categories import NOCS_CATEGORIES

    return NOCS_CATEGORIES


def _check_across_stages(settings: dict[str, Any]) -> None:
    """Options of one stage that bound another's: the points normalize writes per model are
    what prior and shard can take."""
    if "normalize" in settings:
        written = settings["normalize"][1].points
        needs = [("prior.points", settings["prior"].points) if "prior" in settings else None,
                 ("shard.model_points", settings["shard"].model_points)
                 if "shard" in settings else None]
        for key, count in filter(None, needs):
            if count > written:
                raise ConfigError(f"{key}: {count} exceeds normalize.points = {written} (the "
                                  "points each model gets): lower it or raise normalize.points")
    render, shard = settings.get("render"), settings.get("shard")
    if render is not None and shard is not None:
        if shard.min_points > render.width * render.height:
            raise ConfigError(f"shard.min_points: {shard.min_points} exceeds the "
                              f"{render.width}x{render.height} pixels of a rendered frame")

