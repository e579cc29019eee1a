"""``kgdata export nocs``: a run's frames and models in the released CAMERA layout, the one the
NOCS, SPD, SGPA and DualPoseNet code reads unchanged.

Layout of ``<out>`` (a data root like theirs)::

    CAMERA/<split>/<scene:05d>/<frame:04d>_{color,coord,depth,mask}.png, <frame:04d>_meta.txt
        exactly 10 frames per folder, folders numbered 00000.. without gaps in each split
        (the loaders list ``10 * number of folders`` frames by index); files as kgdata's
        frames (:mod:`kgdata.io.nocs` documents how the loaders decode them), linked or copied;
        ``_meta.txt`` ``inst_id cls_id synset_id model_id`` with ShapeNet synsets
    CAMERA/<split>_list_all.txt   every frame, ``<split>/<scene:05d>/<frame:04d>`` per line
                                  (what SPD's ``create_img_list`` writes)
    CAMERA/<split>_list.txt       the frames with at least one labelled instance (both lists
                                  and CAMERA/<split>/ exist for both splits, empty or not)
    camera_full_depths/<split>/<scene:05d>/<frame:04d>_composed.png   composed depth (objects
                                  over background, uint16 mm), where ``load_composed_depth``
                                  looks for it
    obj_models/<split>/<synset>/<model_id>/model.obj, bbox.txt
                                  (the six synset folders exist in both splits, empty or not)
                                  the models used by the split's frames in the released
                                  convention: z mirrored relative to the NOCS map (vertex
                                  ``(x, y, -z)``, faces reversed so normals stay outward; UVs,
                                  ``model.mtl`` and textures kept), so
                                  the z flip of SPD's model-point preprocessing and of NOCS's
                                  mesh loader gives the NOCS frame back; ``bbox.txt`` of the
                                  mirrored vertices, row 0 max corner, row 1 min corner.
                                  Vertex lines are ``v x y z`` only, as released: SPD's
                                  ``load_obj`` reads every number of a ``v`` line as a
                                  coordinate. A model with vertex colours (kgdata's
                                  ``v x y z r g b``) carries them in its ``model.mtl``
                                  instead: each material's ``Kd`` multiplied by the
                                  area-weighted mean colour of its faces
                                  (:func:`material_colours`; the per-vertex variation is
                                  lost, textures are kept as they are)
    assets/mean_points_emb.npy    the run's priors in SPD's frame (mug row body-centred; see
                                  :func:`kgdata.io.priors.spd_mean_points_emb`), when the run
                                  has priors
    export.json                   written last: ``format`` ("kgdata-export-nocs/1"), source
                                  folders, options, intrinsics, per split its folders, frames
                                  and models, ``frames`` {exported frame: source
                                  ``<scene>/<frame>``}, ``dropped``, ``files`` (linked /
                                  copied), ``warnings``

Frames are re-packed: each split's frames, in (scene, frame) order, fill folders of 10 (a
source scene of 12 frames is not cut to 10 the way the loaders would cut it). Splits are whole
source scenes, decided as :func:`kgdata.seeding.scene_split` decides them (seed and val
fraction of the run's shards when it has some), so the exported val split is the shard val
split. The whole export is written to a temporary folder and renamed at the end
(:mod:`kgdata.export.common`); every check runs before the first file is written.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kgdata.batch.units import UnitResult
from kgdata.categories import SPD_ORDER
from kgdata.config import NocsExportConfig, ShardConfig
from kgdata.errors import InputError
from kgdata.export.common import (
    ExportError,
    place_file,
    scenes_folder,
    stage_folder,
)
from kgdata.io import nocs
from kgdata.io.atomic import write_npy, write_text
from kgdata.io.models import format_bbox, read_meta, read_obj
from kgdata.seeding import scene_split

EXPORT_FORMAT = "kgdata-export-nocs/1"
#: Frames per scene folder that the released loaders list (NOCS ``load_camera_scenes``,
#: SPD/SGPA ``create_img_list``).
CAMERA_FRAMES = 10
#: CAMERA's intrinsics (fx, fy, cx, cy), hard-coded in the released loaders.
CAMERA_INTRINSICS = (577.5, 577.5, 319.5, 239.5)
SPLITS = ("train", "val")
FRAME_FILES = ("color", "coord", "depth", "mask")


@dataclass
class SourceFrame:
    """A complete source frame and where it goes."""

    scene: str
    frame: int
    instances: list[nocs.NocsInstance]
    split: str = "train"
    target: tuple[int, int] | None = None  # (folder, frame) in the split

    @property
    def key(self) -> str:
        return f"{self.scene}/{self.frame:04d}"


@dataclass
class ExportPlan:
    """Everything an export writes, decided before any file is written."""

    scenes_dir: Path
    frames: list[SourceFrame]
    intrinsics: dict[str, float]
    models: dict[tuple[str, str], Path]  # (synset, model_id) -> model folder
    synsets: dict[str, str]  # category -> synset
    dropped: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _negate(token: str) -> str:
    """A decimal number's text, negated without rounding (``0.25`` -> ``-0.25``)."""
    return token[1:] if token.startswith("-") else f"-{token.lstrip('+')}"


