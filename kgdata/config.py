"""Validated configuration models, one per stage.

Configs are pydantic models: unknown keys and wrong types fail at construction with a message
that names the key, before any work starts.
"""

from __future__ import annotations

import re
import types
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from kgdata.errors import ConfigError

_AXIS = re.compile(r"^[+-]?[xyz]$")


class StageConfig(BaseModel):
    """Base of all stage configs: strict about unknown keys, immutable once built."""

    model_config = ConfigDict(extra="forbid", frozen=True)


Config = TypeVar("Config", bound=BaseModel)


def validation_message(exc: ValidationError, where: str = "") -> str:
    """``key.path: reason`` of the first error, prefixed by ``where`` (a recipe table)."""
    error = exc.errors()[0]
    key = ".".join(str(p) for p in (where, *error["loc"]) if p != "") or "options"
    return f"{key}: {error['msg']}"


def _type_problem(annotation: Any, value: Any) -> str | None:
    """Why ``value`` is not strictly of ``annotation`` (bool, int, float, str, their tuples and
    lists, optionals), or ``None``; other annotations are left to pydantic."""
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        problems = [_type_problem(a, value) for a in args if a is not type(None)]
        return None if any(p is None for p in problems) else problems[0]
    if annotation is bool:
        return None if isinstance(value, bool) else f"{value!r} is not true or false"
    if annotation is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else \
            f"{value!r} is not an integer"
    if annotation is float:
        return None if isinstance(value, int | float) and not isinstance(value, bool) else \
            f"{value!r} is not a number"
    if annotation is str:
        return None if isinstance(value, str) else f"{value!r} is not a string"
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            return f"{value!r} is not a list"
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            items = [args[0] if args else Any] * len(value)
        else:
            items = list(args) + [Any] * max(0, len(value) - len(args))
        for item, annotation_i in zip(value, items, strict=False):
            problem = _type_problem(annotation_i, item)
            if problem is not None:
                return problem
    return None


def strict_types(model: type[BaseModel], values: dict, where: str = "") -> None:
    """Refuse values that pydantic would coerce: ``true`` for a number, ``"8"`` for 8, ``1`` for
    a switch. Nested tables (``[render.plane]``) are checked against their models.

    Raises
    ------
    ConfigError
        Naming ``where.key`` and the value.
    """
    for key, value in values.items():
        field = model.model_fields.get(key)
        if field is None or value is None:
            continue  # unknown keys: pydantic names them
        name = f"{where}.{key}" if where else key
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            if isinstance(value, dict):
                strict_types(annotation, value, name)
            continue
        problem = _type_problem(annotation, value)
        if problem is not None:
            raise ConfigError(f"{name}: {problem}")


def build_config(model: type[Config], values: dict, where: str = "") -> Config:
    """``model(**values)``; a validation error becomes a :class:`ConfigError` naming the key.

    ``None`` values are left out, so that options not given keep the model's defaults. Types
    are strict (:func:`strict_types`): a recipe's ``frames = true`` is an error, not 1.
    """
    values = {k: v for k, v in values.items() if v is not None}
    strict_types(model, values, where)
    try:
        return model(**values)
    except ValidationError as exc:
        raise ConfigError(validation_message(exc, where)) from None


