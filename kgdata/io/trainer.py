"""Trainer-ready samples from the shards: SPD's ``PoseDataset`` tuple, and KGNet's additions.

:class:`TrainerSamples` turns :class:`kgdata.io.shards.ShardReader` samples into what the
trainers' ``__getitem__`` returns, in numpy (no torch needed); ``ShardReader.torch(format=...)``
wraps it in a torch ``Dataset`` (:mod:`kgdata.io.trainer_torch`). Formats:

``spd`` -- SPD's ``(points, rgb, choose, cat_id, model, prior, sRT, nocs)``, as its
``PoseDataset.__getitem__`` builds it in evaluation mode (no colour jitter or point shift, which
are random per epoch and the trainer's to add):

    points  (P, 3) float32   observed points, camera frame, metres
    rgb     (3, S, S) float32  the colour crop as ``ToTensor`` + ``Normalize`` give it:
                             ``(rgb / 255 - mean) / std`` per channel, mean (0.485, 0.456,
                             0.406), std (0.229, 0.224, 0.225) (ImageNet), channels R, G, B
    choose  (P,) int64       pixel of each point in the S x S crop
    cat_id  int64            class id - 1 (0 bottle ... 5 mug)
    model   (M, 3) float32   the instance's model points
    prior   (Np, 3) float32  the category prior in SPD's frame
    sRT     (4, 4) float32   ``[[s R', t], [0, 1]]`` (mugs: s and t in SPD's mug frame)
    nocs    (P, 3) float32   the points' NOCS coordinates

  with SPD's two frame changes: **mugs** go to SPD's body-centred mug frame (its ``mug_meta``:
  ``nocs = s0 * (nocs + T0)``, the model too; T0 and s0 from the instance's NOCS bbox extents
  ``size`` by :func:`kgdata.io.priors.mug_spd_frame`, the prior by the same function on its own
  points), and so does their pose, as SPD's ``pose_data.py`` relabels it
  (:func:`spd_mug_pose`: ``t' = t - s R T0``, ``s' = s / s0``), so that ``sRT · nocs`` lands
  on the observed points for every category; **symmetric categories** (bottle, bowl, can)
  get the canonical rotation about y, ``R' = R S`` with ``S`` the rotation about y by
  ``atan2(R02 - R20, R00 + R22)``, and ``nocs @ S`` (SPD's ``s_map``). ``R'`` of other
  categories is ``R``.

``kgnet`` -- the ``spd`` tuple plus ``dpm`` (2, Np, 3) float32 (the category's deformation
probability matrix, mean and std rows, scaled with the prior for mugs), ``graspness`` (P,)
float32 (the raw s_i; NaN where the frame had no grasp labels) and ``graspable`` (P,) bool, the
frame's own label as the shard stores it: the point's graspness min-max normalised over the
frame's observed points exceeds the grasp scenes' ``graspable_threshold`` (GSNet's targets;
the frames' ``graspable_map``, :mod:`kgdata.io.grasps`), false without grasp labels.

``dict`` -- the reader's dict unchanged (``ShardReader.torch()``'s default).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from kgdata.categories import SPD_ORDER, is_symmetric
from kgdata.io.priors import mug_spd_frame

FORMATS = ("dict", "spd", "kgnet")
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
MUG_ROW = SPD_ORDER.index("mug")
SPD_FIELDS = ("points", "rgb", "choose", "cat_id", "model", "prior", "sRT", "nocs")
KGNET_FIELDS = (*SPD_FIELDS, "dpm", "graspness", "graspable")
#: Per-sample arrays each format reads from the shards.
NEEDED = {"dict": None, "spd": ("rgb", "choose", "points", "nocs"),
          "kgnet": ("rgb", "choose", "points", "nocs", "graspness", "graspable")}


#: ``(v / 255 - mean_c) / std_c`` in float32 for every byte value v and channel c: (3, 256).
_NORMALIZED = ((np.arange(256, dtype=np.float32)[None] / np.float32(255.0) - IMAGENET_MEAN[:, None])
               / IMAGENET_STD[:, None]).astype(np.float32)
_LUT = np.ascontiguousarray(_NORMALIZED.T[None])  # cv2.LUT's (1, 256, channels) table


def normalize_rgb(rgb: np.ndarray) -> np.ndarray:
    """(S, S, 3) uint8 RGB -> (3, S, S) float32, torchvision's ``ToTensor`` then ``Normalize``
    with ImageNet's mean and std (the same float32 arithmetic, looked up per byte value)."""
    return np.ascontiguousarray(cv2.LUT(np.ascontiguousarray(rgb), _LUT).transpose(2, 0, 1))


