"""The render tests' inputs and readers: sample models rendered once per session (a plugin of
tests/conftest.py), a frame read back with the NOCS loaders' semantics, the similarity fit of a
NOCS map to depth, and a flat-lit render of one model."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import LightConfig, RenderConfig, SensorConfig
from kgdata.render.stage import run_render
from tests.conftest import TABLE, link_sample_meshes, normalized_models

FLAT = LightConfig(ambient=(1.0, 1.0), sun=(0.0, 0.0), point=(0.0, 0.0), point_lights=0, tint=0.0,
                   match_background=False, contact=0.0)
QUIET = SensorConfig(enabled=False)


def flat_render(models: Path, out: Path, **options) -> dict:
    config = RenderConfig(models=[models], backgrounds=[TABLE], frames=2, frames_per_scene=2,
                          objects=1, min_visible_px=300, seed=3, lights=FLAT, shadows=False,
                          sensor=QUIET, categories=["can"], **options)
    return run_render(config, out, LocalExecutor(1))


#: One instance per category (two mugs, for the handle), the raw sample meshes.
SUBSET = ("bottle/bottle_001", "bowl/bowl_000", "camera/camera_000", "can/can_001",
          "laptop/laptop_000", "mug/mug_000", "mug/mug_001")


@pytest.fixture(scope="session")
def raw_models(tmp_path_factory) -> Path:
    return link_sample_meshes(tmp_path_factory.mktemp("raw") / "meshes", SUBSET)


def make_config(models: Path, **options) -> RenderConfig:
    settings = {"models": [models], "backgrounds": [TABLE], "frames": 4, "frames_per_scene": 4,
                "objects": 4, "min_visible_px": 300, "seed": 7}
    return RenderConfig(**{**settings, **options})


@pytest.fixture(scope="session")
def sample_models(raw_models, tmp_path_factory) -> Path:
    """:data:`SUBSET` normalised."""
    return normalized_models(raw_models, tmp_path_factory.mktemp("normalized"), seed=7)


@pytest.fixture(scope="session")
def rendered(raw_models, tmp_path_factory) -> tuple[Path, RenderConfig, dict]:
    out = tmp_path_factory.mktemp("scenes")
    config = make_config(normalized_models(raw_models, out, seed=7))
    report = run_render(config, out, LocalExecutor(1))
    return out, config, report


# --- a loader written from the documented semantics (NOCS / SPD) ---------------------------

def load_frame(prefix: Path) -> dict:
    """Read one frame the way the NOCS and SPD loaders do."""
    color = cv2.imread(f"{prefix}_color.png")[:, :, :3][:, :, ::-1]
    depth = cv2.imread(f"{prefix}_depth.png", -1)
    if depth.ndim == 3:
        depth = np.uint16(depth[:, :, 1] * 256) + np.uint16(depth[:, :, 2])
    mask = cv2.imread(f"{prefix}_mask.png")[:, :, 2]
    coord = cv2.imread(f"{prefix}_coord.png")[:, :, (2, 1, 0)].astype(np.float32) / 255.0
    coord[:, :, 2] = 1.0 - coord[:, :, 2]
    meta = [line.strip().split(" ") for line in open(f"{prefix}_meta.txt")]
    label = json.loads(Path(f"{prefix}_label.json").read_text())
    return {"color": color, "depth": depth, "mask": mask, "coord": coord - 0.5, "meta": meta,
            "label": label, "composed": cv2.imread(f"{prefix}_composed.png", -1)}


def similarity(source: np.ndarray, target: np.ndarray):
    """Umeyama: target ≈ s R source + t."""
    ms, mt = source.mean(0), target.mean(0)
    u, d, vt = np.linalg.svd((target - mt).T @ (source - ms) / len(source))
    e = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt))])
    r = u @ e @ vt
    s = np.trace(np.diag(d) @ e) / ((source - ms) ** 2).sum(1).mean()
    return s, r, mt - s * r @ ms


def frames_of(out: Path) -> list[Path]:
    return sorted(p.with_name(p.name[:-len("_meta.txt")]) for p in out.glob("*/*_meta.txt"))