class NormalizeConfig(StageConfig):
    """Options of ``kgdata normalize``.

    Attributes
    ----------
    category
        Category of every instance (SRC is then one category folder or one file).
    units
        Source length unit, or ``auto`` to detect it from the size.
    orient
        ``auto`` matches against canonical templates (the 24 axis-aligned rotations, then yaw
        for asymmetric categories); ``none`` trusts the source axes.
    up
        Source axis that becomes canonical +y, e.g. ``+z`` (overrides ``orient``).
    front
        Source axis that becomes canonical +x: the mug handle, camera lens or laptop user side
        (with ``up``).
    points
        Surface points per instance written to ``points.npy``.
    mesh_glob
        Only merge the instance files whose relative path matches this glob (default: ignore
        collision proxies, keep the most detailed alternative, merge parts).
    seed
        Seed of the surface sampling.
    """

    category: str | None = None
    units: Literal["auto", "m", "cm", "mm"] = "auto"
    orient: Literal["none", "auto"] = "auto"
    up: str | None = None
    front: str | None = None
    points: int = Field(2048, ge=16, le=1_000_000)
    mesh_glob: str | None = None
    seed: int = Field(0, ge=0)

    @field_validator("up", "front")
    @classmethod
    def _axis(cls, value: str | None) -> str | None:
        if value is not None and not _AXIS.match(value.strip().lower()):
            raise ValueError(f"{value!r} is not an axis: use x, y or z with an optional sign")
        return None if value is None else value.strip().lower()

    @model_validator(mode="after")
    def _front_needs_up(self) -> NormalizeConfig:
        if self.front is not None and self.up is None:
            raise ValueError("front is given without up: give both")
        if self.up and self.front and self.up.lstrip("+-") == self.front.lstrip("+-"):
            raise ValueError(f"up {self.up!r} and front {self.front!r} are the same axis")
        return self

    def fingerprint(self) -> dict:
        """The options that change the output (what the resume check compares)."""
        return self.model_dump(exclude={"category"})


# --- render stage -------------------------------------------------------------------------



class PlaneConfig(StageConfig):
    """How the table plane of a background is found (``[render.plane]``).

    Attributes
    ----------
    distance_m
        RANSAC inlier distance to the plane (m); also the support-region tolerance.
    iterations
        Most RANSAC hypotheses per candidate plane (fewer once the best plane's inlier share
        makes a better one unlikely).
    stride
        Pixel stride of the point cloud given to RANSAC (the support region is full resolution).
    min_inliers
        Fewest full-resolution support pixels of a usable plane.
    max_view_deg
        Largest angle between the plane normal and the line of sight to the support region's
        centre: a plane seen nearly edge-on is no table to put objects on.
    candidates
        Planes tried, largest first, before the background is declared unusable.
    clutter_height_m
        Background points this far above the plane (min, max) occupy the table: real objects.
    """

    distance_m: float = Field(0.01, gt=0.0, le=0.1)
    iterations: int = Field(1000, ge=10, le=100_000)
    stride: int = Field(4, ge=1, le=16)
    min_inliers: int = Field(3000, ge=100)
    max_view_deg: float = Field(80.0, gt=0.0, le=90.0)
    candidates: int = Field(3, ge=1, le=10)
    clutter_height_m: tuple[float, float] = (0.015, 0.5)


class LightConfig(StageConfig):
    """Randomised lights of the colour image (``[render.lights]``).

    Each level is drawn uniformly from its (min, max) per frame: ``ambient`` (fraction of the
    albedo), ``sun`` (irradiance of a directional light from above the table), ``point``
    (irradiance at 1 m of each of ``point_lights`` lights over the table, falling off with
    distance squared); ``tint`` is the per-frame relative jitter of every albedo channel.
    With ``match_background`` all levels are then scaled so the table top would show the
    background's table luminance for a table albedo drawn from ``table_albedo``, and light
    colours lean by ``white_balance`` (0: white lights) towards the frame's white balance, read
    from its brightest unclipped pixels (:func:`kgdata.render.shading.table_statistics`; not the
    table's own colour, which a green cloth would give every object).
    ``sun_radius_deg``: angular radius of the sun (soft shadows; 0 = hard).
    """

    ambient: tuple[float, float] = (0.4, 0.8)
    sun: tuple[float, float] = (0.2, 0.6)
    point: tuple[float, float] = (0.05, 0.3)
    point_lights: int = Field(2, ge=0, le=8)
    tint: float = Field(0.15, ge=0.0, le=1.0)
    match_background: bool = True
    table_albedo: tuple[float, float] = (0.25, 0.55)
    white_balance: float = Field(0.3, ge=0.0, le=1.0)
    sun_radius_deg: float = Field(1.5, ge=0.0, le=20.0)


