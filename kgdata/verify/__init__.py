"""``kgdata verify``: the checks of one frame (:mod:`kgdata.verify.checks`) and the stage that
runs them over a dataset (:mod:`kgdata.verify.stage`)."""

from kgdata.verify.checks import iou_3d


def verify_dataset(root, config=None, executor=None) -> dict:
    """The former entry point, for callers not yet on :func:`kgdata.verify.stage.run_verify`
    (``config`` defaults to :class:`~kgdata.config.VerifyConfig`; frames checked in this
    process unless an executor is given)."""
    from kgdata.config import VerifyConfig
    from kgdata.pipeline.executors import LocalExecutor
    from kgdata.verify.stage import run_verify

    return run_verify(config or VerifyConfig(), root, executor or LocalExecutor(1))


__all__ = ["iou_3d", "verify_dataset"]
