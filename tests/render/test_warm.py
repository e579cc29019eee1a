"""The warm-up of the render kernels (``python -m kgdata.render.warm``): a later process loads
what it compiled from numba's on-disk cache and compiles nothing."""

from __future__ import annotations

from tests.conftest import warm_up_in_a_new_process


def test_a_second_process_compiles_nothing():
    warm_up_in_a_new_process("kgdata.render.warm")  # compiles what the cache lacks
    assert warm_up_in_a_new_process("kgdata.render.warm") == 0.0


def test_after_the_warm_up_a_new_process_renders_frames_compiling_nothing(sample_models,
                                                                          tmp_path):
    """Every kernel a frame calls is warmed with the signature frames use: a new process
    rendering with and without anti-aliasing reports 0 s compiling (the stage report's
    ``compile_seconds``)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    warm_up_in_a_new_process("kgdata.render.warm")
    repo = Path(__file__).resolve().parents[2]
    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from kgdata.batch.executors import LocalExecutor; "
            "from kgdata.config import RenderConfig; "
            "from kgdata.render.stage import run_render; "
            "[run_render(RenderConfig(models=[sys.argv[2]], backgrounds=[sys.argv[3]], "
            "frames=2, frames_per_scene=2, objects=2, antialias=a, shadows=a), "
            "f'{sys.argv[4]}/{a}', LocalExecutor(1)) for a in (True, False)]")
    subprocess.run([sys.executable, "-c", code, str(repo), str(sample_models),
                    str(repo / "samples" / "backgrounds" / "table_000"), str(tmp_path)],
                   check=True, timeout=600)
    for antialias in (True, False):
        report = json.loads((tmp_path / str(antialias) / "report.json").read_text())
        assert report["frames_written"] == 2, antialias
        assert report["compile_seconds"] == 0.0, antialias
