"""Colour spaces: sRGB display values and linear light (IEC 61966-2-1), and luminance.

Every stage that shades, measures or draws colours converts through these, once each way.
"""

from __future__ import annotations

import numpy as np

#: Rec. 709 luminance weights of linear or display RGB.
LUMA = np.array([0.2126, 0.7152, 0.0722])


def to_linear(display: np.ndarray) -> np.ndarray:
    """sRGB display values in [0, 1] -> linear light (IEC 61966-2-1), same shape and dtype."""
    display = np.asarray(display)
    return np.where(display <= 0.04045, display / 12.92,
                    ((display + 0.055) / 1.055) ** 2.4).astype(display.dtype)


def to_display(linear: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] -> sRGB display values (the inverse of :func:`to_linear`)."""
    linear = np.asarray(linear)
    return np.where(linear <= 0.0031308, linear * 12.92,
                    1.055 * np.maximum(linear, 0.0031308) ** (1 / 2.4) - 0.055
                    ).astype(linear.dtype)
