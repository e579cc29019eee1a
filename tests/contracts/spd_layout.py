"""The consumers' code imported by path, and an SPD ``data_dir`` laid out from a kgdata export.

The consumers (``../shared/consumers``) are never copied: their modules are loaded from their
files at test time. Their imports name their own folders' modules (``utils``, ``align``,
``config``, ``lib.utils``), which collide between SPD and NOCS, so :func:`load_consumer_module`
puts the folders on ``sys.path`` and the stand-ins in ``sys.modules`` only while a module is
imported, and takes them out again afterwards.

SPD's scripts hard-code their folder names; :func:`spd_data_dir` builds the tree they expect
from ``kgdata export nocs`` output, with symlinks to the export's files (so nothing SPD writes
lands in the export)::

    <root>/CAMERA/<split>/<folder>/<frame>_*   real folders, each file a link into the export
    <root>/CAMERA/<split>_list_all.txt         copies of the export's lists (SPD writes
                                               <split>_list.txt beside them)
    <root>/obj_models/<split> -> export        SPD writes camera_<split>.pkl and mug_meta.pkl
                                               into <root>/obj_models itself
    <root>/assets -> export/assets             PoseDataset reads assets/mean_points_emb.npy
    <root>/val-as-train/CAMERA/train -> <root>/CAMERA/val
                                               what SPD's CAMERA train annotator reads, so that
                                               it labels the val frames too (its own val
                                               annotator copies NOCS's result pickles, which
                                               a data generator does not have)
"""

from __future__ import annotations

import contextlib
import importlib.util
import shutil
import sys
import types
from collections.abc import Iterator
from pathlib import Path

import numpy as np

#: Module names the consumers import from their own folders (restored after each import).
CONSUMER_NAMES = ("utils", "align", "config", "lib", "lib.utils", "torchvision",
                  "torchvision.transforms", "skimage.exposure", "pycocotools",
                  "pycocotools.coco")


@contextlib.contextmanager
def consumer_imports(paths: list[Path], modules: dict[str, types.ModuleType]) -> Iterator[None]:
    """``paths`` first on ``sys.path`` and ``modules`` in ``sys.modules`` for the block; the
    names of :data:`CONSUMER_NAMES` and ``modules`` are as they were afterwards."""
    names = set(CONSUMER_NAMES) | set(modules)
    saved = {name: sys.modules[name] for name in names if name in sys.modules}
    saved_path = list(sys.path)
    sys.path[:0] = [str(p) for p in paths]
    sys.modules.update(modules)
    try:
        yield
    finally:
        sys.path[:] = saved_path
        for name in names:
            sys.modules.pop(name, None)
        sys.modules.update(saved)


def load_consumer_module(path: Path, name: str, paths: list[Path],
                         modules: dict[str, types.ModuleType] | None = None) -> types.ModuleType:
    """The consumer file ``path`` imported as module ``name`` (its own imports resolved in
    ``paths`` and ``modules``, see :func:`consumer_imports`)."""
    with consumer_imports(paths, modules or {}):
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module


def torchvision_standin() -> dict[str, types.ModuleType]:
    """``torchvision`` and ``torchvision.transforms`` holding the transforms SPD's
    ``pose_dataset.py`` names, from torchvision's documented definitions (torchvision from
    the package index does not import with the CPU torch here; the consumers' README allows
    this stand-in):

    - ``ToTensor``: an (H, W, C) uint8 array -> a (C, H, W) float tensor divided by 255;
    - ``Normalize(mean, std)``: ``output[c] = (input[c] - mean[c]) / std[c]``;
    - ``Compose(transforms)``: the transforms applied in order;
    - ``ColorJitter``: random colour changes, drawn only in training mode: this stand-in keeps
      its arguments and refuses to be applied (the tests read the evaluation path).
    """
    import torch

    class ToTensor:
        def __call__(self, picture):
            array = np.asarray(picture)
            tensor = torch.from_numpy(np.ascontiguousarray(array)).permute(2, 0, 1).contiguous()
            return tensor.to(torch.get_default_dtype()).div(255)

    class Normalize:
        def __init__(self, mean, std):
            self.mean, self.std = mean, std

        def __call__(self, tensor):
            mean = torch.as_tensor(self.mean, dtype=tensor.dtype)[:, None, None]
            std = torch.as_tensor(self.std, dtype=tensor.dtype)[:, None, None]
            return tensor.sub(mean).div(std)

    class Compose:
        def __init__(self, transforms):
            self.transforms = transforms

        def __call__(self, value):
            for transform in self.transforms:
                value = transform(value)
            return value

    class ColorJitter:
        def __init__(self, brightness=0, contrast=0, saturation=0, hue=0):
            self.arguments = (brightness, contrast, saturation, hue)

        def __call__(self, picture):
            raise NotImplementedError("the stand-in ColorJitter is for evaluation mode only")

    transforms = types.ModuleType("torchvision.transforms")
    for cls in (ToTensor, Normalize, Compose, ColorJitter):
        setattr(transforms, cls.__name__, cls)
    torchvision = types.ModuleType("torchvision")
    torchvision.transforms = transforms
    return {"torchvision": torchvision, "torchvision.transforms": transforms}


