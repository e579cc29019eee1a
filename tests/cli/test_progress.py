"""Command-line options take their defaults and help from the config models' fields."""

from __future__ import annotations

import pytest
import typer

from kgdata.config import (
    GraspNetExportConfig,
    GraspObjectsConfig,
    NocsExportConfig,
    NormalizeConfig,
    PriorConfig,
    ShardConfig,
    VerifyConfig,
)
from kgdata_cli.export import graspnet, nocs
from kgdata_cli.grasp import objects
from kgdata_cli.normalize import normalize
from kgdata_cli.prior import build
from kgdata_cli.progress import field_docs
from kgdata_cli.shard import shard
from kgdata_cli.verify import verify


def options(function) -> dict:
    app = typer.Typer()
    app.command()(function)
    return {p.name: p for p in typer.main.get_command(app).params}


@pytest.mark.parametrize(("function", "model"), [
    (normalize, NormalizeConfig), (build, PriorConfig), (verify, VerifyConfig),
    (shard, ShardConfig), (objects, GraspObjectsConfig), (nocs, NocsExportConfig),
    (graspnet, GraspNetExportConfig)])
def test_options_of_config_fields_repeat_the_field(function, model):
    shared = {name: param for name, param in options(function).items()
              if name in model.model_fields}
    assert len(shared) >= 5
    for name, param in shared.items():
        default = model.model_fields[name].default
        if isinstance(default, tuple) and isinstance(param.default, str):  # comma-separated
            default = ",".join(str(v) for v in default)
        assert param.default == default or (param.default is None and default is None), name
        assert param.help.startswith(field_docs(model)[name]), name


def test_field_docs_read_the_attributes_section():
    docs = field_docs(PriorConfig)
    assert docs["points"] == "Np, points of the categorical model and rows of the DPM."
    assert docs["gpa_iterations"] == docs["kmeans_iterations"]  # one entry for several
    assert set(docs) == set(PriorConfig.model_fields)
