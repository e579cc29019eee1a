"""``kgdata.grasp.contacts``: a jaw that starts inside the object makes no grasp."""

from __future__ import annotations

import numpy as np
import trimesh

from kgdata.grasp.contacts import SurfaceRays, closing_contacts


def test_jaw_starting_inside_the_object_is_no_grasp():
    box = trimesh.creation.box((0.2, 0.12, 0.2))  # wider than the 10 cm opening
    contacts = closing_contacts(SurfaceRays(box), np.zeros((1, 3)), np.array([[0, 1.0, 0]]),
                                0.1)
    assert not contacts.valid[0]