def mirror_obj_text(text: str) -> tuple[str, np.ndarray]:
    """The released convention of a NOCS-frame OBJ: every vertex ``(x, y, z)`` -> ``(x, y,
    -z)`` (and every normal), every face's corners reversed so that the mirrored surface still
    faces outwards; UVs, materials and the order of everything kept, vertex colours (``v x y z
    r g b``) left out (:func:`material_colours` carries them). The numbers are negated as
    text, so flipping z again gives the source's values exactly.

    Returns the OBJ text and the mirrored vertices (V, 3) float64.
    """
    lines, vertices = [], []
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] in ("v", "vn") and len(parts) >= 4:
            parts = [*parts[:3], _negate(parts[3])]
            if parts[0] == "v":
                vertices.append([float(v) for v in parts[1:4]])
            line = " ".join(parts)
        elif parts and parts[0] == "f":
            line = " ".join(["f", *parts[:0:-1]])
        lines.append(line)
    return "\n".join(lines) + "\n", np.asarray(vertices, np.float64).reshape(-1, 3)


def material_colours(vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray,
                     face_material: list[str | None]) -> dict[str, np.ndarray]:
    """The area-weighted mean vertex colour of each material's faces.

    vertices: (V, 3); faces: (F, 3) vertex indices; colours: (V, 3) in [0, 1]; face_material:
    (F,) material names (``None`` before any ``usemtl``). A face's mean colour is the mean of
    its corners' (the mean of the barycentric interpolation), weighted by its area. Returns
    ``{name: (3,) float64}`` for the named materials (each has faces of non-zero area: the
    normalize stage drops degenerate faces).
    """
    corners = np.asarray(vertices, np.float64)[faces]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0],
                                         corners[:, 2] - corners[:, 0]), axis=1)
    face_colour = np.asarray(colours, np.float64)[faces].mean(axis=1)
    names = np.array([m or "" for m in face_material])
    weights = {name: area * (names == name) for name in sorted(set(names) - {""})}
    return {name: w @ face_colour / w.sum() for name, w in weights.items()}


def recolour_mtl(text: str, colours: dict[str, np.ndarray]) -> str:
    """``model.mtl`` text with each listed material's ``Kd`` multiplied by its colour (3,); the
    other lines and materials as they are."""
    lines, current = [], None
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] == "newmtl":
            current = " ".join(parts[1:])
        elif parts and parts[0] == "Kd" and current in colours:
            kd = np.asarray([float(v) for v in parts[1:4]]) * colours[current]
            line = "Kd " + " ".join(f"{v:.6f}" for v in kd)
        lines.append(line)
    return "\n".join(lines) + "\n"


def exported_model(folder: Path) -> dict[str, str]:
    """The texts of one model's ``obj_models`` files: ``model.obj`` (mirrored), ``bbox.txt``
    and, for a vertex-coloured model, ``model.mtl`` with the colours in its ``Kd``."""
    obj, vertices = mirror_obj_text((folder / "model.obj").read_text("utf-8"))
    texts = {"model.obj": obj, "bbox.txt": format_bbox(vertices)}
    source_v, faces, extra = read_obj(folder / "model.obj")
    if extra["colors"] is not None and (folder / "model.mtl").is_file():
        colours = material_colours(source_v, faces, extra["colors"], extra["face_material"])
        texts["model.mtl"] = recolour_mtl((folder / "model.mtl").read_text("utf-8"), colours)
    return texts


