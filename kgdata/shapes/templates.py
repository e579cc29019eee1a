"""Canonical orientation templates: fixed families of procedural instances as point clouds.

The normalize stage orients a raw mesh by matching its surface points against these (Chamfer
over the 24 axis-aligned rotations, then a yaw search). Each family is ``TEMPLATES_PER_CATEGORY``
instances drawn, shape and surface samples alike, from one generator per template
(``unit_rng(0, "templates", "<category>/<k>")``), so the templates never change between runs
or machines with the same numpy and trimesh.
"""

from __future__ import annotations

import functools

import numpy as np

from kgdata.geometry import nocs_normalize_points
from kgdata.mesh.sample import sample_surface
from kgdata.seeding import unit_rng
from kgdata.shapes.procedural import CATEGORIES, generate_instance

TEMPLATES_PER_CATEGORY = 6

#: Forced sub-types per template index, so each family spans its category (one jar in six:
#: drawn at random, a family of six could hold none or half of them).
_FAMILY_VARIANTS: dict[str, tuple[str, ...]] = {"bottle": ("bottle",) * 5 + ("jar",),
                                                 "camera": ("slr", "compact") * 3}


def has_template(category: str) -> bool:
    """Whether :func:`canonical_templates` knows ``category`` (the six NOCS categories)."""
    return category in CATEGORIES


@functools.cache
def _templates(category: str, n_points: int) -> tuple[np.ndarray, ...]:
    out = []
    for k in range(TEMPLATES_PER_CATEGORY):
        variants = _FAMILY_VARIANTS.get(category)
        rng = unit_rng(0, "templates", f"{category}/{k}")
        mesh = generate_instance(category, rng, variants[k] if variants else None)
        points, _ = sample_surface(mesh, n_points, rng)  # the template's own stream
        # normalised from the samples' own bbox (not the mesh's) so every template is exactly
        # centred with diagonal 1, the frame of a normalised point set
        template = nocs_normalize_points(np.asarray(points, dtype=np.float64)).astype(np.float32)
        template.flags.writeable = False  # shared by every caller through the cache
        out.append(template)
    return tuple(out)


def canonical_templates(category: str, n_points: int = 2048) -> list[np.ndarray]:
    """The orientation templates of ``category``.

    Parameters
    ----------
    category
        NOCS category name; any other name gives ``[]``.
    n_points
        Surface samples per template (area-weighted).

    Returns
    -------
    list of (n_points, 3) float32, read-only
        One point set per template instance, canonical NOCS frame, tight bbox centred at 0 with
        diagonal 1.
    """
    if not has_template(category):
        return []
    return list(_templates(category, int(n_points)))