class SensorConfig(StageConfig):
    """The background camera's look on the inserted objects (``[render.sensor]``).

    ``blur``: ``measure`` matches the object layer's edges to the edge blur read on the whole
    background frame (:func:`kgdata.render.sensor.blur_level`): a blur where the frame is softer,
    the unsharp mask that reads alike where it is sharper (in-camera sharpening); ``draw``
    draws the Gaussian sigma (px) from ``blur_px``; ``noise``: ``measure`` adds the background's
    own noise level (robust estimate on the table's flattest blocks) to the object pixels,
    ``none`` adds none; ``gain``: range of the per-channel colour gain of the
    objects; ``jpeg_quality``: range of the JPEG quality the object region is passed through
    (``None``: no compression). ``enabled = false`` turns all of it off.
    """

    enabled: bool = True
    blur: Literal["measure", "draw"] = "measure"
    blur_px: tuple[float, float] = (0.0, 0.7)
    noise: Literal["measure", "none"] = "measure"
    gain: tuple[float, float] = (0.96, 1.04)
    jpeg_quality: tuple[int, int] | None = None


#: Frames per scene folder of CAMERA, which the released loaders assume.
CAMERA_FRAMES_PER_SCENE = 10


class RenderConfig(StageConfig):
    """Options of ``kgdata render`` (the ``[render]`` table of a recipe).

    Attributes
    ----------
    models
        Folders of normalised models (``<category>/<instance>/meta.json``) or of raw meshes
        (``<category>/<instance>/...``), which are normalised first into ``<out>/models``.
    backgrounds
        Folders with an ``intrinsics.json`` and colour/depth pairs (``color.png`` +
        ``depth.png`` or ``<stem>-color.png`` + ``<stem>-depth.png``).
    categories
        Categories whose instances are labelled objects (default: every NOCS category found).
    distractor_categories
        Categories whose instances are placed as distractors (class 0); models outside the NOCS
        categories are distractors too.
    frames, frames_per_scene
        Frames in total, and per scene folder (CAMERA: 10).
    objects, distractors
        Labelled objects and distractors per scene (fewer than 20 instances in all). An object
        that finds no room on a frame's table (every layout tried) is left out of that frame
        with a warning, as one that stays under ``min_visible_px`` is.
    min_objects
        Fewest instances a frame keeps: with fewer placed or visible, it is skipped (a real
        table cluttered with real objects often holds fewer than ``objects``).
    width, height
        Output size; backgrounds of other sizes are resized and centre-cropped.
    min_visible_px
        Fewest visible pixels of every placed object (occluded ones are moved or dropped).
    size
        ``model``: the instance's metric size from ``meta.json``; ``category``: the category's
        typical bbox diagonal.
    size_jitter
        Relative uniform jitter of the metric size (0.1: ±10 %).
    depth_noise
        ``kinect``: axial noise growing with depth², disparity quantisation, holes at edges.
    placement_tries
        Pose samples per object and layout before the object is left out.
    contact_sheet
        Write ``<scene>/contact_sheet.png`` with projected 3D boxes and axes.
    textures
        ``source``: the model's own appearance, procedural materials (per category, drawn per
        instance) where it has none; ``procedural``: procedural for every model; ``flat``: one
        random albedo per instance.
    shadows
        Objects cast shadows of the sun on the table and on each other.
    antialias
        Colour composited with per-pixel coverage on silhouettes (labels stay exact).
    sensor
        The background camera's look (:class:`SensorConfig`).
    seed
        Recipe seed: every scene and frame derives its own generator from it.
    """

    models: list[Path]
    backgrounds: list[Path]
    categories: list[str] | None = None
    distractor_categories: list[str] = []
    frames: int = Field(10, ge=1, le=10_000_000)
    frames_per_scene: int = Field(10, ge=1, le=10_000)
    objects: int = Field(5, ge=1, le=19)
    distractors: int = Field(0, ge=0, le=18)
    min_objects: int = Field(1, ge=1, le=19)
    width: int = Field(640, ge=32, le=8192)
    height: int = Field(480, ge=32, le=8192)
    min_visible_px: int = Field(200, ge=1)
    size: Literal["model", "category"] = "model"
    size_jitter: float = Field(0.0, ge=0.0, lt=0.5)
    depth_noise: Literal["none", "kinect"] = "none"
    placement_tries: int = Field(200, ge=1, le=100_000)
    contact_sheet: bool = True
    textures: Literal["source", "procedural", "flat"] = "source"
    shadows: bool = True
    antialias: bool = True
    sensor: SensorConfig = SensorConfig()
    seed: int = Field(0, ge=0)
    plane: PlaneConfig = PlaneConfig()
    lights: LightConfig = LightConfig()

    @model_validator(mode="after")
    def _instances_fit_a_mask(self) -> RenderConfig:
        if self.objects + self.distractors > 19:
            raise ValueError(f"objects + distractors = {self.objects + self.distractors}: NOCS "
                             "masks hold fewer than 20 instances per frame")
        if self.min_objects > self.objects + self.distractors:
            raise ValueError(f"min_objects = {self.min_objects} exceeds the {self.objects} "
                             f"objects and {self.distractors} distractors of a scene")
        if not self.models:
            raise ValueError("models: give at least one folder")
        if not self.backgrounds:
            raise ValueError("backgrounds: give at least one folder")
        return self

    def fingerprint(self) -> dict:
        """The options that change the frames (what the resume check compares)."""
        return self.model_dump(mode="json", exclude={"frames", "contact_sheet"})

    def layout_warnings(self) -> list[str]:
        """What in these options the released NOCS/SPD/SGPA loaders would read wrongly."""
        if self.frames_per_scene != CAMERA_FRAMES_PER_SCENE:
            return [f"frames_per_scene = {self.frames_per_scene}: the released CAMERA loaders "
                    f"read exactly {CAMERA_FRAMES_PER_SCENE} frames per scene folder; `kgdata "
                    "export nocs` re-packs the frames, but the render folder itself is not "
                    "CAMERA's layout"]
        return []


