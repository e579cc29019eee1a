"""``kgdata normalize``: bad inputs fail clearly, ``--strict``, a missing or empty source, bad
options naming the key."""

from __future__ import annotations

import json
from pathlib import Path

import trimesh
from typer.testing import CliRunner

from kgdata_cli.main import app
from tests.normalize_fixtures import export

runner = CliRunner()


def flat(text: str) -> str:
    """Terminal output with rich's line wrapping undone."""
    return " ".join(text.split())


def write_bad_inputs(root: Path) -> None:
    good = trimesh.creation.box([0.05, 0.1, 0.05])
    export(good, root / "can" / "good" / "good.obj")
    obj = trimesh.exchange.obj.export_obj(good, header=None)
    (root / "can" / "truncated").mkdir(parents=True)
    (root / "can" / "truncated" / "t.obj").write_text(obj[: obj.index("f ")])
    (root / "can" / "nan").mkdir()
    (root / "can" / "nan" / "n.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    (root / "can" / "empty").mkdir()
    (root / "can" / "empty" / "e.obj").write_bytes(b"")
    (root / "can" / "flat").mkdir()
    (root / "can" / "flat" / "f.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    (root / "can" / "nomesh").mkdir()
    (root / "can" / "nomesh" / "readme.txt").write_text("no mesh here")
    (root / "can" / "notamesh").mkdir()
    (root / "can" / "notamesh" / "x.ply").write_bytes(b"\x00\x01garbage" * 10)


def test_bad_inputs_fail_clearly_and_good_ones_come_out(tmp_path):
    src = tmp_path / "src"
    write_bad_inputs(src)
    out = tmp_path / "out"
    result = runner.invoke(app, ["normalize", str(src), "--out", str(out), "--workers", "1"])
    assert result.exit_code == 1, result.output
    report = json.loads((out / "report.json").read_text())
    assert report["done"] == ["can/good"]
    failures = {f["key"]: f for f in report["failed"]}
    expected = {
        "can/truncated": ("t.obj", "no triangles"),
        "can/nan": ("n.obj", "NaN"),
        "can/empty": ("e.obj", "empty"),
        "can/flat": ("f.obj", "zero surface area"),
        "can/nomesh": ("nomesh", "no mesh files"),
        "can/notamesh": ("x.ply", "cannot be read"),
    }
    assert set(failures) == set(expected)
    for key, (file_name, words) in expected.items():
        assert failures[key]["path"].endswith(file_name), failures[key]
        assert words in failures[key]["reason"], failures[key]
    assert (out / "can" / "good" / "meta.json").is_file()


def test_strict_stops_at_first_failure(tmp_path):
    src = tmp_path / "src"
    write_bad_inputs(src)
    result = runner.invoke(app, ["normalize", str(src), "--out", str(tmp_path / "o"),
                                 "--workers", "1", "--strict"])
    assert result.exit_code == 1
    assert "stopped (--strict)" in flat(result.output)


def test_missing_source_and_empty_folder(tmp_path):
    result = runner.invoke(app, ["normalize", str(tmp_path / "nope"), "--out", str(tmp_path)])
    assert result.exit_code == 2 and "does not exist" in flat(result.output)
    (tmp_path / "empty").mkdir()
    result = runner.invoke(app, ["normalize", str(tmp_path / "empty"), "--out", str(tmp_path)])
    assert result.exit_code == 2 and "no instance folders or mesh files" in flat(result.output)


def test_bad_option_names_the_key(tmp_path):
    result = runner.invoke(app, ["normalize", str(tmp_path), "--out", str(tmp_path),
                                 "--units", "inch"])
    assert result.exit_code == 2 and "units" in flat(result.output)
    result = runner.invoke(app, ["normalize", str(tmp_path), "--out", str(tmp_path),
                                 "--up", "+q"])
    assert result.exit_code == 2 and "up" in flat(result.output)
