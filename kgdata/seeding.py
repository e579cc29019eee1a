"""Deterministic random generators per work unit.

Every work unit derives its generator from (recipe seed, stage, unit key) through
``numpy.random.SeedSequence``; nothing seeds a global generator. The same recipe therefore gives
byte-identical outputs whatever the number of workers or the order in which units run.
"""

from __future__ import annotations

import hashlib

import numpy as np


def _key_words(text: str) -> list[int]:
    """Stable 32-bit words from a string (Python's ``hash`` is salted per process)."""
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]


def unit_rng(seed: int, stage: str, unit: int | str) -> np.random.Generator:
    """Generator for one work unit.

    Parameters
    ----------
    seed
        The recipe seed (non-negative int).
    stage
        Stage name, e.g. ``"render"``.
    unit
        Unit index or a stable unit key such as ``"mug/ycb_025_mug"``.
    """
    entropy = [int(seed) & 0xFFFFFFFF, *_key_words(stage), *_key_words(str(unit))]
    return np.random.default_rng(np.random.SeedSequence(entropy))


def scene_split(scene: str, seed: int, val_fraction: float) -> str:
    """``"val"`` or ``"train"`` for a scene folder name: ``"val"`` when the scene's own draw,
    ``unit_rng(seed, "shard-split", scene).random()``, is below ``val_fraction``. Whole scenes
    go to one split, and adding scenes never moves old ones; the shards and the NOCS export
    split alike by this."""
    draw = unit_rng(seed, "shard-split", scene).random()
    return "val" if draw < val_fraction else "train"