def _intrinsics_key(camera: dict) -> tuple:
    return tuple(round(float(camera[k]), 6) for k in ("fx", "fy", "cx", "cy", "width", "height"))


def _split_options(run: Path, config: NocsExportConfig) -> tuple[int, float]:
    """The seed and val fraction of the split: the options, else the run's shards', else 0
    and 0.1 (the shard stage's defaults)."""
    seed, fraction = config.seed, config.val_fraction
    index = Path(run) / "shards" / "index.json"
    if (seed is None or fraction is None) and index.is_file():
        try:
            options = json.loads(index.read_text("utf-8")).get("options", {})
        except (OSError, json.JSONDecodeError):
            options = {}
        seed = options.get("seed", 0) if seed is None else seed
        fraction = options.get("val_fraction", 0.1) if fraction is None else fraction
    defaults = ShardConfig()
    return (defaults.seed if seed is None else seed,
            defaults.val_fraction if fraction is None else fraction)


def plan_export(run: Path, config: NocsExportConfig) -> ExportPlan:
    """Check the run and decide every exported file (nothing is written).

    Raises
    ------
    InputError, ExportError
        No scenes, an incomplete frame, mixed intrinsics, a model folder missing, two models
        under one (synset, model_id), a labelled category without a synset, a scene of another
        frame count without ``repack``, or a split that does not fill its last folder with
        ``remainder`` "error".
    """
    scenes_dir = scenes_folder(run)
    synsets = {**nocs.SYNSETS, **config.synsets}
    split_seed, val_fraction = _split_options(run, config)
    frames: list[SourceFrame] = []
    intrinsics: dict[tuple, list[str]] = {}
    cameras: dict[tuple, dict] = {}
    models: dict[tuple[str, str], Path] = {}
    warnings: list[str] = []
    distractors_left: set[str] = set()
    for scene_dir in nocs.scene_dirs(scenes_dir):
        indices = nocs.frame_indices(scene_dir)
        if not indices:
            continue
        camera = nocs.read_scene_camera(scene_dir)
        key = _intrinsics_key(camera)
        intrinsics.setdefault(key, []).append(scene_dir.name)
        cameras[key] = camera
        if not config.repack and len(indices) != CAMERA_FRAMES:
            raise ExportError(f"{scene_dir}: {len(indices)} frames; the released loaders read "
                              f"exactly {CAMERA_FRAMES} per folder: export with re-packing "
                              "(the default) or render with frames_per_scene = 10")
        split = scene_split(scene_dir.name, split_seed, val_fraction)
        for frame in indices:
            for suffix in (*FRAME_FILES, "composed", "meta", "label"):
                path = nocs.frame_path(scene_dir, frame, suffix)
                if not path.is_file():
                    raise InputError(path, "missing: the frame is incomplete (an interrupted "
                                     "render? run it again to finish it)")
            instances = nocs.read_label(nocs.frame_path(scene_dir, frame, "label"))
            for inst in instances:
                synset = synsets.get(inst.category) or (
                    inst.synset if inst.synset != nocs.UNKNOWN_SYNSET else None)
                if synset is None:
                    if inst.class_id != 0:
                        raise ExportError(
                            f"{nocs.frame_path(scene_dir, frame, 'label')}: category "
                            f"{inst.category!r} has no ShapeNet synset; give one with --synset "
                            f"{inst.category}=<8 digits>")
                    distractors_left.add(inst.category)
                    continue
                folder = nocs.model_folder(scenes_dir, inst)
                if read_meta(folder) is None:
                    raise InputError(folder, f"model of {scene_dir.name}/{frame:04d} instance "
                                     f"{inst.inst_id} is missing or incomplete (the normalize "
                                     "stage's output must stay beside the scenes)")
                previous = models.setdefault((synset, inst.model_id), folder.resolve())
                if previous != folder.resolve():
                    raise ExportError(f"two models export as {synset}/{inst.model_id}: "
                                      f"{previous} and {folder}; rename one instance folder")
            frames.append(SourceFrame(scene_dir.name, frame, instances, split))
    if not frames:
        raise InputError(scenes_dir, "no frames (<frame:04d>_meta.txt) in the scene folders")
    if len(intrinsics) > 1:
        listing = "; ".join(f"fx fy cx cy w h = {k}: scenes {', '.join(v[:3])}"
                            + (" ..." if len(v) > 3 else "") for k, v in intrinsics.items())
        raise ExportError(f"{scenes_dir}: mixed intrinsics ({listing}); the released loaders "
                          "use one camera for all of CAMERA: export runs of one camera")
    key = next(iter(intrinsics))
    if key[:4] != CAMERA_INTRINSICS or key[4:] != (640, 480):
        warnings.append(f"intrinsics fx fy cx cy = {key[:4]} at {key[4]}x{key[5]} are not "
                        f"CAMERA's {CAMERA_INTRINSICS} at 640x480, which the released loaders "
                        "hard-code: set their camera parameters to these")
    if distractors_left:
        warnings.append(f"distractor models of {', '.join(sorted(distractors_left))} are not "
                        "exported (no synset; give one with --synset CATEGORY=ID)")
    plan = ExportPlan(scenes_dir, frames, {k: cameras[key][k] for k in
                                           ("fx", "fy", "cx", "cy", "width", "height")},
                      models, synsets, warnings=warnings)
    _assign_targets(plan, config)
    return plan