class PriorConfig(StageConfig):
    """Options of ``kgdata prior`` (see :class:`kgdata.prior.kgm.KnowledgeGuidedModel`).

    Attributes
    ----------
    points
        Np, points of the categorical model and rows of the DPM.
    oversample
        k: each instance contributes ``points * k`` surface points to the model.
    dimensionless
        Align per-axis unit-box shapes (KGNet's dimensionless normalisation).
    gpa_iterations, icp_iterations, kmeans_iterations
        Rounds of align -> mean of correspondences; ICP refits; Lloyd iterations.
    trim
        Share of pooled points farthest from the mean shape left out of the clustering.
    categories
        Build only these categories (default: every category folder).
    reference
        A ``mean_points_emb.npy`` (SPD order) to compare against in reports and figures.
    seed
        Seed of the stage (medoid candidates of large categories, emptied clusters).
    """

    points: int = Field(1024, ge=16, le=100_000)
    oversample: int = Field(2, ge=1, le=16)
    dimensionless: bool = True
    gpa_iterations: int = Field(3, ge=1, le=20)
    icp_iterations: int = Field(30, ge=0, le=500)
    kmeans_iterations: int = Field(30, ge=1, le=1000)
    trim: float = Field(0.05, ge=0.0, lt=0.5)
    categories: tuple[str, ...] | None = None
    reference: str | None = None
    seed: int = Field(0, ge=0)

    def estimator_params(self) -> dict:
        """Keyword arguments of :class:`~kgdata.prior.kgm.KnowledgeGuidedModel`."""
        return self.model_dump(include={"points", "oversample", "dimensionless",
                                        "gpa_iterations", "icp_iterations",
                                        "kmeans_iterations", "trim"})


