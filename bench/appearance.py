"""How far rendered objects are from real ones: a real-vs-rendered discriminator.

Real crops: objects standing on the table in the real tabletop frames of the shared data
(background points 1-30 cm above the RANSAC table plane, connected components of >= 400 px
inside the table's image region). Rendered crops, two sets, composited on the same
backgrounds, one crop per visible instance (>= 400 px):

    samples    kgdata's committed samples (procedural category meshes with their procedural
               materials baked into textures, vertex colours or MTL colours)
    scanned    the shared data's real textured meshes (GSO, YCB, HOPE scans and textured CAD
               models whose texture files are there), what users render, less the two that
               stand physically in the real frames (MANIFEST: the turquoise bowl, the YCB
               tomato soup can), so no real crop shows an object that is rendered

Both: the bounding box grown by 15 %, at native resolution. Features a practitioner would
try first: HSV colour histograms, gradient-magnitude and orientation histograms, uniform
rotation-invariant local binary patterns. Classifier: standardised 5-fold cross-validated
logistic regression (scikit-learn) on as many rendered crops as real ones, drawn anew for each
of ``REPEATS`` shuffles of the folds (equal classes: the score must not grow with the number
of crops a render gives); the score is the balanced accuracy (50 % = indistinguishable), mean
± standard deviation over the shuffles;
for the full appearance also per feature group alone (colour, gradient magnitude,
orientation, LBP). Each step is rendered with ``--seeds`` render seeds (other placements,
materials and lights; the real crops stay the same): the score printed is the mean over the
seeds ± their spread, which is the figure to compare changes by (from one seed to the next the
score moves by 1-3 points, more than over fold shuffles). Printed per set for each appearance
step, each including the ones before:

    flat       one random albedo per object (before issue 10), hard edges, no shadows
    textured   the models' textures / procedural materials
    lighting   + light levels and colour matched to the background's table
    shadows    + sun shadows on the table and on each other
    full       + anti-aliased silhouettes and the background camera's look

For the full appearance the object pixels' statistics are printed beside the real objects'
(HSV saturation and value, the shares of near-clipped (V >= 240) and near-black (V < 32)
pixels, luminance percentiles), to show what the classifier can and cannot lean on.

    KGDATA_TEST_DATA=../shared/data .venv/bin/python bench/appearance.py [--frames 24]
        [--seeds 3] [--figure crops.png]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.linear_model import LogisticRegression  # noqa: E402
from sklearn.model_selection import StratifiedKFold, cross_val_predict  # noqa: E402
from sklearn.pipeline import make_pipeline  # noqa: E402
from sklearn.preprocessing import StandardScaler  # noqa: E402

from kgdata.batch.executors import LocalExecutor  # noqa: E402
from kgdata.color import LUMA  # noqa: E402
from kgdata.config import (  # noqa: E402
    LightConfig,
    NormalizeConfig,
    PlaneConfig,
    RenderConfig,
    SensorConfig,  # noqa: E402
)
from kgdata.normalize.stage import run_normalize  # noqa: E402
from kgdata.render.background import (  # noqa: E402
    find_backgrounds,
    find_plane,
    load_background,
    support_region,
)
from kgdata.render.camera import backproject  # noqa: E402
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


def real_crops() -> tuple[list[np.ndarray], np.ndarray]:
    """Crops of the real objects standing on the tables, and their (N, 3) uint8 object
    pixels."""
    crops, pixels = [], []
    for folder in TABLETOPS:
        for source in find_backgrounds(DATA / "rgbd" / folder):
            background = load_background(source, 640, 480)
            plane = find_plane(background, PlaneConfig(), np.random.default_rng(0))
            support = support_region(background, plane, PlaneConfig())
            height = plane.signed_distance(backproject(background.depth, background.intrinsics))
            above = (background.depth > 0) & (height > 0.01) & (height < 0.3)
            hull = cv2.convexHull(np.argwhere(support.mask)[:, ::-1].astype(np.int32))
            region = np.zeros(above.shape, np.uint8)
            cv2.fillConvexPoly(region, hull, 1)
            above &= region.astype(bool)
            above = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_OPEN,
                                     np.ones((5, 5), np.uint8))
            count, labels, stats, _ = cv2.connectedComponentsWithStats(above)
            for label in range(1, count):
                if stats[label, cv2.CC_STAT_AREA] >= MIN_PX:
                    crops.append(crop(background.color, labels == label))
                    pixels.append(background.color[labels == label])
    return crops, np.concatenate(pixels)


def rendered_crops(out: Path) -> tuple[list[np.ndarray], np.ndarray]:
    """Crops of the visible instances of a rendered dataset, and their (N, 3) uint8 object
    pixels."""
    crops, pixels = [], []
    for meta in sorted(out.glob("*/*_meta.txt")):
        prefix = str(meta)[: -len("_meta.txt")]
        color = cv2.imread(prefix + "_color.png")[:, :, ::-1]
        mask = cv2.imread(prefix + "_mask.png")[:, :, 2]
        for inst in np.unique(mask):
            if inst != 255 and (mask == inst).sum() >= MIN_PX:
                crops.append(crop(color, mask == inst))
                pixels.append(color[mask == inst])
    return crops, np.concatenate(pixels)


def pixel_statistics(pixels: np.ndarray) -> str:
    """Saturation, value, clipped and black shares and luminance percentiles of (N, 3) uint8
    RGB pixels, as one line."""
    hsv = cv2.cvtColor(pixels.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)
    value = hsv[:, 2].astype(np.float64)
    luminance = pixels.astype(np.float64) @ LUMA
    p5, p50, p95 = np.percentile(luminance, [5, 50, 95])
    return (f"S {hsv[:, 1].mean():5.1f}  V {value.mean():5.1f}  V>=240 "
            f"{100 * (value >= 240).mean():4.1f} %  V<32 {100 * (value < 32).mean():4.1f} %  "
            f"luminance p5/50/95 {p5:3.0f} / {p50:3.0f} / {p95:3.0f}")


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


STEPS = {
    "flat": dict(textures="flat", shadows=False, antialias=False,
                 lights=LightConfig(match_background=False), sensor=SensorConfig(enabled=False)),
    "textured": dict(textures="source", shadows=False, antialias=False,
                     lights=LightConfig(match_background=False),
                     sensor=SensorConfig(enabled=False)),
    "lighting": dict(textures="source", shadows=False, antialias=False,
                     sensor=SensorConfig(enabled=False)),
    "shadows": dict(textures="source", shadows=True, antialias=False,
                    sensor=SensorConfig(enabled=False)),
    "full": dict(textures="source", shadows=True, antialias=True),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--seeds", type=int, default=3, help="render seeds per step")
    parser.add_argument("--figure", type=Path, default=None,
                        help="write real (top) and rendered (samples, scanned: full "
                             "appearance, first seed) crops")
    args = parser.parse_args()
    if not (DATA / "rgbd").is_dir():
        raise SystemExit(f"shared data not found at {DATA} (set KGDATA_TEST_DATA)")
    real, real_pixels = real_crops()
    x_real = feature_matrix(real)
    print(f"real crops: {len(real)} from {', '.join(TABLETOPS)}")
    print(f"real     objects' pixels: {pixel_statistics(real_pixels)}")
    seeds = range(5, 5 + args.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sets = {"samples": REPO / "samples" / "meshes",
                "scanned": scanned_models(tmp / "scanned_raw")}
        backgrounds = [DATA / "rgbd" / t for t in TABLETOPS]
        fakes = {}
        for name, meshes in sets.items():
            run_normalize(NormalizeConfig(), meshes, tmp / name / "models", LocalExecutor(2),
                          figure=False)
            results, x_fake = {}, {}
            for step, options in STEPS.items():
                start, scores, count = time.perf_counter(), [], 0
                for seed in seeds:
                    config = RenderConfig(models=[tmp / name / "models"],
                                          backgrounds=backgrounds, frames=args.frames,
                                          frames_per_scene=2, objects=4, min_visible_px=MIN_PX,
                                          placement_tries=400, seed=seed, contact_sheet=False,
                                          **options)
                    out = tmp / name / step / str(seed)
                    run_render(config, out, LocalExecutor(2))
                    fakes[name, step, seed] = rendered_crops(out)
                    count += len(fakes[name, step, seed][0])
                    x_fake[step, seed] = feature_matrix(fakes[name, step, seed][0])
                    scores.append(discriminate(x_real, x_fake[step, seed]))
                    shutil.rmtree(out)
                means = np.array([m for m, _ in scores])
                results[step] = float(means.mean())
                print(f"{name:8s} {step:9s}: {count:4d} rendered crops over {len(seeds)} "
                      f"seeds, balanced accuracy {100 * means.mean():5.1f} ± "
                      f"{100 * means.std():.1f} % (seeds: "
                      f"{', '.join(f'{100 * m:.1f}' for m in means)}; fold shuffles ± "
                      f"{100 * np.mean([s for _, s in scores]):.1f})  "
                      f"({time.perf_counter() - start:.0f} s)")
            full = [x_fake["full", seed] for seed in seeds]
            groups = ", ".join(
                f"{group} {100 * np.mean([discriminate(x_real, f, c)[0] for f in full]):.1f}"
                for group, c in GROUPS.items())
            pixels = np.concatenate([fakes[name, "full", seed][1] for seed in seeds])
            steps = list(results)
            lower = all(results[b] < results[a] for a, b in zip(steps, steps[1:], strict=False))
            print(f"{name:8s} full appearance by feature group alone: {groups} %")
            print(f"{name:8s} objects' pixels, full appearance: {pixel_statistics(pixels)}")
            print(f"{name:8s} each step lower than the one before: {lower}; full appearance "
                  f"{100 * results['full']:.1f} % (goal <= 70 %)")
        if args.figure is not None:
            rows = [real] + [fakes[name, "full", seeds[0]][0] for name in sets]
            count = min(12, *(len(r) for r in rows))
            image = np.vstack([np.hstack([thumbnail(c) for c in crops[:count]])
                               for crops in rows])
            cv2.imwrite(str(args.figure), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            print(f"figure: {args.figure} (rows: real, samples full, scanned full)")


if __name__ == "__main__":
    main()