def _assign_targets(plan: ExportPlan, config: NocsExportConfig) -> None:
    for split in SPLITS:
        members = [f for f in plan.frames if f.split == split]
        extra = len(members) % CAMERA_FRAMES
        if extra and config.remainder == "error":
            raise ExportError(
                f"the {split} split has {len(members)} frames, not a multiple of "
                f"{CAMERA_FRAMES}: the released loaders read {CAMERA_FRAMES} frames per folder. "
                f"Render a multiple of {CAMERA_FRAMES} frames per split, or export with "
                f"--remainder drop to leave out the last {extra}")
        keep = members[:len(members) - extra]
        plan.dropped += [f.key for f in members[len(keep):]]
        for number, source in enumerate(keep):
            source.target = divmod(number, CAMERA_FRAMES)
    plan.frames = [f for f in plan.frames if f.target is not None]
    if not plan.frames:
        raise ExportError("no frame left to export (fewer than 10 frames per split)")


def target_name(split: str, target: tuple[int, int]) -> str:
    """``<split>/<folder:05d>/<frame:04d>`` (a line of the list files)."""
    return f"{split}/{target[0]:05d}/{target[1]:04d}"


def _synset_of(plan: ExportPlan, inst: nocs.NocsInstance) -> str | None:
    synset = plan.synsets.get(inst.category) or (
        inst.synset if inst.synset != nocs.UNKNOWN_SYNSET else None)
    return synset


@dataclass(frozen=True)
class FrameCopy:
    """One source frame placed in the CAMERA layout (a work unit).

    Attributes
    ----------
    source
        The frame and where it goes.
    scenes_dir
        The run's scenes folder.
    tmp
        The export's temporary root.
    link
        ``hardlink`` or ``copy``.
    meta
        The frame's ``_meta.txt`` with ShapeNet synsets.
    """

    source: SourceFrame
    scenes_dir: Path
    tmp: Path
    link: str
    meta: str


def frame_copies(plan: ExportPlan, tmp: Path, link: str) -> list[tuple[str, FrameCopy]]:
    """The ``(key, unit)`` of every frame of ``plan``."""
    units = []
    for source in plan.frames:
        rows = [nocs.NocsInstance(i.inst_id, i.class_id, i.category,
                                  _synset_of(plan, i) or nocs.UNKNOWN_SYNSET, i.model_id,
                                  i.sRT, i.size) for i in source.instances]
        units.append((source.key, FrameCopy(source, plan.scenes_dir, tmp, link,
                                            nocs.format_meta(rows))))
    return units


#: How each placed image is decoded, as the loaders will decode it.
_DECODERS = {"color": nocs.read_color, "coord": nocs.read_coord, "depth": nocs.read_depth,
             "mask": nocs.read_mask, "composed": nocs.read_depth}


def check_frame_images(scene_dir: Path, frame: int) -> None:
    """Every image the export places decodes and all have one size: a truncated or lying PNG
    is not linked into the released layout.

    Raises
    ------
    InputError
        Naming the image that cannot be decoded, or the colour image when sizes differ.
    """
    sizes = {suffix: decode(nocs.frame_path(scene_dir, frame, suffix)).shape[:2]
             for suffix, decode in _DECODERS.items()}
    if len(set(sizes.values())) != 1:
        raise InputError(nocs.frame_path(scene_dir, frame, "color"),
                         f"the frame's images differ in size: {sizes}")


