"""Disk full in the middle of a run: one clear line, a failed record, and a resume to the same
bytes (on a tmpfs of 60 % of the reduced run's size; skipped where mounting is not allowed)."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from tests.run_fixtures import assert_same, data_files, kgdata

# --- disk full -------------------------------------------------------------------------------

STAGE_NAMES = ("normalize", "prior", "grasp_objects", "render", "grasp_scenes", "shard",
               "verify")


@pytest.fixture
def small_disk(project, reference, tmp_path):
    """A tmpfs of 60 % of the reduced run's bytes, so the disk fills in the middle of the run;
    skipped where mounting is not allowed."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    total = sum(-(-p.stat().st_size // 4096) * 4096
                for p in (project / "reference").rglob("*") if p.is_file())
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={int(0.6 * total) // 4096 * 4}k",
                           "tmpfs", str(mount)], capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_disk_full_one_clear_line_a_failed_record_and_an_identical_resume(
        project, reference, small_disk):
    out = small_disk / "out"
    process = kgdata("run", "recipes/small.toml", "--out", str(out), "--workers", "1",
                     cwd=project)
    output, _ = process.communicate(timeout=600)
    assert process.returncode != 0
    assert "Traceback" not in output and "Logging error" not in output, output[-3000:]
    lines = [line for line in output.splitlines() if "No space left on device" in line]
    assert lines, output[-3000:]
    for line in lines:  # each names the stage and the file
        assert any(stage in line for stage in STAGE_NAMES) and str(out) in line, line
    summary = json.loads((out / "run.json").read_text()) if (out / "run.json").is_file() \
        else {"stages": {}}
    failed = [(stage, f) for stage, record in summary["stages"].items()
              for f in record["failed"]]
    for stage, failure in failed:
        assert "cannot write" in failure["reason"] or "No space" in failure["reason"], failure
        report = out / {"normalize": "models", "prior": "priors", "grasp_objects": "grasps",
                        "render": "scenes", "grasp_scenes": "graspness",
                        "shard": "shards"}[stage] / ("summary.json" if stage == "grasp_objects"
                                                     else "report.json")
        if report.is_file():  # a unit that failed is never recorded done
            done = json.loads(report.read_text()).get("done", [])
            assert failure["key"] not in done
    assert not list(out.rglob(".*.tmp*")), "no temporary file is left behind"
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_disk)], check=True)
    resumed = kgdata("run", "recipes/small.toml", "--out", str(out), "--workers", "1",
                     cwd=project)
    output, _ = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, output[-3000:]
    assert_same(data_files(out, working_folders=False), reference)
