"""``kgdata.grasp.gripper``: the GraspNet presets, unknown fields, and mesh gripper files whose
errors name the file and the key."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.errors import ConfigError
from kgdata.grasp.gripper import gripper_from_dict, gripper_geometry, load_gripper
from tests.grasp_fixtures import GRASPNET, write_box_hand

# --- gripper configs --------------------------------------------------------------------------

def test_graspnet_presets_and_unknown_fields(tmp_path):
    gripper = load_gripper("graspnet")  # GraspNet-1Billion's evaluation gripper
    assert (gripper.finger_width, gripper.height, gripper.depth_base) == (0.01, 0.02, 0.02)
    assert (gripper.max_width, gripper.empty_points, gripper.empty_voxel) == (0.1, 10, 0.008)
    # its boxes at width 6 cm, depth 3 cm: fingers x in (-0.02, 0.03), palm (-0.03, -0.02)
    boxes = {b.name: b.bounds(0.06, 0.03) for b in GRASPNET.solids}
    assert np.allclose(boxes["right finger"][0], [-0.02, 0.03, -0.01])
    assert np.allclose(boxes["right finger"][1], [0.03, 0.04, 0.01])
    assert np.allclose(boxes["palm"][0], [-0.03, -0.04, -0.01])
    assert np.allclose(boxes["palm"][1], [-0.02, 0.04, 0.01])
    detector = load_gripper("graspnet-detector")  # graspnet-baseline's post-processing box
    assert (detector.finger_width, detector.finger_length, detector.height) == (0.01, 0.06, 0.02)
    assert (detector.approach_corridor, detector.max_width) == (0.03, 0.1)
    bad = tmp_path / "bad.toml"
    bad.write_text('kind = "box"\nfinger_widht = 0.02\n')
    with pytest.raises(ConfigError, match="finger_widht"):
        load_gripper(bad)
    with pytest.raises(ConfigError, match="hand"):
        gripper_from_dict({"kind": "mesh", "hand": "nope.stl", "finger": "nope.stl",
                           "max_width": 0.08})
    with pytest.raises(ConfigError, match="neither a preset"):
        load_gripper("no-such-gripper")


# --- bad gripper configs ----------------------------------------------------------------------

def test_mesh_gripper_errors_name_the_file_and_key(tmp_path):
    finger = write_box_hand(tmp_path)
    base = 'kind = "mesh"\nhand = "hand.stl"\nfinger = "{finger}"\nmax_width = 0.08\n{extra}'
    good = tmp_path / "good.toml"
    good.write_text(base.format(finger="finger.stl", extra=""))
    geometry = gripper_geometry(load_gripper(good))
    assert geometry.collision == "mesh" and geometry.inner.x[1] == pytest.approx(0.0)
    leaky = finger.copy()
    leaky.update_faces(np.arange(len(leaky.faces)) != 0)
    leaky.export(tmp_path / "leaky.stl")
    cases = {"leaky.toml": (base.format(finger="leaky.stl", extra=""),
                            "leaky.stl: finger: .*not watertight"),
             "crossed.toml": (base.format(finger="finger.stl", extra='finger_side = "+"\n'),
                              "finger_mount/finger_side"),
             "missing.toml": ('kind = "mesh"\nhand = "hand.stl"\nfinger = "finger.stl"\n',
                              "missing.toml: max_width: Field required"),
             "axes.toml": (base.format(finger="finger.stl", extra='closing = "+z"\n'),
                           "not perpendicular")}
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ConfigError, match=message):
            load_gripper(tmp_path / name)
