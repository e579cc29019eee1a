"""``kgdata.io.hashing``: the input hash of a work unit, the digest of an array."""

from __future__ import annotations

import hashlib
import json

import numpy as np

from kgdata.io.hashing import input_hash, payload_digest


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
