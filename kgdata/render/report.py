"""The ``report.json`` of a render run, from its scenes' results."""

from __future__ import annotations

import kgdata
from kgdata.config import RenderConfig
from kgdata.pipeline.batch import UnitResult
from kgdata.render import STAGE


def build_report(results: list[UnitResult], config: RenderConfig, seconds: float,
                 backgrounds_skipped: dict, models_failed: list, objects: int,
                 distractors: int) -> dict:
    """The ``report.json`` content of a render run.

    ``frames_resumed`` names, per scene finished by this run, the frames a killed run had
    completed (kept, not rendered again).
    """
    totals: dict[str, float] = {}
    for r in results:
        for step, value in r.info.get("timings", {}).items():
            totals[step] = totals.get(step, 0.0) + value
    skipped_frames = {}
    for r in results:
        skipped_frames.update(r.info.get("skipped", {}))
    return {
        "stage": STAGE,
        "options": config.model_dump(mode="json"),
        "kgdata_version": kgdata.__version__,
        "counts": {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")},
        "frames_written": sum(r.info.get("frames", 0) for r in results),
        "frames_skipped": skipped_frames,
        "frames_resumed": {r.key: r.info["resumed"] for r in results if r.info.get("resumed")},
        "done": [r.key for r in results if r.status == "done"],
        "skipped": [r.key for r in results if r.status == "skipped"],
        "failed": [{"key": r.key, "path": r.path, "reason": r.reason} for r in results
                   if r.status == "failed"],
        "warnings": {r.key: r.warnings for r in results if r.warnings},
        "backgrounds_skipped": backgrounds_skipped,
        "models": {"objects": objects, "distractors": distractors,
                   "failed_to_normalise": models_failed},
        "seconds": round(seconds, 3),
        "timings": {k: round(v, 4) for k, v in totals.items()},
    }
