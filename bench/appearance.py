"""How far rendered objects are from real ones: a real-vs-rendered discriminator, judged on
the labelled reference and anchored by NOCS's own CAMERA25 renders.

Real crops: the NOCS-category objects (bottle, bowl, camera, can, laptop, mug) of the labelled
tabletop frames (``rgbd/uoc_tabletop_demo/objects/objects.json`` and its label images) and the
REAL275 instances of ``nocs_released/Real`` (their masks). Anchor: the labelled instances of
NOCS's CAMERA25 frames in ``nocs_released/CAMERA``, scored by the same classifier against the
same real crops in the same run (what the field trains on today). Floors, scored by the same
classifier in the same run: how far real objects are from the reference, the tabletop objects
against the REAL275 instances (the same categories seen by another camera) and the tabletop
frames' other labelled objects (cups, clusters, others, in the same frames) against the whole
reference; a rendered set that scores near them is as far from the reference as real objects
are. Rendered crops, two sets,
composited on the shared tabletop backgrounds, one crop per visible instance (>= 400 px):

    samples    kgdata's committed samples (procedural category meshes with their procedural
               materials baked into textures, vertex colours or MTL colours)
    scanned    the shared data's real textured meshes (GSO, YCB, HOPE scans and textured CAD
               models whose texture files are there), what users render, less the two that
               stand physically in the real frames (MANIFEST: the turquoise bowl, the YCB
               tomato soup can), so no real crop shows an object that is rendered

Crops: the bounding box grown by 15 %, at native resolution. Features a practitioner would
try first: HSV colour histograms, gradient-magnitude and orientation histograms, uniform
rotation-invariant local binary patterns. Classifier: standardised 5-fold cross-validated
logistic regression (scikit-learn) on as many rendered crops as real ones, drawn anew for each
of ``REPEATS`` shuffles of the folds (equal classes); the score is the balanced accuracy (50 %
= indistinguishable). Each step is rendered with ``--seeds`` render seeds: the score printed
is the mean over the seeds ± their spread. Steps, each including the ones before:

    flat       one random albedo per object, hard edges, no shadows, colours clipped
    textured   the models' appearance (procedural materials where it is unknown or missing)
    lighting   + light levels and colour matched to the background's table
    shadows    + sun shadows on the table and on each other
    look       + anti-aliased silhouettes and the background camera's look (before issue 23)
    exposure   + the frame's white level and the highlight shoulder instead of a clip
    full       + ambient occlusion between the objects and the table

Beside each score, of the object pixels and regions, for the real objects, CAMERA25 and every
step: the flat-clipped share (pixels whose 5x5 block is clipped, every channel >= 250), the
contact band (median linear luminance of the table 1-6 px outside the object over that
14-24 px outside; below 1: the table darkens at the object) and the luminance spread inside
(p90 - p10 of the object's luminance, 8-bit levels).

    KGDATA_TEST_DATA=../shared/data .venv/bin/python bench/appearance.py [--frames 24]
        [--seeds 3] [--steps flat ... full] [--figure crops.png]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.linear_model import LogisticRegression  # noqa: E402
from sklearn.model_selection import StratifiedKFold, cross_val_predict  # noqa: E402
from sklearn.pipeline import make_pipeline  # noqa: E402
from sklearn.preprocessing import StandardScaler  # noqa: E402

from kgdata.batch.executors import LocalExecutor  # noqa: E402
from kgdata.color import LUMA, to_linear  # noqa: E402
from kgdata.config import (  # noqa: E402
    LightConfig,
    NormalizeConfig,
    RenderConfig,
    SensorConfig,  # noqa: E402
)
from kgdata.normalize.stage import run_normalize  # noqa: E402
from kgdata.render.stage import run_render  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("KGDATA_TEST_DATA", REPO.parent / "shared" / "data")).resolve()
TABLETOPS = ("uoc_tabletop_demo", "graspnet_baseline_example")
MIN_PX = 400
CROP = 64


def crop_box(mask: np.ndarray, grow: float = 0.15) -> tuple[int, int, int, int]:
    """(r0, r1, c0, c1) of the mask's bounding box grown by ``grow`` on each side."""
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    dr, dc = int((r1 - r0) * grow), int((c1 - c0) * grow)
    h, w = mask.shape
    return max(r0 - dr, 0), min(r1 + dr, h), max(c0 - dc, 0), min(c1 + dc, w)


