"""``kgdata.render.scene``: which appearance each object is drawn with (``textures``)."""

from __future__ import annotations

import numpy as np
import pytest

from kgdata.batch.executors import LocalExecutor
from kgdata.config import NormalizeConfig, RenderConfig
from kgdata.io.models import read_model
from kgdata.normalize.stage import run_normalize
from kgdata.render.pool import ModelEntry, cached_model
from kgdata.render.scene import object_appearance
from tests.appearance_fixtures import checker, cylinder_with_uv, write_obj_with_texture


@pytest.fixture(scope="module")
def provenance_models(tmp_path_factory):
    """Cans whose texture is missing (unknown) and one whose texture is there (known)."""
    root = tmp_path_factory.mktemp("provenance")
    mesh, uv = cylinder_with_uv()
    write_obj_with_texture(root / "raw" / "can" / "lost_texture", mesh, uv, checker(),
                           write_texture=False)
    write_obj_with_texture(root / "raw" / "can" / "textured", mesh, uv, checker())
    # lost texture, coloured Kd: the normalised files alone hold a plain red material
    red = root / "raw" / "can" / "lost_red_texture"
    write_obj_with_texture(red, mesh, uv, checker(), write_texture=False)
    (red / "model.mtl").write_text("newmtl mat\nKd 0.7 0.1 0.1\nmap_Kd texture.png\n")
    report = run_normalize(NormalizeConfig(), root / "raw", root / "models", LocalExecutor(1),
                           figure=False)
    assert not report["failed"], report["failed"]
    return root / "models" / "can"


def drawn(folder, textures: str) -> str:
    """The material name an object of ``folder`` is drawn with under ``textures``."""
    config = RenderConfig(models=[folder.parent], backgrounds=[folder], textures=textures)
    mesh = cached_model(str(folder))[0]
    appearance, _, _ = object_appearance(ModelEntry(folder, "can", 4, folder.name), mesh,
                                         config, np.random.default_rng(0))
    return appearance.materials[0].name


@pytest.mark.parametrize(("textures", "unknown", "known"), [
    ("auto", "procedural_can", "0_mat"),
    ("source", "0_mat", "0_mat"),
    ("procedural", "procedural_can", "procedural_can"),
])
def test_each_policy_draws_unknown_and_known_appearance_as_it_says(provenance_models, textures,
                                                                   unknown, known):
    assert read_model(provenance_models / "lost_texture").meta["appearance"]["kind"] == "unknown"
    assert read_model(provenance_models / "textured").meta["appearance"]["kind"] == "texture"
    assert drawn(provenance_models / "lost_texture", textures) == unknown
    assert drawn(provenance_models / "textured", textures) == known


def test_auto_also_treats_as_unknown_what_an_older_meta_json_calls_material(provenance_models,
                                                                            tmp_path):
    """A model normalised before the record existed: its meta says ``material``, its files
    hold a white ``Kd`` and no texture."""
    import shutil

    folder = tmp_path / "can" / "old"
    shutil.copytree(provenance_models / "lost_texture", folder)
    meta_path = folder / "meta.json"
    meta_path.write_text(meta_path.read_text().replace('"kind": "unknown"', '"kind": "material"'))
    assert read_model(folder).meta["appearance"]["kind"] == "material"
    assert drawn(folder, "auto") == "procedural_can"
    assert drawn(folder, "source") == "0_mat"


def test_auto_draws_procedural_what_meta_json_calls_unknown_though_its_files_look_known(
        provenance_models):
    folder = provenance_models / "lost_red_texture"
    assert read_model(folder).meta["appearance"]["kind"] == "unknown"
    assert read_model(folder).appearance().kind == "material"  # the files alone: known
    assert drawn(folder, "auto") == "procedural_can"
    assert drawn(folder, "source") != "procedural_can"
