"""The ``report.json`` of a render run, from its scenes' results."""

from __future__ import annotations

from kgdata.batch.runner import batch_report
from kgdata.batch.units import UnitResult
from kgdata.config import RenderConfig
from kgdata.render import STAGE


def render_report(results: list[UnitResult], config: RenderConfig, seconds: float,
                  backgrounds_skipped: dict, objects: int,
                  distractors: int) -> dict:
    """The ``report.json`` content of a render run: :func:`~kgdata.batch.runner.batch_report`
    (``timings`` per scene) and

    - ``frames_written``, ``frames_skipped`` (frame -> reason), ``frames_resumed`` (per scene
      finished by this run, the frames a killed run had completed: kept, not rendered again);
    - ``step_seconds``: seconds per step summed over the scenes rendered;
    - ``backgrounds_skipped`` (key -> reason), ``models`` (counts);
    - ``warnings["layout"]``: what the released loaders would read wrongly in these options.
    """
    report = batch_report(STAGE, results, ", ".join(str(m) for m in config.models), config,
                          seconds)
    totals: dict[str, float] = {}
    skipped: dict[str, str] = {}
    for r in results:
        for step, value in r.info.get("timings", {}).items():
            totals[step] = totals.get(step, 0.0) + value
        skipped.update(r.info.get("skipped", {}))
    if config.layout_warnings():
        report["warnings"]["layout"] = config.layout_warnings()
    return {
        **report,
        "frames_written": sum(r.info.get("frames", 0) for r in results),
        "frames_skipped": skipped,
        "frames_resumed": {r.key: r.info["resumed"] for r in results if r.info.get("resumed")},
        "step_seconds": {k: round(v, 4) for k, v in totals.items()},
        "backgrounds_skipped": backgrounds_skipped,
        "models": {"objects": objects, "distractors": distractors},
    }
