"""``kgdata.render.contact``: the ambient light an object hides from the table at its foot."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.render.background import Plane


def test_occlusion_is_half_the_sky_at_the_foot_and_fades_with_distance():
    from kgdata.render.contact import occlusion

    near = occlusion(np.array([0.0, 0.01, 0.03, 0.1, 0.3]), 0.04, 0.1)
    assert near[0] == pytest.approx(0.5)
    assert (np.diff(near) < 0).all() and near[-1] < 0.02
    assert occlusion(np.array([0.02]), 0.04, 0.02)[0] < occlusion(np.array([0.02]), 0.04,
                                                                    0.2)[0]


def test_the_ring_follows_the_footprint_outline():
    """A 10 x 4 cm box on the table: points 1 cm beyond its long side and beyond its short
    side are equally occluded (distance to the outline, not to the centre); far points not."""
    from kgdata.render.contact import footprint, table_occlusion, table_visibility

    plane = Plane((0.0, -1.0, 0.0), 0.5)
    frame, origin = plane.frame(), -0.5 * np.asarray(plane.normal)
    corners = np.array([[-0.05, -0.02], [0.05, -0.02], [0.05, 0.02], [-0.05, 0.02]])
    outline = origin + corners[:, :1] * frame[:, 0] + corners[:, 1:] * frame[:, 2]
    foot = footprint(outline, 0.08, plane)
    assert foot.radius == pytest.approx(np.sqrt(0.004 / np.pi), rel=0.01)
    points = np.array([[0.0, 0.03], [0.06, 0.0], [0.0, 0.3]])
    occluded = table_occlusion(points, foot)
    assert occluded[0] == pytest.approx(occluded[1], abs=0.03) and occluded[0] > 0.15
    assert occluded[2] == 0.0
    camera = origin + points[:, :1] * frame[:, 0] + points[:, 1:] * frame[:, 2]
    seen = table_visibility(camera, [None, foot], plane, 0.5)
    assert np.allclose(seen, 1.0 - 0.5 * occluded, atol=1e-6)
