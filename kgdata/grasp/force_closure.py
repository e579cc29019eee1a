"""Two-contact force closure (Nguyen) in closed form.

Two point contacts with Coulomb friction mu are in force closure when the line between them
lies inside both friction cones: the angle between each inward contact normal and the line
towards the other contact is at most arctan(mu). The contacts do not depend on mu, so the
label is the smallest friction level whose cone holds both angles, found at once:
``mu_needed = tan(max angle)``, then the first level >= it; -1 when even the largest fails.
"""

from __future__ import annotations

import numpy as np

#: GraspNet's friction levels 0.1, 0.2, ..., 1.0.
FRICTION_LEVELS = np.round(np.arange(1, 11) * 0.1, 10)
#: Slack for a needed mu that equals a level up to rounding (tan(arctan(0.3)) = 0.30000000004).
_TOLERANCE = 1e-9


def friction_label(cos_a: np.ndarray, cos_b: np.ndarray,
                   levels: np.ndarray = FRICTION_LEVELS) -> np.ndarray:
    """Smallest friction level holding both contacts, or -1.

    Parameters
    ----------
    cos_a, cos_b
        (...,) cosines of the angles between each inward contact normal and the line towards
        the other contact.
    levels
        (L,) ascending friction coefficients.

    Returns
    -------
    (...,) float32 level, -1 where no level suffices (or an angle is >= 90 degrees).
    """
    c = np.minimum(np.asarray(cos_a, np.float64), np.asarray(cos_b, np.float64))
    positive = c > 0
    needed = np.sqrt(np.clip(1.0 - c * c, 0.0, None)) / np.where(positive, c, 1.0)
    index = np.searchsorted(levels, needed - _TOLERANCE, side="left")
    ok = positive & (index < len(levels))
    return np.where(ok, levels[np.minimum(index, len(levels) - 1)], -1.0).astype(np.float32)


def contact_cosines(p1: np.ndarray, n1: np.ndarray, p2: np.ndarray,
                    n2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cone cosines of contact pairs: (N, 3) points and outward unit normals -> 2 x (N,).

    ``cos_a = -n1 . (p2 - p1)/|p2 - p1|`` and ``cos_b = -n2 . (p1 - p2)/|p1 - p2|``; pairs at the
    same point get -1 (no line).
    """
    line = np.asarray(p2, np.float64) - np.asarray(p1, np.float64)
    length = np.linalg.norm(line, axis=-1)
    unit = line / np.where(length > 0, length, 1.0)[..., None]
    cos_a = np.where(length > 0, -np.sum(n1 * unit, axis=-1), -1.0)
    cos_b = np.where(length > 0, np.sum(n2 * unit, axis=-1), -1.0)
    return cos_a, cos_b


def min_friction(p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray,
                 levels: np.ndarray = FRICTION_LEVELS) -> np.ndarray:
    """Force-closure label (smallest level or -1) of (N, 3) contact pairs: (N,) float32."""
    return friction_label(*contact_cosines(p1, n1, p2, n2), levels)