# --- grasp stages -------------------------------------------------------------------------
class GraspObjectsConfig(StageConfig):
    """Options of ``kgdata grasp objects`` (GraspNet-style object labels).

    Attributes
    ----------
    gripper
        Preset name (``graspnet``) or gripper TOML file (see :mod:`kgdata.grasp.gripper`).
    views, angles, depths
        The candidate grid: approach views on a Fibonacci sphere, in-plane angles k*pi/angles,
        ascending depths (m) the fingertips pass beyond the grasp point (GraspNet: 300, 12,
        0.01-0.04).
    voxel_size
        Grasp points: metric surface samples thinned to one per voxel of this size (m).
    collision_spacing
        Spacing (m) of the surface points tested against the gripper's boxes.
    collision_clearance
        The solid boxes are grown by this (m): with the 4 mm default spacing and 1 mm, 99.8 %
        of label-good grasps on real meshes hold no object point of a 2 mm sampling in the
        fingers or palm (97.7 % without it).
    width_margin
        Clearance (m) added on each side of the farther contact to make the opening.
    block_points
        Grasp points per work unit (bounds memory; units run in parallel).
    seed
        Seed of the surface sampling.
    """

    gripper: str = "graspnet"
    views: int = Field(300, ge=1, le=100_000)
    angles: int = Field(12, ge=1, le=720)
    depths: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04)
    voxel_size: float = Field(0.005, gt=0.0, le=1.0)
    collision_spacing: float = Field(0.004, gt=0.0005, le=0.1)
    collision_clearance: float = Field(0.001, ge=0.0, le=0.01)
    width_margin: float = Field(0.005, gt=0.0, le=0.1)
    block_points: int = Field(64, ge=1, le=100_000)
    seed: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _grid(self) -> GraspObjectsConfig:
        depths = list(self.depths)
        if not depths or any(d <= 0 for d in depths) or depths != sorted(set(depths)):
            raise ValueError(f"depths {depths}: give distinct positive depths in ascending order")
        return self

    def fingerprint(self) -> dict:
        """The options that change the labels (what the resume check compares)."""
        return self.model_dump(mode="json", exclude={"block_points", "gripper"})


class GraspScenesConfig(StageConfig):
    """Options of ``kgdata grasp scenes`` (scene collision labels and graspness).

    Attributes
    ----------
    mu_max
        A candidate counts for graspness when 0 < mu <= mu_max and it is collision-free.
    gripper
        Preset name or TOML file; default: the gripper the object labels were made with.
    figure
        Write ``<frame>_graspness.png`` (heat map over the colour image).
    graspable_threshold
        A point is graspable when its per-frame normalised graspness exceeds this (GSNet's
        graspness threshold: 0.1).
    collision
        ``"fast"``: distance-field certificates, then exact triangle tests of what they leave
        open (FCL for mesh grippers); the same flags as ``"exact"``: FCL for every pair (the
        reference).
    collision_scope
        ``"all"``: every candidate; ``"observed"``: only those of label points that some
        observed point takes its graspness from (observed graspness unchanged; the other
        candidates stay flagged in the collision grids and their ``label_graspness`` is NaN).
    chunk_candidates
        Candidates tested at a time (bounds memory).
    cache_models
        Models whose candidate tables and distance fields a worker keeps in memory.
    """

    mu_max: float = Field(0.8, gt=0.0, le=1.0)
    graspable_threshold: float = Field(0.1, ge=0.0, lt=1.0)
    gripper: str | None = None
    figure: bool = True
    collision: Literal["fast", "exact"] = "fast"
    collision_scope: Literal["all", "observed"] = "all"
    chunk_candidates: int = Field(200_000, ge=1, le=100_000_000)
    cache_models: int = Field(16, ge=1, le=10_000)


class VerifyConfig(StageConfig):
    """Tolerances of ``kgdata verify`` (and the ``verify`` stage of a recipe).

    Attributes
    ----------
    min_pixels
        Check the pose of instances with at least this many pixels.
    max_rotation
        Rotation tolerance (deg).
    max_translation
        Translation tolerance (cm).
    max_scale
        Relative scale tolerance.
    min_iou
        Smallest 3D IoU.
    intrinsics
        camera or real: the NOCS intrinsics for scenes without scene_camera.json.
    """

    min_pixels: int = Field(500, ge=0)
    max_rotation: float = Field(2.0, gt=0.0)
    max_translation: float = Field(1.0, gt=0.0)
    max_scale: float = Field(0.02, gt=0.0)
    min_iou: float = Field(0.9, ge=0.0, le=1.0)
    intrinsics: Literal["camera", "real"] | None = None


