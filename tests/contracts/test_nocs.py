"""NOCS's own loader (NOCS_CVPR2019 ``dataset.py`` ``NOCSDataset``, unmodified) as the judge of
``kgdata export nocs`` on the demo run: it lists the exported CAMERA frames and decodes their
colour, depth, masks, class ids, NOCS maps and model sizes, which must be kgdata's frames.

``dataset.py`` imports ``utils`` (TensorFlow, ICP and pycocotools at its top), ``config``,
``skimage.exposure`` and ``pycocotools.coco``: as the consumers' README says, ``utils`` is a
stand-in holding only ``utils.py``'s own ``Dataset`` class, compiled from its source with
``ast``, and ``pycocotools.coco`` an empty module (with the ``COCO`` name its import asks for;
the CAMERA path never uses it).
"""

from __future__ import annotations

import ast
import json
import types
from pathlib import Path

import numpy as np
import pytest

from kgdata.io import nocs
from tests.contracts.conftest import consumer, run_kgdata
from tests.contracts.spd_layout import load_consumer_module


def utils_dataset_module(utils_py: Path) -> types.ModuleType:
    """A ``utils`` module holding only the ``Dataset`` class of NOCS's ``utils.py``."""
    tree = ast.parse(utils_py.read_text())
    dataset = [node for node in tree.body
               if isinstance(node, ast.ClassDef) and node.name == "Dataset"]
    module = types.ModuleType("utils")
    module.np = np  # the class body's one import
    exec(compile(ast.Module(dataset, type_ignores=[]), str(utils_py), "exec"), module.__dict__)
    return module


def nocs_standins(folder: Path) -> dict[str, types.ModuleType]:
    coco = types.ModuleType("pycocotools.coco")
    coco.COCO = None  # imported by name, used only for COCO images
    pycocotools = types.ModuleType("pycocotools")
    pycocotools.coco = coco
    return {"utils": utils_dataset_module(folder / "utils.py"), "pycocotools": pycocotools,
            "pycocotools.coco": coco}


@pytest.fixture(scope="module")
def nocs_dataset_module():
    folder = consumer("NOCS_CVPR2019")
    return load_consumer_module(folder / "dataset.py", "nocs_dataset", [folder],
                                nocs_standins(folder))


@pytest.fixture(scope="module")
def export(demo_run, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("nocs") / "export"
    run_kgdata("export", "nocs", str(demo_run), "--out", str(out))
    return out


def nocs_dataset(module: types.ModuleType, export: Path, subset: str):
    """NOCS's dataset of one exported CAMERA split, its models in the export's obj_models."""
    class ExportConfig(module.Config):
        OBJ_MODEL_DIR = str(export / "obj_models")

    dataset = module.NOCSDataset(["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"],
                                 subset, ExportConfig())
    dataset.load_camera_scenes(str(export / "CAMERA"))
    dataset.prepare()
    return dataset


@pytest.mark.parametrize("subset", ["train", "val"])
def test_nocs_dataset_decodes_kgdata_frames(nocs_dataset_module, export, demo_run, subset):
    frames = json.loads((export / "export.json").read_text())["frames"]
    dataset = nocs_dataset(nocs_dataset_module, export, subset)
    assert dataset.num_images == 10
    instances_checked = 0
    for image_id in dataset.image_ids:
        path = Path(dataset.image_info[image_id]["path"])
        name = f"{subset}/{path.parent.name}/{path.name}"
        scene, frame = frames[name].split("/")
        source = demo_run / "scenes" / scene
        np.testing.assert_array_equal(dataset.load_image(image_id),
                                      nocs.read_color(nocs.frame_path(source, int(frame),
                                                                      "color")))
        np.testing.assert_array_equal(dataset.load_depth(image_id),
                                      nocs.read_depth(nocs.frame_path(source, int(frame),
                                                                      "depth")))
        masks, coords, class_ids, scales, _ = dataset.load_mask(image_id)
        mask = nocs.read_mask(nocs.frame_path(source, int(frame), "mask"))
        coord = nocs.read_coord(nocs.frame_path(source, int(frame), "coord"))
        labels = {i.inst_id: i for i in nocs.read_label(nocs.frame_path(source, int(frame),
                                                                          "label"))}
        # NOCS keeps the labelled instances seen in the mask, in ascending id order
        kept = [i for i in sorted(set(np.unique(mask)) - {nocs.BACKGROUND_ID})
                if labels[i].class_id != 0]
        assert masks.shape[2] == len(kept) == len(class_ids)
        for k, inst_id in enumerate(kept):
            inst = labels[inst_id]
            where = mask == inst_id
            np.testing.assert_array_equal(masks[:, :, k], where)
            assert class_ids[k] == inst.class_id
            np.testing.assert_allclose(coords[:, :, k][where] - 0.5, coord[where], atol=1e-6)
            assert not coords[:, :, k][~where].any()
            np.testing.assert_allclose(scales[k], inst.size, atol=1e-6)  # from bbox.txt
            instances_checked += 1
    assert instances_checked >= 40
