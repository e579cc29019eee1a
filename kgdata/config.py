"""Validated configuration models, one per stage.

Configs are pydantic models: unknown keys and wrong types fail at construction with a message
that names the key, before any work starts.
"""

from __future__ import annotations

import re
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

_AXIS = re.compile(r"^[+-]?[xyz]$")


class StageConfig(BaseModel):
    """Base of all stage configs: strict about unknown keys, immutable once built."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class NormalizeConfig(StageConfig):
    """Options of ``kgdata normalize``.

    Attributes
    ----------
    category
        Category of every instance (SRC is then one category folder or one file).
    units
        Source length unit, or ``auto`` to detect it from the size.
    orient
        ``auto`` matches against canonical templates; ``none`` trusts the source axes.
    up, front
        Source axes that become canonical +y and +x (handle, lens or user side), e.g. ``+z``.
    points
        Surface points written to ``points.npy``.
    mesh_glob
        Only merge the instance files whose relative path matches this glob.
    seed
        Seed of the surface sampling.
    """

    category: str | None = None
    units: Literal["auto", "m", "cm", "mm"] = "auto"
    orient: Literal["none", "auto"] = "auto"
    up: str | None = None
    front: str | None = None
    points: int = Field(2048, ge=16, le=1_000_000)
    mesh_glob: str | None = None
    seed: int = Field(0, ge=0)

    @field_validator("up", "front")
    @classmethod
    def _axis(cls, value: str | None) -> str | None:
        if value is not None and not _AXIS.match(value.strip().lower()):
            raise ValueError(f"{value!r} is not an axis: use x, y or z with an optional sign")
        return None if value is None else value.strip().lower()

    @model_validator(mode="after")
    def _front_needs_up(self) -> NormalizeConfig:
        if self.front is not None and self.up is None:
            raise ValueError("front is given without up: give both")
        if self.up and self.front and self.up.lstrip("+-") == self.front.lstrip("+-"):
            raise ValueError(f"up {self.up!r} and front {self.front!r} are the same axis")
        return self

    def fingerprint(self) -> dict:
        """The options that change the output (what the resume check compares)."""
        return self.model_dump(exclude={"category"})