# --- shard stage --------------------------------------------------------------------------
class ShardConfig(StageConfig):
    """Options of ``kgdata shard`` (per-instance training samples in HDF5 shards).

    Attributes
    ----------
    per_shard
        Samples per shard file (the last shard of a split holds the rest).
    crop
        Side (px) of the square colour crop each sample stores (SPD/SGPA ``img_size``: 192).
    points
        Observed points per sample (SPD ``n_pts``: 1024): more valid pixels are subsampled
        without replacement, fewer are repeated in order (``numpy.pad`` ``wrap``).
    model_points
        Points of the instance's model per sample (farthest point subset of ``points.npy``).
    min_points
        Fewest valid pixels (instance mask and depth > 0) inside the crop window of a sample;
        instances with fewer are left out (SPD's evaluation skips fewer than 32).
    window_step, max_window
        The crop window is the mask bbox's longer side rounded up to the next multiple of
        ``window_step`` and at most ``max_window`` px (SPD's ``get_bbox``: 40 and 440 at 640x480).
    val_fraction
        Share of scenes in the validation split, decided per scene from (seed, scene name),
        so adding scenes never moves existing ones between splits.
    compression
        HDF5 filter of the per-sample arrays: ``gzip`` (deflate level 1 with shuffle; the
        default), ``lzf`` (faster to read, but h5py's LZF leaves its hash table uninitialised,
        so the compressed bytes vary between processes: shards are then not byte-identical
        across runs), or ``none``.
    seed
        Recipe seed: each sample's point subset comes from (seed, "shard", sample key).
    """

    per_shard: int = Field(1000, ge=1, le=1_000_000)
    crop: int = Field(192, ge=8, le=2048)
    points: int = Field(1024, ge=1, le=1_000_000)
    model_points: int = Field(1024, ge=1, le=1_000_000)
    min_points: int = Field(32, ge=1)
    window_step: int = Field(40, ge=1, le=1024)
    max_window: int = Field(440, ge=8, le=16384)
    val_fraction: float = Field(0.1, ge=0.0, le=1.0)
    compression: Literal["gzip", "lzf", "none"] = "gzip"
    seed: int = Field(0, ge=0)

    def fingerprint(self) -> dict:
        """The options that change the shards (what the resume check compares)."""
        return self.model_dump(mode="json")


# --- exports ---------------------------------------------------------------------------
class NocsExportConfig(StageConfig):
    """Options of ``kgdata export nocs``.

    Attributes
    ----------
    repack
        Re-pack frames into folders of exactly 10; without it every source scene must hold
        exactly 10 frames.
    remainder
        A split whose frame count is not a multiple of 10: ``error`` (default) or ``drop`` the
        last frames (listed in ``export.json``).
    val_fraction, seed
        The scene split (default: the run's shard options, else 0.1 and 0).
    link
        ``hardlink`` frame files where the file system allows (else copy), or ``copy``.
    synsets
        Synset ids of categories outside the six NOCS ones (``{category: synset}``).
    force
        Replace an existing output folder (once the new export is complete).
    """

    repack: bool = True
    remainder: Literal["error", "drop"] = "error"
    val_fraction: float | None = Field(None, ge=0.0, le=1.0)
    seed: int | None = Field(None, ge=0)
    link: Literal["hardlink", "copy"] = "hardlink"
    synsets: dict[str, str] = {}
    force: bool = False


class GraspNetExportConfig(StageConfig):
    """Options of ``kgdata export graspnet``.

    Attributes
    ----------
    camera
        GraspNet camera folder name the frames go to.
    link
        ``hardlink`` colour, depth and label files where the file system allows, or ``copy``.
    unlabelled
        An instance without grasp labels: ``error`` (default), or ``background`` (left out of
        the scene: label 0, no pose).
    annotations
        Annotations per scene: the frame as annotation 0000, linked again as 0001.. (256, the
        default, is what graspnetAPI's ``GraspNet`` and ``GraspNetEval`` read per scene; the
        same frame each time).
    any_grid
        Export labels of a grid other than GraspNet's 300 views x 12 angles x 4 depths (for
        kgdata's own readers: graspnetAPI's ``loadGrasp`` and evaluation cannot decode them);
        refused by default.
    scale_tolerance
        Largest relative difference between an instance's rendered scale and the metric size
        its labels were made at.
    force
        Replace an existing output folder (once the new export is complete).
    """

    camera: Literal["realsense", "kinect"] = "realsense"
    link: Literal["hardlink", "copy"] = "hardlink"
    unlabelled: Literal["error", "background"] = "error"
    scale_tolerance: float = Field(0.005, gt=0.0, le=0.5)
    annotations: int = Field(256, ge=1, le=256)
    any_grid: bool = False
    force: bool = False
