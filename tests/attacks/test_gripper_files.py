"""Attacks on gripper TOML files: non-finite, non-positive or out-of-range values, axes outside
the allowed set, fingers that do not face each other within reach of the hand, an empty-grasp
threshold no opening can meet. Each is one :class:`ConfigError` naming the file and the key,
from :func:`load_gripper` and from ``kgdata grasp gripper show`` (one line, exit code 2, no
traceback), and the user's files are byte-identical afterwards."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from kgdata.errors import ConfigError
from kgdata.grasp.gripper import gripper_geometry, load_gripper
from kgdata_cli.grasp import app as grasp_app
from tests.grasp_fixtures import write_box_hand

#: A mesh gripper shaped like the Franka hand: approach +z, closing +x, fingers below z = 0.05.
MESH = '''kind = "mesh"
hand = "hand.stl"
finger = "finger.stl"
approach = "+z"
closing = "+x"
finger_mount = [0.0, 0.0, 0.0]
max_width = 0.08
'''
GRASPNET = 'kind = "graspnet"\n'
BOX = 'kind = "box"\n'


def with_value(base: str, key: str, value: str) -> str:
    """``base`` with ``key = value`` (replacing the line that sets it, if any)."""
    lines = [line for line in base.splitlines() if not line.startswith(f"{key} =")]
    return "\n".join([*lines, f"{key} = {value}"]) + "\n"


#: (case, TOML text, the key the error must name)
CASES = [
    ("approach -z: the hand ahead of the fingertips", with_value(MESH, "approach", '"-z"'),
     "approach '-z'"),
    ("an approach outside the allowed axes", with_value(MESH, "approach", '"up"'), "approach"),
    ("a closing axis outside the allowed axes", with_value(MESH, "closing", '"+w"'), "closing"),
    ("fingers mounted half a metre away", with_value(MESH, "finger_mount", "[0, 0.5, 0.0584]"),
     "finger_mount"),
    ("fingers mounted 5 cm before the hand", with_value(MESH, "finger_mount", "[0, 0, 0.05]"),
     "finger_mount"),
    ("pads 10 cm apart at zero opening", with_value(MESH, "finger_mount", "[-0.05, 0, 0]"),
     "finger_mount"),
    ("a mesh gripper opening 1e-7 m", with_value(MESH, "max_width", "1e-7"), "max_width"),
    ("a graspnet gripper opening 1e-7 m", with_value(GRASPNET, "max_width", "1e-7"),
     "max_width"),
    ("a box gripper opening 2 mm", with_value(BOX, "max_width", "0.002"), "max_width"),
    ("empty_points of 10**8", with_value(GRASPNET, "empty_points", str(10**8)), "empty_points"),
    ("empty_points beyond what fits between the fingers",
     with_value(BOX, "empty_points", "5000"), "empty_points"),
    ("mesh_scale inf", with_value(MESH, "mesh_scale", "inf"), "mesh_scale"),
    ("mesh_scale of a billion", with_value(MESH, "mesh_scale", "1e9"), "mesh_scale"),
    ("NaN in finger_mount", with_value(MESH, "finger_mount", "[0, nan, 0]"), "finger_mount"),
    ("inf in finger_mount", with_value(MESH, "finger_mount", "[inf, 0, 0]"), "finger_mount"),
]


@pytest.fixture
def folder(tmp_path) -> Path:
    """A folder with the hand and finger meshes of :data:`MESH`."""
    write_box_hand(tmp_path)
    return tmp_path


def snapshot(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.iterdir()) if p.is_file()}


def test_the_unaltered_grippers_load(folder):
    for text in (MESH, GRASPNET, BOX):
        (folder / "gripper.toml").write_text(text)
        gripper_geometry(load_gripper(folder / "gripper.toml"))


@pytest.mark.parametrize(("case", "text", "key"), CASES, ids=[c[0] for c in CASES])
def test_a_bad_gripper_file_is_one_config_error_naming_the_file_and_key(folder, case, text,
                                                                        key):
    path = folder / "gripper.toml"
    path.write_text(text)
    before = snapshot(folder)
    with pytest.raises(ConfigError) as error:
        gripper_geometry(load_gripper(path))
    message = str(error.value)
    assert str(path) in message and key in message, message
    assert snapshot(folder) == before


@pytest.mark.parametrize(("case", "text", "key"), CASES[::4], ids=[c[0] for c in CASES[::4]])
def test_gripper_show_prints_one_line_without_a_traceback(folder, case, text, key):
    path = folder / "gripper.toml"
    path.write_text(text)
    result = CliRunner().invoke(grasp_app, ["gripper", "show", str(path)])
    assert result.exit_code == 2, result.output
    printed = " ".join(result.output.split())  # the terminal wraps the line
    assert "Traceback" not in printed and str(path) in printed and key in printed, printed
    assert result.exception is None or isinstance(result.exception, SystemExit)