class Spd:
    """SPD's modules, imported from its folder (``object-deformnet``)."""

    def __init__(self, folder: Path):
        lib = folder / "lib"
        self.utils = load_consumer_module(lib / "utils.py", "spd_utils", [lib])
        self.shape_data = load_consumer_module(folder / "preprocess" / "shape_data.py",
                                               "spd_shape_data", [lib])
        self.pose_data = load_consumer_module(folder / "preprocess" / "pose_data.py",
                                              "spd_pose_data", [lib])
        self.pose_dataset = load_consumer_module(folder / "data" / "pose_dataset.py",
                                                 "spd_pose_dataset", [folder],
                                                 torchvision_standin())


def _link_frames(source: Path, target: Path) -> None:
    """Real folders for ``source``'s scene folders, a symlink for each of their files."""
    for folder in sorted(p for p in source.iterdir() if p.is_dir()):
        (target / folder.name).mkdir(parents=True)
        for file in sorted(folder.iterdir()):
            (target / folder.name / file.name).symlink_to(file)


def spd_data_dir(export: Path, root: Path) -> Path:
    """SPD's ``data_dir`` for ``export`` under ``root`` (layout in the module docstring)."""
    export, root = Path(export).resolve(), Path(root)
    for split in ("train", "val"):
        _link_frames(export / "CAMERA" / split, root / "CAMERA" / split)
        shutil.copyfile(export / "CAMERA" / f"{split}_list_all.txt",
                        root / "CAMERA" / f"{split}_list_all.txt")
        (root / "obj_models").mkdir(exist_ok=True)
        (root / "obj_models" / split).symlink_to(export / "obj_models" / split)
    (root / "assets").symlink_to(export / "assets")
    view = root / "val-as-train"
    (view / "CAMERA").mkdir(parents=True)
    (view / "CAMERA" / "train").symlink_to((root / "CAMERA" / "val").resolve())
    (view / "obj_models").symlink_to((root / "obj_models").resolve())
    val_list = (root / "CAMERA" / "val_list_all.txt").read_text()
    (view / "CAMERA" / "train_list_all.txt").write_text(val_list.replace("val/", "train/"))
    return root


def annotate_spd(spd: Spd, data_dir: Path, seed: int = 0) -> None:
    """SPD's own preprocessing of ``data_dir``: model points and ``mug_meta``
    (``save_nocs_model_to_file``), then the CAMERA train annotator on the train frames and on
    the val frames (through ``val-as-train``; its list becomes ``CAMERA/val_list.txt``).
    ``np.random`` is seeded first: SPD samples the meshes and runs RANSAC with it."""
    np.random.seed(seed)
    spd.shape_data.save_nocs_model_to_file(str(data_dir / "obj_models"))
    spd.pose_data.annotate_camera_train(str(data_dir))
    view = data_dir / "val-as-train"
    spd.pose_data.annotate_camera_train(str(view))
    listed = (view / "CAMERA" / "train_list.txt").read_text()
    (data_dir / "CAMERA" / "val_list.txt").write_text(listed.replace("train/", "val/"))
