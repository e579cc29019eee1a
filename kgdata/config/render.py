"""``kgdata render``'s options, with its tables (``[render.plane]``, ``[render.lights]``,
``[render.sensor]``)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from kgdata.config.validation import StageConfig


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

    Exposure, ``tone = "shoulder"``: with ``match_background`` the drawn table albedo is
    raised where needed so that a surface of albedo ``white_albedo`` (linear) lit as the table
    comes out no brighter than the frame's brightest real surfaces
    (:func:`kgdata.render.background.white_level`), and highlights roll off above ``knee``
    times that level towards the display's white (:func:`kgdata.render.shading.tone_curve`);
    ``clip``: neither, colours clip at 1 (before issue 23). ``contact``: strength (0 = off,
    1 = the modelled occlusion) of the ambient occlusion between each object and the table
    (:mod:`kgdata.render.contact`).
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
    white_albedo: float = Field(0.8, gt=0.0, le=1.0)
    tone: Literal["shoulder", "clip"] = "shoulder"
    knee: float = Field(0.8, gt=0.0, lt=1.0)
    contact: float = Field(0.35, ge=0.0, le=1.0)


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
        Folders of normalised models (``<category>/<instance>/meta.json``, written by
        ``kgdata normalize``).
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
        ``auto``: the model's own appearance where it is known, procedural materials (per
        category, drawn per instance) where it has none or where it is unknown (a texture the
        model's files name but lack, a default white or grey colour, one vertex colour: the
        ``kind`` normalize records in ``meta.json``); ``source``: the model's own appearance
        even where it is unknown, procedural only where it has none; ``procedural``:
        procedural for every model; ``flat``: one random albedo per instance.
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
    textures: Literal["auto", "source", "procedural", "flat"] = "auto"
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