def write_frame(unit: FrameCopy) -> UnitResult:
    """Place one frame's images (each checked to decode first) and write its ``_meta.txt``;
    ``info["files"]`` counts the files linked and copied."""
    source, files = unit.source, {"link": 0, "copy": 0}
    scene_dir = unit.scenes_dir / source.scene
    check_frame_images(scene_dir, source.frame)
    folder, frame = source.target
    target_dir = unit.tmp / "CAMERA" / source.split / f"{folder:05d}"
    for suffix in FRAME_FILES:
        kind = place_file(nocs.frame_path(scene_dir, source.frame, suffix),
                          nocs.frame_path(target_dir, frame, suffix), unit.link)
        files[kind] += 1
    kind = place_file(nocs.frame_path(scene_dir, source.frame, "composed"),
                      nocs.frame_path(unit.tmp / "camera_full_depths" / source.split /
                                      f"{folder:05d}", frame, "composed"), unit.link)
    files[kind] += 1
    write_text(nocs.frame_path(target_dir, frame, "meta"), unit.meta)
    return UnitResult(source.key, "done", info={"files": files})


def write_models(plan: ExportPlan, tmp: Path, link: str) -> dict[str, list[str]]:
    used: dict[str, set[tuple[str, str]]] = {split: set() for split in SPLITS}
    for source in plan.frames:
        for inst in source.instances:
            synset = _synset_of(plan, inst)
            if synset is not None and (synset, inst.model_id) in plan.models:
                used[source.split].add((synset, inst.model_id))
    written: dict[str, list[str]] = {}
    texts: dict[tuple[str, str], dict[str, str]] = {}
    for split in SPLITS:  # SPD's shape preprocessing lists all six synset folders of each split
        for synset in nocs.SYNSETS.values():
            (tmp / "obj_models" / split / synset).mkdir(parents=True, exist_ok=True)
    for split, keys in used.items():
        for key in sorted(keys):
            source = plan.models[key]
            if key not in texts:
                texts[key] = exported_model(source)
            folder = tmp / "obj_models" / split / key[0] / key[1]
            for name, text in texts[key].items():
                write_text(folder / name, text)
            for extra in sorted([*source.glob("model.mtl"), *source.glob("texture_*.png")]):
                if extra.name not in texts[key]:
                    place_file(extra, folder / extra.name, link)  # appearance, as it is
        written[split] = [f"{s}/{m}" for s, m in sorted(keys)]
    return written


def write_lists(plan: ExportPlan, tmp: Path) -> None:
    for split in SPLITS:
        members = sorted((f for f in plan.frames if f.split == split), key=lambda f: f.target)
        (tmp / "CAMERA" / split).mkdir(parents=True, exist_ok=True)  # listed even when empty
        names = [target_name(split, f.target) for f in members]
        labelled = [n for n, f in zip(names, members, strict=True)
                    if any(1 <= i.class_id <= len(SPD_ORDER) for i in f.instances)]
        write_text(tmp / "CAMERA" / f"{split}_list_all.txt", "".join(n + "\n" for n in names))
        write_text(tmp / "CAMERA" / f"{split}_list.txt", "".join(n + "\n" for n in labelled))


def write_priors(run: Path, tmp: Path, warnings: list[str]) -> str | None:
    from kgdata.io.priors import list_categories, read_category, spd_mean_points_emb

    priors_dir = stage_folder(run, "priors")
    if priors_dir is None or not list_categories(priors_dir):
        warnings.append(f"{Path(run) / 'priors'}: no priors, so no assets/mean_points_emb.npy "
                        "(SPD's PoseDataset loads it): run kgdata prior and export again")
        return None
    models = {}
    for folder in list_categories(priors_dir):
        prior = read_category(folder)
        models[prior.category] = prior.model
    sizes = {len(m) for m in models.values()}
    if len(sizes) != 1:
        warnings.append(f"priors of different sizes {sorted(sizes)}: assets/ not written")
        return None
    stack, missing, _ = spd_mean_points_emb(models, sizes.pop())
    write_npy(tmp / "assets" / "mean_points_emb.npy", stack)
    if missing:
        warnings.append(f"assets/mean_points_emb.npy: no prior for {', '.join(missing)} "
                        "(zeros in those rows)")
    return str(priors_dir)
