"""Frame-level resume of the render stage: ``kgdata render`` killed with SIGKILL after the
third frame of a scene restarts at the first missing frame and gives an uninterrupted run's
bytes, without rendering the kept frames again."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import RenderConfig
from kgdata.io.nocs import FRAME_SUFFIXES, frame_path
from kgdata.render.scene import FRAME_RECORD, SCENE_RECORD
from kgdata.render.stage import run_render
from tests.conftest import TABLE, link_sample_meshes, normalized_models

BIN = Path(sys.executable).parent
FRAMES = 6
OPTIONS = {"frames": FRAMES, "frames_per_scene": FRAMES, "objects": 3, "min_visible_px": 300,
           "seed": 11}


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Path:
    """Normalised sample models outside both output folders (labels name them relative to the
    dataset root, so both runs write the same paths)."""
    root = tmp_path_factory.mktemp("resume")
    raw = link_sample_meshes(root / "meshes", ("bottle/bottle_001", "bowl/bowl_000",
                                               "can/can_001", "mug/mug_000"))
    return normalized_models(raw, root / "prep", seed=OPTIONS["seed"])


def complete_frames(scene: Path) -> list[str]:
    try:
        return sorted(json.loads((scene / FRAME_RECORD).read_text())["frames"])
    except (OSError, ValueError, KeyError):
        return []


def without_timings(path: Path) -> dict:
    record = json.loads(path.read_text())
    record.pop("timings")
    return record


def test_a_scene_killed_after_its_third_frame_resumes_there_to_the_same_bytes(models, tmp_path):
    reference = tmp_path / "reference"
    run_render(RenderConfig(models=[models], backgrounds=[TABLE], **OPTIONS), reference,
               LocalExecutor(1))
    out = tmp_path / "killed"
    command = [str(BIN / "kgdata"), "render", "--out", str(out), "--models", str(models),
               "--backgrounds", str(TABLE), "--workers", "1",
               *[f"--{k.replace('_', '-')}={v}" for k, v in OPTIONS.items()]]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               start_new_session=True)
    scene = out / "00000"
    deadline = time.monotonic() + 300
    while process.poll() is None and time.monotonic() < deadline:
        if len(complete_frames(scene)) >= 3:
            os.killpg(process.pid, signal.SIGKILL)
            break
        time.sleep(0.005)
    output, _ = process.communicate()
    assert process.returncode == -signal.SIGKILL, output.decode()[-2000:]
    kept = complete_frames(scene)
    assert 3 <= len(kept) < FRAMES and not (scene / SCENE_RECORD).exists()
    first_missing = len(kept)
    # a frame the kill cut short: one of its files is there, the others are not
    frame_path(scene, first_missing, "color").write_bytes(b"cut short")
    frame_path(scene, first_missing, "label").unlink(missing_ok=True)
    stamps = {p.name: p.stat().st_mtime_ns for f in range(first_missing)
              for p in (frame_path(scene, f, s) for s in FRAME_SUFFIXES)}

    report = run_render(RenderConfig(models=[models], backgrounds=[TABLE], **OPTIONS), out,
                        LocalExecutor(1))

    assert report["counts"]["done"] == 1 and report["frames_written"] == FRAMES
    assert report["frames_resumed"] == {"00000": kept}
    assert {p.name: p.stat().st_mtime_ns for p in scene.iterdir() if p.name in stamps} == stamps
    names = sorted(p.name for p in (reference / "00000").iterdir())
    assert sorted(p.name for p in scene.iterdir()) == names  # the frame record is gone
    assert len(names) == FRAMES * len(FRAME_SUFFIXES) + 3  # camera, contact sheet, record
    for name in names:
        if name == SCENE_RECORD:
            assert without_timings(scene / name) == without_timings(reference / "00000" / name)
        else:
            assert (scene / name).read_bytes() == (reference / "00000" / name).read_bytes(), name


def test_a_frame_missing_a_file_or_recorded_under_other_settings_is_rendered_again(
        models, tmp_path):
    config = RenderConfig(models=[models], backgrounds=[TABLE],
                          **{**OPTIONS, "frames": 2, "frames_per_scene": 2})
    run_render(config, tmp_path, LocalExecutor(1))
    scene = tmp_path / "00000"
    reference = {p.name: p.read_bytes() for p in scene.iterdir() if p.name != SCENE_RECORD}
    outcomes = {f"{f:04d}": {"warnings": [], "instances": len(json.loads(
        frame_path(scene, f, "label").read_text())["instances"])} for f in range(2)}
    input_hash = json.loads((scene / SCENE_RECORD).read_text())["input_hash"]
    for recorded, damaged, resumed in ((input_hash, "mask", ["0000"]),
                                       ("other settings", None, None)):
        # as a kill after the last frame, before the scene record, leaves the scene
        (scene / SCENE_RECORD).unlink()
        (scene / FRAME_RECORD).write_text(json.dumps({"input_hash": recorded,
                                                      "frames": outcomes}))
        if damaged:
            frame_path(scene, 1, damaged).unlink()
        report = run_render(config, tmp_path, LocalExecutor(1))
        assert report["frames_resumed"] == ({"00000": resumed} if resumed else {})
        assert {p.name: p.read_bytes() for p in scene.iterdir()
                if p.name != SCENE_RECORD} == reference
