"""Pinhole intrinsics in the OpenCV convention and the pixel <-> camera-frame conversions.

Pixel (u, v) = (column, row) with the centre of the top-left pixel at (0, 0);
u = fx·x/z + cx, v = fy·y/z + cy in the OpenCV camera frame (x right, y down, z forward, m).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kgdata.errors import InputError
from kgdata.geometry import camera_rays


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one image size (pixels)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict:
        """``fx fy cx cy width height`` and ``K`` (row-major 3x3)."""
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height, "K": self.matrix.tolist()}

    @classmethod
    def from_json(cls, data: dict, path: str | Path = "intrinsics") -> Intrinsics:
        """Read ``fx fy cx cy width height`` from a parsed ``intrinsics.json``."""
        try:
            return cls(float(data["fx"]), float(data["fy"]), float(data["cx"]),
                       float(data["cy"]), int(data["width"]), int(data["height"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(path, f"intrinsics need numeric fx, fy, cx, cy, width, height "
                             f"at the top level ({exc!r} missing or wrong)") from None

    def fitted(self, width: int, height: int) -> tuple[Intrinsics, float, int, int]:
        """Intrinsics after scaling this image to cover ``width x height``, then centre-cropping.

        Returns
        -------
        intrinsics
            Those of the fitted image.
        scale
            The resize factor (same for both axes, so pixels stay square).
        x0, y0
            Top-left corner of the crop in the resized image (pixels).
        """
        scale = max(width / self.width, height / self.height)
        resized_w, resized_h = round(self.width * scale), round(self.height * scale)
        x0, y0 = (resized_w - width) // 2, (resized_h - height) // 2
        # pixel centres: u' + 0.5 = (u + 0.5)·scale  (cv2.resize maps pixel areas this way)
        fitted = Intrinsics(self.fx * scale, self.fy * scale, (self.cx + 0.5) * scale - 0.5 - x0,
                            (self.cy + 0.5) * scale - 0.5 - y0, width, height)
        return fitted, scale, x0, y0


@functools.lru_cache(maxsize=8)
def pixel_rays(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) float32 rays through the pixel centres, scaled to z = 1 (cached, read-only)."""
    k = intrinsics
    rays = camera_rays(k.width, k.height, k.fx, k.fy, k.cx, k.cy).astype(np.float32)
    rays.flags.writeable = False
    return rays


def backproject(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame points of every pixel: depth (H, W) metres -> (H, W, 3) float32 metres.

    Pixels without depth (0) come out as (0, 0, 0).
    """
    return pixel_rays(intrinsics) * depth[..., None]


def project(points: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Pixel coordinates (N, 2) float64 (u, v) of camera-frame points (N, 3) with z > 0."""
    z = points[:, 2]
    return np.stack([intrinsics.fx * points[:, 0] / z + intrinsics.cx,
                     intrinsics.fy * points[:, 1] / z + intrinsics.cy], axis=1)
