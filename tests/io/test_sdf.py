"""``kgdata.io.sdf``: SDFGen's text format, as dex-net (graspnetAPI's copy) reads it."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from kgdata.io.sdf import encode_sdf, write_sdf
from tests.contracts.conftest import consumer


def test_sdf_text_lists_dimensions_origin_spacing_then_values_x_fastest():
    values = np.arange(24, dtype=float).reshape(2, 3, 4)  # [i, j, k]
    lines = encode_sdf(values, np.array([0.5, -1.0, 2.0]), 0.25).decode().splitlines()
    assert lines[:3] == ["2 3 4", "0.5 -1 2", "0.25"]
    body = [float(v) for v in lines[3:]]
    assert len(body) == 24
    assert body[:3] == [values[0, 0, 0], values[1, 0, 0], values[0, 1, 0]]
    assert body[6] == values[0, 0, 1] and body[-1] == values[1, 2, 3]


def test_sdf_refuses_a_grid_that_is_not_three_dimensional():
    with pytest.raises(ValueError, match="nx, ny, nz"):
        encode_sdf(np.zeros((3, 3)), np.zeros(3), 1.0)


def test_dexnet_reads_a_written_sphere_back_node_for_node(tmp_path):
    folder = consumer("graspnetAPI")
    for alias, value in (("int", int), ("float", float)):
        if not hasattr(np, alias):
            setattr(np, alias, value)
    sys.path.insert(0, str(folder.parent))
    from graspnetAPI.utils.dexnet.grasping.meshpy.sdf_file import SdfFile

    origin, spacing = np.array([-0.03, -0.02, -0.026]), 0.002
    shape = (31, 21, 26)
    nodes = origin + spacing * np.stack(np.meshgrid(*map(np.arange, shape), indexing="ij"), -1)
    centre, radius = np.array([0.0, 0.0, 0.0]), 0.015
    values = np.linalg.norm(nodes - centre, axis=-1) - radius  # negative inside
    write_sdf(tmp_path / "sphere.sdf", values, origin, spacing)
    sdf = SdfFile(str(tmp_path / "sphere.sdf")).read()
    np.testing.assert_allclose(sdf.data, values, rtol=1e-5, atol=1e-9)
    assert sdf.resolution == spacing and np.allclose(sdf.origin, origin)
    # dex-net's grid <-> metres transform puts the centre at the node of distance -radius
    grid = np.ravel(sdf.transform_pt_obj_to_grid(centre[:, None]))
    np.testing.assert_allclose(grid, (centre - origin) / spacing, atol=1e-4)
    assert sdf[grid] == pytest.approx(-radius, abs=1e-4)
    assert sdf.surface_points()[0].shape[0] > 0
