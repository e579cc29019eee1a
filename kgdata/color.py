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


#: Linear luminance real non-metal albedos lie between: the physically based texturing guides'
#: 0.022 (sRGB 41, between their 30-50 for charcoal) to 0.9 (fresh snow). Albedo is a
#: reflectance, so the bound is on the linear luminance: on the encoded values it would treat
#: saturated colours as darker than they are (display (0.5, 0.05, 0.05) has the luma of a grey
#: of linear albedo 0.02, but linear luminance 0.048).
ALBEDO_BOUNDS = (0.022, 0.9)


def bounded_albedo(display: np.ndarray) -> np.ndarray:
    """(..., 3) sRGB-encoded albedo in [0, 1] with its linear luminance moved into
    ``ALBEDO_BOUNDS`` by scaling its linear RGB (chromaticity kept; black becomes the darkest
    grey; channels clipped at 1, so a saturated colour may stay below the lower bound)."""
    linear = to_linear(np.asarray(display, np.float64))
    luminance = linear @ LUMA
    scale = np.clip(luminance, *ALBEDO_BOUNDS) / np.maximum(luminance, 1e-9)
    moved = np.clip(linear * scale[..., None], 0.0, 1.0)
    moved = np.where((luminance < 1e-9)[..., None], ALBEDO_BOUNDS[0], moved)
    return to_display(moved)
