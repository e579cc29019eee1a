"""``kgdata.color``: sRGB transfer functions and the albedo bound."""

import numpy as np

from kgdata.color import ALBEDO_BOUNDS, LUMA, bounded_albedo, to_display, to_linear


def test_the_transfer_functions_are_the_iec_curve_and_each_others_inverse():
    display = np.linspace(0.0, 1.0, 1001)
    # IEC 61966-2-1 written out: the linear segment below 0.04045, the 2.4 power above
    expected = np.where(display <= 0.04045, display / 12.92, ((display + 0.055) / 1.055) ** 2.4)
    assert np.allclose(to_linear(display), expected, atol=1e-12)
    assert np.allclose(to_display(to_linear(display)), display, atol=1e-9)


def test_bounded_albedo_moves_only_the_luminance_and_keeps_the_chromaticity():
    rng = np.random.default_rng(0)
    display = rng.uniform(0.0, 1.0, (500, 3)) ** 3  # many colours below the lower bound
    display[:3] = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.5, 0.05, 0.05]]
    moved = to_linear(bounded_albedo(display))
    before, after = to_linear(display) @ LUMA, moved @ LUMA
    inside = (before >= ALBEDO_BOUNDS[0]) & (before <= ALBEDO_BOUNDS[1])
    assert np.allclose(moved[inside], to_linear(display)[inside], atol=1e-9)
    unclipped = (to_linear(display) * (ALBEDO_BOUNDS[0] / np.maximum(before, 1e-9))[:, None]
                 ).max(axis=1) <= 1.0
    grown = ~inside & (before > 1e-9) & unclipped
    assert np.allclose(after[grown], np.clip(before[grown], *ALBEDO_BOUNDS), rtol=1e-6)
    chromaticity = to_linear(display) / to_linear(display).sum(axis=1, keepdims=True).clip(1e-12)
    assert np.allclose((moved / moved.sum(axis=1, keepdims=True))[grown], chromaticity[grown])
    assert after[1] == np.float64(ALBEDO_BOUNDS[1]) or abs(after[1] - ALBEDO_BOUNDS[1]) < 1e-9
    assert abs(after[0] - ALBEDO_BOUNDS[0]) < 1e-9  # black: the darkest grey
    assert 0.04 < after[2] < 0.06  # a saturated red is not dark: luminance 0.048, inside