def symmetric_canonical(rotation: np.ndarray) -> np.ndarray:
    """SPD's ``s_map`` of a rotation (3, 3): the rotation S about y with ``rotation @ S`` the
    canonical member of the symmetric rotations (float64 (3, 3))."""
    cos, sin = rotation[0, 0] + rotation[2, 2], rotation[0, 2] - rotation[2, 0]
    norm = math.hypot(cos, sin)
    if norm < 1e-12:
        return np.eye(3)
    cos, sin = cos / norm, sin / norm
    return np.array([[cos, 0.0, -sin], [0.0, 1.0, 0.0], [sin, 0.0, cos]])


def mug_frame_of_size(size: np.ndarray) -> tuple[np.ndarray, float]:
    """SPD's mug re-alignment (T0, s0) of an instance with NOCS bbox extents ``size`` (3,)."""
    half = np.asarray(size, np.float64) / 2
    return mug_spd_frame(np.stack([half, -half]))


def spd_mug_pose(scale: float, rotation: np.ndarray, translation: np.ndarray,
                 shift: np.ndarray, s0: float) -> tuple[float, np.ndarray]:
    """A mug's pose relabelled into SPD's mug frame ``p' = s0 * (p + shift)``: ``(s / s0,
    t - s R shift)``, so that ``(s / s0) R p' + t'`` is ``s R p + t`` (metres; rotation
    (3, 3), translation and shift (3,)). The rotation is unchanged."""
    return scale / s0, np.asarray(translation, np.float64) - scale * rotation @ shift


class TrainerSamples:
    """The samples of a :class:`~kgdata.io.shards.ShardReader` in a trainer's format.

    Parameters
    ----------
    reader
        A reader opened with ``priors=True``.
    format
        ``spd``, ``kgnet`` or ``dict`` (module docstring).

    ``samples[i]`` is a tuple in the order of :data:`SPD_FIELDS` (``spd``) or
    :data:`KGNET_FIELDS` (``kgnet``); picklable, so it can go to worker processes.
    """

    def __init__(self, reader, format: str = "spd"):
        if format not in FORMATS:
            raise ValueError(f"format {format!r}: use one of {FORMATS}")
        if format != "dict":
            missing = set(NEEDED[format]) - set(reader.fields)
            if missing or not reader.priors:
                raise ValueError(f"format {format!r} needs the fields {sorted(NEEDED[format])} "
                                 "and priors=True in the ShardReader")
        self.reader, self.format = reader, format

    def __len__(self) -> int:
        return len(self.reader)

    def __getitem__(self, i: int) -> tuple:
        sample = self.reader[i]
        if self.format == "dict":
            return sample
        return self.convert(sample)

    def convert(self, sample: dict[str, Any]) -> tuple:
        """One reader sample in this format."""
        cat_id = int(sample["class_id"]) - 1
        scale = float(sample["scale"])
        rotation = np.asarray(sample["sRT"], np.float64)[:3, :3] / scale
        nocs = sample["nocs"].astype(np.float64)
        model = sample["model"].astype(np.float64)
        prior = sample["prior"].astype(np.float64)
        dpm = sample["dpm"].astype(np.float64)
        translation = np.asarray(sample["sRT"], np.float64)[:3, 3]
        if cat_id == MUG_ROW:
            shift, s0 = mug_frame_of_size(sample["size"])
            nocs, model = s0 * (nocs + shift), s0 * (model + shift)
            scale, translation = spd_mug_pose(scale, rotation, translation, shift, s0)
            prior_shift, prior_scale = mug_spd_frame(prior)
            prior, dpm = prior_scale * (prior + prior_shift), prior_scale * dpm
        if is_symmetric(SPD_ORDER[cat_id]):
            s_map = symmetric_canonical(rotation)
            rotation, nocs = rotation @ s_map, nocs @ s_map
        srt = np.eye(4, dtype=np.float32)
        srt[:3, :3] = scale * rotation
        srt[:3, 3] = translation
        out = (sample["points"].astype(np.float32), normalize_rgb(sample["rgb"]),
               sample["choose"].astype(np.int64), np.int64(cat_id), model.astype(np.float32),
               prior.astype(np.float32), srt, nocs.astype(np.float32))
        if self.format == "kgnet":
            out = (*out, dpm.astype(np.float32), sample["graspness"].astype(np.float32),
                   sample["graspable"].astype(bool))
        return out
