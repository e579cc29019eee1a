"""The warm-up of the render kernels (``python -m kgdata.render.warm``): a later process loads
what it compiled from numba's on-disk cache and compiles nothing."""

from __future__ import annotations

from tests.conftest import warm_up_in_a_new_process


def test_a_second_process_compiles_nothing():
    warm_up_in_a_new_process("kgdata.render.warm")  # compiles what the cache lacks
    assert warm_up_in_a_new_process("kgdata.render.warm") == 0.0


def test_after_the_warm_up_a_new_process_renders_frames_compiling_nothing(sample_models,
                                                                          tmp_path, monkeypatch):
    """Every kernel a frame calls is warmed with the signature frames use: in an empty numba
    cache, the warm-up and then a new process rendering with and without anti-aliasing, on
    the procedural table and on a real one, report 0 s compiling (the stage report's
    ``compile_seconds``)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from tests.conftest import test_data_root

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))  # nothing cached yet
    warm_up_in_a_new_process("kgdata.render.warm")
    repo = Path(__file__).resolve().parents[2]
    backgrounds = [repo / "samples" / "backgrounds" / "table_000"]
    real = test_data_root() / "rgbd" / "uoc_tabletop_demo"
    backgrounds += [real] if real.is_dir() else []
    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from kgdata.batch.executors import LocalExecutor; "
            "from kgdata.config import RenderConfig; "
            "from kgdata.render.stage import run_render; "
            "[run_render(RenderConfig(models=[sys.argv[2]], backgrounds=[b], frames=2, "
            "frames_per_scene=2, objects=2, antialias=a, shadows=a), "
            "f'{sys.argv[3]}/{a}{i}', LocalExecutor(1)) "
            "for i, b in enumerate(sys.argv[4:]) for a in (True, False)]")
    subprocess.run([sys.executable, "-c", code, str(repo), str(sample_models), str(tmp_path),
                    *map(str, backgrounds)], check=True, timeout=600)
    for index in range(len(backgrounds)):
        for antialias in (True, False):
            report = json.loads((tmp_path / f"{antialias}{index}" / "report.json").read_text())
            assert report["frames_written"] == 2, (antialias, index)
            assert report["compile_seconds"] == 0.0, (antialias, index)
