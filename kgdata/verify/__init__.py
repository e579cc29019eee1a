"""``kgdata verify``: the checks of one frame (:mod:`kgdata.verify.checks`) and the stage that
runs them over a dataset (:mod:`kgdata.verify.stage`)."""

from kgdata.verify.checks import iou_3d

__all__ = ["iou_3d"]
