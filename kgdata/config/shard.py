"""``kgdata shard``'s options."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from kgdata.config.validation import StageConfig

#: What a source may be called: it prefixes sample keys (``<source>/<scene>/...``).
SOURCE_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"


class ShardSource(StageConfig):
    """One more scenes folder of a shard run (a recipe's ``[shard] sources`` entry).

    Attributes
    ----------
    name
        The samples' ``source`` (and their keys' prefix).
    scenes
        A ``scenes/`` folder: kgdata's render output or ``kgdata ingest nocs``'s.
    weight
        Its share when sampling by source (> 0).
    """

    name: str = Field(pattern=SOURCE_NAME)
    scenes: Path
    weight: float = Field(1.0, gt=0, allow_inf_nan=False)


# --- shard stage --------------------------------------------------------------------------
class ShardConfig(StageConfig):
    """Options of ``kgdata shard`` (per-instance training samples in HDF5 shards).

    Attributes
    ----------
    per_shard
        Samples per shard file (the last shard of a split holds the rest).
    crop
        Side (px) of the square colour crop each sample stores (SPD/SGPA ``img_size``: 192).
    points
        Observed points per sample (SPD ``n_pts``: 1024): more valid pixels are subsampled
        without replacement, fewer are repeated in order (``numpy.pad`` ``wrap``).
    model_points
        Points of the instance's model per sample (farthest point subset of ``points.npy``).
    min_points
        Fewest valid pixels (instance mask and depth > 0) inside the crop window of a sample;
        instances with fewer are left out (SPD's evaluation skips fewer than 32).
    window_step, max_window
        The crop window is the mask bbox's longer side rounded up to the next multiple of
        ``window_step`` and at most ``max_window`` px (SPD's ``get_bbox``: 40 and 440 at 640x480).
    val_fraction
        Share of scenes in the validation split, decided per scene from (seed, scene name),
        so adding scenes never moves existing ones between splits.
    compression
        HDF5 filter of the per-sample arrays: ``gzip`` (deflate level 1 with shuffle; the
        default), ``lzf`` (faster to read, but h5py's LZF leaves its hash table uninitialised,
        so the compressed bytes vary between processes: shards are then not byte-identical
        across runs), or ``none``.
    seed
        Recipe seed: each sample's point subset comes from (seed, "shard", sample key).
    sources
        Scenes folders sharded beside the stage's own (``kgdata.shard.stage.run_shard``'s
        ``sources``). Not part of :meth:`fingerprint`: the index records them, with paths
        relative to the shards.
    """

    per_shard: int = Field(1000, ge=1, le=1_000_000)
    crop: int = Field(192, ge=8, le=2048)
    points: int = Field(1024, ge=1, le=1_000_000)
    model_points: int = Field(1024, ge=1, le=1_000_000)
    min_points: int = Field(32, ge=1)
    window_step: int = Field(40, ge=1, le=1024)
    max_window: int = Field(440, ge=8, le=16384)
    val_fraction: float = Field(0.1, ge=0.0, le=1.0)
    compression: Literal["gzip", "lzf", "none"] = "gzip"
    seed: int = Field(0, ge=0)
    sources: tuple[ShardSource, ...] = ()

    def fingerprint(self) -> dict:
        """The options that change the shards (what the resume check compares), ``sources``
        left out (the index records them)."""
        return self.model_dump(mode="json", exclude={"sources"})
