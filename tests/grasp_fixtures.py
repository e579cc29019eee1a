"""Small inputs for the grasp tests: normalised models written directly, NOCS frames rendered
by ray casting (no renderer), a camera looking down at a table plane."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from kgdata.config import GraspObjectsConfig
from kgdata.grasp.gripper import PRESETS, gripper_geometry
from kgdata.io import nocs
from kgdata.io.models import MODEL_FORMAT, write_model

#: Test camera: 128 x 96 px, looking along +z at a table 0.6 m away (plane z = 0.6).
INTRINSICS = {"fx": 110.0, "fy": 110.0, "cx": 63.5, "cy": 47.5, "width": 128, "height": 96}
TABLE_Z = 0.6
PLANE = {"normal": [0.0, 0.0, -1.0], "offset": TABLE_Z}
#: Upright on the table: canonical +y (up) -> camera -z (towards the camera).
UPRIGHT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
#: The Franka hand as a mesh gripper TOML, ``root``: the shared data's contact_graspnet panda
#: meshes (ACRONYM's frame: z approach, x closing; fingertips at 0.1122 m, the TCP at 0.1034 m).
FRANKA_TOML = """name = "franka"
kind = "mesh"
hand = "{root}/hand.stl"
finger = "{root}/finger.stl"
approach = "+z"
closing = "+x"
finger_mount = [0.0, 0.0, 0.0584]
finger_side = "-"
max_width = 0.08
closing_offset = 0.0088
"""


def make_model(root: Path, category: str, name: str, metric: trimesh.Trimesh) -> Path:
    """Write a normalised model folder from a metric mesh (centred at its bbox, diagonal 1)."""
    lo, hi = metric.bounds
    diagonal = float(np.linalg.norm(hi - lo))
    nocs_mesh = trimesh.Trimesh((metric.vertices - (lo + hi) / 2) / diagonal, metric.faces,
                                process=False)
    points, faces = trimesh.sample.sample_surface(nocs_mesh, 256, seed=0)
    points = np.hstack([points, nocs_mesh.face_normals[faces]]).astype(np.float32)
    meta = {"format": MODEL_FORMAT, "category": category, "class_id": 0, "instance": name,
            "metric_diagonal": diagonal, "metric_extents": (hi - lo).tolist(),
            "watertight": bool(metric.is_watertight), "warnings": []}
    folder = root / category / name
    write_model(folder, nocs_mesh, points, meta)
    return folder


def on_table(model_dir: Path, x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    """4x4 sRT putting a model upright on the table at camera (x, y)."""
    from kgdata.io.models import read_model

    record = read_model(model_dir)
    scale = record.metric_diagonal
    half_height = (record.bbox[0][1] - record.bbox[1][1]) / 2 * scale
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = UPRIGHT @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    srt = np.eye(4)
    srt[:3, :3] = scale * rotation
    srt[:3, 3] = [x, y, TABLE_Z - half_height]
    return srt


def write_scene(root: Path, placements: list[tuple[Path, np.ndarray]], scene: int = 0,
                frame: int = 0) -> Path:
    """Ray-cast one NOCS frame of posed models over the table; returns the scene folder."""
    from kgdata.io.models import read_model

    w, h = INTRINSICS["width"], INTRINSICS["height"]
    rows, cols = np.mgrid[0:h, 0:w]
    dirs = np.stack([(cols - INTRINSICS["cx"]) / INTRINSICS["fx"],
                     (rows - INTRINSICS["cy"]) / INTRINSICS["fy"], np.ones((h, w))], -1)
    dirs = dirs.reshape(-1, 3)
    depth = np.full(h * w, TABLE_Z)  # z of the table along each ray
    mask = np.full(h * w, nocs.BACKGROUND_ID, np.uint8)
    meshes, instances = [], []
    for inst_id, (model_dir, srt) in enumerate(placements, start=1):
        record = read_model(model_dir)
        mesh = record.mesh()
        mesh.apply_transform(srt)
        meshes.append(mesh)
        instances.append(nocs.NocsInstance(
            inst_id, 1, model_dir.parent.name, nocs.UNKNOWN_SYNSET, model_dir.name, srt,
            record.bbox[0] - record.bbox[1], model_path=str(model_dir)))
    scene_mesh = trimesh.util.concatenate(meshes)
    owner = np.concatenate([np.full(len(m.faces), i + 1) for i, m in enumerate(meshes)])
    locations, ray_index, tri = scene_mesh.ray.intersects_location(
        np.zeros_like(dirs), dirs / np.linalg.norm(dirs, axis=1, keepdims=True),
        multiple_hits=False)
    z = locations[:, 2]
    closer = z < depth[ray_index]
    depth[ray_index[closer]] = z[closer]
    mask[ray_index[closer]] = owner[tri[closer]]
    for item in instances:
        item.visible_px = int((mask == item.inst_id).sum())
    depth_mm = nocs.depth_to_mm(depth.reshape(h, w))
    mask = mask.reshape(h, w)
    color = np.full((h, w, 3), 90, np.uint8)
    color[mask != nocs.BACKGROUND_ID] = (200, 160, 60)
    frame_data = nocs.NocsFrame(color, np.where(mask != 255, depth_mm, 0).astype(np.uint16),
                                depth_mm, mask, np.zeros((h, w, 3), np.float32), instances)
    scene_dir = root / f"{scene:05d}"
    nocs.write_frame(scene_dir, frame, frame_data)
    nocs.write_scene_camera(scene_dir, {**INTRINSICS, "plane": PLANE})
    return scene_dir


GRASPNET = gripper_geometry(PRESETS["graspnet"])
SMALL = GraspObjectsConfig(views=24, angles=6, voxel_size=0.02, collision_spacing=0.004)


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 2] *= -1
    return q


def write_box_hand(folder: Path) -> trimesh.Trimesh:
    """``hand.stl`` and ``finger.stl`` of a box-shaped mesh gripper in ``folder`` (the finger
    on the -x side of the closing axis x, approach +z); returns the finger mesh."""
    hand = trimesh.creation.box((0.2, 0.06, 0.06))
    hand.apply_translation([0.0, 0.0, -0.03])
    finger = trimesh.creation.box((0.02, 0.02, 0.05))
    finger.apply_translation([-0.01, 0.0, 0.025])
    hand.export(folder / "hand.stl")
    finger.export(folder / "finger.stl")
    return finger
