"""The core helpers that stages share: plane fit, collision BVH, input hash of a work unit."""

from __future__ import annotations

import hashlib
import json

import fcl
import numpy as np
import trimesh

from kgdata.geometry import bvh_model, fit_plane
from kgdata.io.hashing import input_hash, payload_digest


def test_fit_plane_recovers_a_noisy_table_facing_the_camera():
    rng = np.random.default_rng(0)
    normal = np.array([0.0, -0.8, -0.6])  # up, out of a table seen from above
    xy = rng.uniform(-0.5, 0.5, (400, 2))
    basis = np.linalg.svd(normal[None])[2][1:]  # two in-plane axes
    points = xy @ basis - 0.75 * normal + rng.normal(0, 1e-4, (400, 1)) * normal
    fitted, offset = fit_plane(points)
    assert abs(offset - 0.75) < 1e-3 and np.allclose(fitted, normal, atol=1e-3)
    below = points @ np.diag([1.0, -1.0, -1.0])  # the table mirrored behind the camera
    assert fit_plane(below)[1] > 0 and fit_plane(below)[0] @ below.mean(axis=0) < 0


def test_bvh_model_collides_where_the_meshes_overlap():
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    a = fcl.CollisionObject(bvh_model(box.vertices, box.faces), fcl.Transform())
    request, result = fcl.CollisionRequest(), fcl.CollisionResult()
    near = fcl.CollisionObject(bvh_model(box.vertices, box.faces),
                               fcl.Transform(np.array([0.09, 0.0, 0.0])))
    far = fcl.CollisionObject(bvh_model(box.vertices, box.faces),
                              fcl.Transform(np.array([0.11, 0.0, 0.0])))
    assert fcl.collide(a, near, request, result) > 0
    assert fcl.collide(a, far, request, fcl.CollisionResult()) == 0


def test_input_hash_is_the_payload_then_the_file_bytes(tmp_path):
    model = tmp_path / "model.obj"
    model.write_bytes(b"v 0 0 0\n" * 100_000)  # more than one read block
    payload = {"options": {"b": 1, "a": [2, 3]}, "format": "x/1"}
    expected = hashlib.sha256(json.dumps(payload, sort_keys=True).encode())
    expected.update(model.read_bytes())
    assert input_hash(payload, [model]) == expected.hexdigest()
    assert payload_digest(payload).hexdigest() == input_hash(payload)
    model.write_bytes(b"v 0 0 1\n")
    assert input_hash(payload, [model]) != expected.hexdigest()
    assert input_hash({**payload, "format": "x/2"}) != input_hash(payload)


def test_array_digest_sees_values_dtype_and_shape():
    from kgdata.io.hashing import array_digest

    a = np.arange(6, dtype=np.float32)
    assert array_digest(a) == array_digest(a.copy())
    assert array_digest(a) != array_digest(a.astype(np.float64))
    assert array_digest(a) != array_digest(a.reshape(2, 3))
    b = a.copy()
    b[3] += 1e-3
    assert array_digest(a) != array_digest(b)