def crop(color: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The object's grown bounding box at native resolution (resampling would change the
    gradient statistics of small crops: upsampled crops look smooth)."""
    r0, r1, c0, c1 = crop_box(mask)
    return np.ascontiguousarray(color[r0:r1, c0:c1])


def thumbnail(image: np.ndarray) -> np.ndarray:
    return cv2.resize(image, (CROP, CROP), interpolation=cv2.INTER_AREA)


#: The NOCS categories of the labelled reference (``objects.json`` also labels cups, clusters
#: and other objects, which are no NOCS category).
NOCS_CATEGORIES = ("bottle", "bowl", "camera", "can", "laptop", "mug")
#: Channel level from which a pixel counts as clipped, and the block a flat clipped pixel's
#: neighbourhood must fill (every pixel and channel clipped).
CLIPPED, BLOCK = 250, 5
#: The contact band just outside an object's footprint and the reference band beyond it (px
#: outside the mask), whose median luminances are compared.
BAND, FAR = (1, 6), (14, 24)


@dataclass
class Measures:
    """What is counted of a set of object regions: crops, object pixels (N, 3) uint8, flat
    clipped pixels, and per object the contact band's luminance ratio and the luminance
    spread inside."""

    crops: list = field(default_factory=list)
    pixels: list = field(default_factory=list)
    flat_clipped: int = 0
    bands: list = field(default_factory=list)
    spreads: list = field(default_factory=list)

    def add(self, color: np.ndarray, mask: np.ndarray, others: np.ndarray) -> None:
        """One object ``mask`` (H, W) bool of the RGB frame ``color``; ``others``: every
        object pixel of the frame (kept out of the bands)."""
        self.crops.append(crop(color, mask))
        self.pixels.append(color[mask])
        clipped = (color.min(axis=2) >= CLIPPED).astype(np.uint8)
        flat = cv2.erode(clipped, np.ones((BLOCK, BLOCK), np.uint8)).astype(bool)
        self.flat_clipped += int((flat & mask).sum())
        luminance = to_linear(color.astype(np.float32) / 255.0) @ LUMA
        self.spreads.append(float(np.subtract(*np.percentile(
            (color[mask].astype(np.float64) @ LUMA), [90, 10]))))
        rings = []
        for lo, hi in (BAND, FAR):
            ring = (cv2.dilate(mask.astype(np.uint8), np.ones((2 * hi + 1,) * 2, np.uint8))
                    & ~cv2.dilate(mask.astype(np.uint8), np.ones((2 * lo + 1,) * 2, np.uint8)
                                  ).astype(bool)).astype(bool) & ~others
            rings.append(float(np.median(luminance[ring])) if ring.sum() > 20 else np.nan)
        if np.isfinite(rings).all() and rings[1] > 0:
            self.bands.append(rings[0] / rings[1])

    def summary(self) -> str:
        pixels = np.concatenate(self.pixels)
        bands = np.array(self.bands)
        hsv = cv2.cvtColor(pixels.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)
        return (f"flat-clipped {100 * self.flat_clipped / len(pixels):5.2f} % of object px;  "
                f"S {hsv[:, 1].mean():5.1f} V {hsv[:, 2].mean():5.1f};  "
                f"contact band / beyond {np.median(bands):.3f} (p25-p75 "
                f"{np.percentile(bands, 25):.2f}-{np.percentile(bands, 75):.2f});  luminance "
                f"spread inside p90-p10 {np.median(self.spreads):5.1f} levels")


def tabletop_crops(nocs: bool) -> Measures:
    """The labelled objects of the tabletop frames (``objects/objects.json``): those of the NOCS
    categories (``nocs``) or the others (cups, clusters, other objects; >= ``MIN_PX``)."""
    out = Measures()
    folder = DATA / "rgbd" / "uoc_tabletop_demo"
    labels = json.loads((folder / "objects" / "objects.json").read_text("utf-8"))["objects"]
    for frame in sorted({o["frame"] for o in labels}):
        color = cv2.imread(str(folder / frame))[:, :, ::-1]
        regions = [o for o in labels if o["frame"] == frame]
        label = cv2.imread(str(folder / "objects" / regions[0]["label_png"]),
                           cv2.IMREAD_UNCHANGED)
        for o in regions:
            mask = label == o["id"]
            if nocs == (o["category"] in NOCS_CATEGORIES) and (nocs or mask.sum() >= MIN_PX):
                out.add(color, mask, label > 0)
    return out


def real_crops() -> Measures:
    """The labelled reference: the NOCS-category objects of the tabletop frames
    (:func:`tabletop_crops`) and the REAL275 instances of ``nocs_released/Real`` (after
    them)."""
    out = tabletop_crops(nocs=True)
    for meta in sorted((DATA / "nocs_released" / "Real").glob("*/*/*_meta.txt")):
        prefix = str(meta)[: -len("_meta.txt")]
        color = cv2.imread(prefix + "_color.png")[:, :, ::-1]
        mask = cv2.imread(prefix + "_mask.png", cv2.IMREAD_UNCHANGED)
        for line in meta.read_text().splitlines():
            inst, cls = (int(v) for v in line.split()[:2])
            if cls > 0 and (mask == inst).sum() >= MIN_PX:
                out.add(color, mask == inst, mask != 255)
    return out


def camera_crops() -> Measures:
    """NOCS's own CAMERA25 frames (``nocs_released/CAMERA``): its labelled instances (not the
    distractors, class 0) of the frames whose colour image is there."""
    out = Measures()
    for meta in sorted((DATA / "nocs_released" / "CAMERA").glob("*/*/*_meta.txt")):
        prefix = str(meta)[: -len("_meta.txt")]
        if not Path(prefix + "_color.png").is_file():
            continue
        color = cv2.imread(prefix + "_color.png")[:, :, ::-1]
        mask = cv2.imread(prefix + "_mask.png", cv2.IMREAD_UNCHANGED)[:, :, 2]
        for line in meta.read_text().splitlines():
            inst, cls = (int(v) for v in line.split()[:2])
            if cls > 0 and (mask == inst).sum() >= MIN_PX:
                out.add(color, mask == inst, mask != 255)
    return out


def rendered_crops(out: Path) -> Measures:
    """The visible instances (>= ``MIN_PX``) of a rendered dataset."""
    measures = Measures()
    for meta in sorted(out.glob("*/*_meta.txt")):
        prefix = str(meta)[: -len("_meta.txt")]
        color = cv2.imread(prefix + "_color.png")[:, :, ::-1]
        mask = cv2.imread(prefix + "_mask.png")[:, :, 2]
        for inst in np.unique(mask):
            if inst != 255 and (mask == inst).sum() >= MIN_PX:
                measures.add(color, mask == inst, mask != 255)
    return measures


def lbp_histogram(grey: np.ndarray) -> np.ndarray:
    """10-bin histogram of uniform rotation-invariant 8-neighbour LBP codes (riu2)."""
    g = grey.astype(np.int16)
    centre = g[1:-1, 1:-1]
    ring = [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 1), (2, 0), (1, 0)]
    bits = np.stack([g[r:r + centre.shape[0], c:c + centre.shape[1]] >= centre for r, c in ring])
    transitions = (bits != np.roll(bits, 1, axis=0)).sum(axis=0)
    code = np.where(transitions <= 2, bits.sum(axis=0), 9)
    return np.bincount(code.ravel(), minlength=10) / code.size


#: Feature groups of :func:`features`: slices of its vector.
GROUPS = {"colour": slice(0, 96), "gradient": slice(96, 112), "orientation": slice(112, 124),
          "lbp": slice(124, 134)}
#: Shuffles of the cross-validation folds the accuracy is averaged over.
REPEATS = 5


def features(image: np.ndarray) -> np.ndarray:
    """Colour, gradient and texture histograms (each normalised) of an (H, W, 3) uint8 crop:
    (134,) in the order of ``GROUPS``."""
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    colour = [np.histogram(hsv[..., i], 16, (0, 180 if i == 0 else 256))[0] for i in range(3)]
    colour += [np.histogram(image[..., i], 16, (0, 256))[0] for i in range(3)]
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gx, gy = cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1)
    magnitude = np.hypot(gx, gy)
    angle = np.mod(np.arctan2(gy, gx), np.pi)
    gradient = np.histogram(np.log1p(magnitude), 16, (0, 8))[0]
    orientation = np.histogram(angle, 12, (0, np.pi), weights=magnitude)[0]
    orientation = orientation / max(orientation.sum(), 1e-6)
    parts = [np.concatenate(colour) / grey.size / 2, gradient / grey.size, orientation,
             lbp_histogram(grey.astype(np.uint8))]
    return np.concatenate(parts)


def feature_matrix(crops: list[np.ndarray]) -> np.ndarray:
    """(N, 134) :func:`features` of N crops."""
    return np.array([features(c) for c in crops])


def discriminate(x_real: np.ndarray, x_fake: np.ndarray,
                 columns: slice = slice(None)) -> tuple[float, float]:
    """Balanced 5-fold cross-validated accuracy of real-vs-rendered logistic regression on the
    feature ``columns`` of the :func:`feature_matrix` rows: mean and standard deviation over
    ``REPEATS`` shuffles of the folds.

    Each shuffle draws as many rendered crops as there are real ones (equal classes, as a
    two-sample classifier test is run): with more rendered crops than real ones the
    classifier learns the rendered class better and the score grows with the number of crops
    a render happens to give, not with how they look."""
    x_real, x_fake = x_real[:, columns], x_fake[:, columns]
    scores = []
    for seed in range(REPEATS):
        rng = np.random.default_rng(seed)
        drawn = x_fake[rng.choice(len(x_fake), min(len(x_real), len(x_fake)), replace=False)]
        x = np.vstack([x_real, drawn])
        y = np.array([1] * len(x_real) + [0] * len(drawn))
        model = make_pipeline(StandardScaler(), LogisticRegression(
            max_iter=5000, C=0.5, class_weight="balanced"))
        predicted = cross_val_predict(model, x, y, cv=StratifiedKFold(5, shuffle=True,
                                                                      random_state=seed))
        scores.append(np.mean([(predicted[y == c] == c).mean() for c in (0, 1)]))
    return float(np.mean(scores)), float(np.std(scores))


def scanned_models(out: Path) -> Path:
    """The shared data's textured meshes (their texture files present), less those standing
    in the real frames, linked as ``out/<category>/<instance>`` raw mesh folders."""
    catalog = json.loads((DATA / "catalog.json").read_text("utf-8"))
    for item in catalog["instances"]:
        textured = item["texture"].startswith(("yes", "embedded"))
        in_frames = "present" in item["remark"] or "also in" in item["remark"]
        if item["category"] == "other" or not textured or in_frames:
            continue
        folder = out / item["category"] / item["instance"]
        folder.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(DATA / "meshes" / item["category"] / item["instance"], folder)
    return out


#: Before issue 23: colours clipped at 1, no white level, no contact occlusion.
_CLIP = dict(tone="clip", contact=0.0)
STEPS = {
    "flat": dict(textures="flat", shadows=False, antialias=False,
                 lights=LightConfig(match_background=False, **_CLIP),
                 sensor=SensorConfig(enabled=False)),
    "textured": dict(shadows=False, antialias=False,
                     lights=LightConfig(match_background=False, **_CLIP),
                     sensor=SensorConfig(enabled=False)),
    "lighting": dict(shadows=False, antialias=False, lights=LightConfig(**_CLIP),
                     sensor=SensorConfig(enabled=False)),
    "shadows": dict(shadows=True, antialias=False, lights=LightConfig(**_CLIP),
                    sensor=SensorConfig(enabled=False)),
    "look": dict(shadows=True, antialias=True, lights=LightConfig(**_CLIP)),
    "exposure": dict(shadows=True, antialias=True, lights=LightConfig(contact=0.0)),
    "full": dict(shadows=True, antialias=True),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--seeds", type=int, default=3, help="render seeds per step")
    parser.add_argument("--steps", nargs="+", choices=list(STEPS), default=list(STEPS))
    parser.add_argument("--figure", type=Path, default=None,
                        help="write real (top), CAMERA25 and rendered (samples, scanned: full "
                             "appearance, first seed) crops")
    args = parser.parse_args()
    if not (DATA / "rgbd").is_dir():
        raise SystemExit(f"shared data not found at {DATA} (set KGDATA_TEST_DATA)")
    real, camera = real_crops(), camera_crops()
    x_real = feature_matrix(real.crops)
    anchor, anchor_folds = discriminate(x_real, feature_matrix(camera.crops))
    print(f"real crops: {len(real.crops)} (NOCS-category objects of uoc_tabletop_demo/objects "
          f"+ REAL275 instances of nocs_released/Real)")
    print(f"real      {real.summary()}")
    print(f"CAMERA25  {camera.summary()}")
    print(f"anchor: NOCS's CAMERA25 ({len(camera.crops)} crops), balanced accuracy "
          f"{100 * anchor:5.1f} ± {100 * anchor_folds:.1f} % (fold shuffles)")
    tabletop = len(tabletop_crops(nocs=True).crops)
    sources = discriminate(x_real[:tabletop], x_real[tabletop:])
    others = tabletop_crops(nocs=False)
    other_objects = discriminate(x_real, feature_matrix(others.crops))
    print(f"floors, real against real with the same classifier: the tabletop objects ({tabletop}) "
          f"against the REAL275 instances ({len(x_real) - tabletop}): {100 * sources[0]:5.1f} ± "
          f"{100 * sources[1]:.1f} %; the tabletop frames' other labelled objects "
          f"({len(others.crops)}: cups, clusters, others) against the reference: "
          f"{100 * other_objects[0]:5.1f} ± {100 * other_objects[1]:.1f} %")
    seeds = range(5, 5 + args.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sets = {"samples": REPO / "samples" / "meshes",
                "scanned": scanned_models(tmp / "scanned_raw")}
        backgrounds = [DATA / "rgbd" / t for t in TABLETOPS]
        fakes, table = {}, {}
        for name, meshes in sets.items():
            run_normalize(NormalizeConfig(), meshes, tmp / name / "models", LocalExecutor(2),
                          figure=False)
            for step in args.steps:
                start, scores = time.perf_counter(), []
                for seed in seeds:
                    config = RenderConfig(models=[tmp / name / "models"],
                                          backgrounds=backgrounds, frames=args.frames,
                                          frames_per_scene=2, objects=4, min_visible_px=MIN_PX,
                                          placement_tries=400, seed=seed, contact_sheet=False,
                                          **STEPS[step])
                    out = tmp / name / step / str(seed)
                    run_render(config, out, LocalExecutor(2))
                    fakes[name, step, seed] = rendered_crops(out)
                    scores.append(discriminate(x_real,
                                               feature_matrix(fakes[name, step, seed].crops)))
                    shutil.rmtree(out)
                means = np.array([m for m, _ in scores])
                table[name, step] = (means.mean(), means.std())
                merged = Measures()
                for seed in seeds:
                    part = fakes[name, step, seed]
                    merged.crops += part.crops
                    merged.pixels += part.pixels
                    merged.flat_clipped += part.flat_clipped
                    merged.bands += part.bands
                    merged.spreads += part.spreads
                print(f"{name:8s} {step:9s}: {len(merged.crops):4d} crops over {len(seeds)} "
                      f"seeds, balanced accuracy {100 * means.mean():5.1f} ± "
                      f"{100 * means.std():.1f} % (seeds: "
                      f"{', '.join(f'{100 * m:.1f}' for m in means)})  "
                      f"({time.perf_counter() - start:.0f} s)")
                print(f"{'':8s} {step:9s}  {merged.summary()}")
        print("\n| step | samples | scanned meshes | CAMERA25 (anchor) |\n|---|---|---|---|")
        for step in args.steps:
            cells = " | ".join(f"{100 * table[n, step][0]:.1f} ± {100 * table[n, step][1]:.1f}"
                               for n in sets)
            print(f"| {step} | {cells} | {100 * anchor:.1f} |")
        last = args.steps[-1]
        print(f"goal: both sets below CAMERA25 ({100 * anchor:.1f} %): "
              f"{all(table[n, last][0] < anchor for n in sets)}; samples <= 70 %: "
              f"{table['samples', last][0] <= 0.70} (real objects score {100 * sources[0]:.1f} "
              f"from another camera, {100 * other_objects[0]:.1f} of other categories)")
        if args.figure is not None:
            rows = [real.crops, camera.crops] + [fakes[n, last, seeds[0]].crops for n in sets]
            count = min(12, *(len(r) for r in rows))
            image = np.vstack([np.hstack([thumbnail(c) for c in crops[:count]])
                               for crops in rows])
            cv2.imwrite(str(args.figure), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            print(f"figure: {args.figure} (rows: real, CAMERA25, samples, scanned; {last})")


if __name__ == "__main__":
    main()
