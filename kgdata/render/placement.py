"""Placing objects upright on the table: support, clutter, frustum and FCL non-penetration.

An object stands on the plane when its canonical y axis is the plane normal and its lowest
vertex touches the plane; its yaw about the normal is uniform. A pose is accepted when its
footprint lies on support pixels, no real clutter stands inside its footprint circle, its
bounding box projects inside the image, and its mesh does not intersect an object placed
before (python-fcl on cached BVH models, after a footprint-circle broad phase).
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from kgdata.errors import KgdataError
from kgdata.geometry import bvh_model, rotation_about_y, transform_points
from kgdata.render.background import Support
from kgdata.render.camera import Intrinsics, project

#: Clearance kept from real clutter (m).
CLUTTER_MARGIN = 0.01


class PlacementError(KgdataError):
    """No valid pose was found within the allowed tries (the frame is skipped)."""


@dataclass
class ObjectSpec:
    """What placement needs of one object, at its metric size.

    Attributes
    ----------
    mesh
        Metric mesh in the object frame (NOCS frame scaled by ``scale``).
    scale
        NOCS scale s (m).
    bottom
        Object-frame y of the lowest vertex (m, negative).
    radius
        Largest distance of a vertex from the object's y axis (m).
    footprint
        (K, 3) object-frame points on the bottom outline (convex hull of the xz projection).
    corners
        (8, 3) object-frame corners of the metric bounding box.
    geometry
        FCL BVH model of ``mesh`` (built once, posed per check).
    sphere_center, sphere_radius
        (3,) object-frame centre and radius (m) of the mesh's bounding sphere.
    """

    mesh: trimesh.Trimesh
    scale: float
    bottom: float
    radius: float
    footprint: np.ndarray
    corners: np.ndarray
    geometry: fcl.BVHModel
    sphere_center: np.ndarray
    sphere_radius: float


def object_spec(nocs_mesh: trimesh.Trimesh, scale: float) -> ObjectSpec:
    """Placement data of a NOCS-frame mesh shown at metric scale ``scale``."""
    vertices = np.asarray(nocs_mesh.vertices, np.float64) * scale
    faces = np.asarray(nocs_mesh.faces, np.int64)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    xz = vertices[:, [0, 2]]
    try:
        outline = xz[ConvexHull(xz).vertices]
    except QhullError:
        outline = xz[[xz[:, 0].argmin(), xz[:, 0].argmax(), xz[:, 1].argmin(), xz[:, 1].argmax()]]
    bottom = float(vertices[:, 1].min())
    footprint = np.column_stack([outline[:, 0], np.full(len(outline), bottom), outline[:, 1]])
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    geometry = bvh_model(vertices, faces)
    sphere = mesh.bounding_sphere
    return ObjectSpec(mesh, float(scale), bottom, float(np.linalg.norm(xz, axis=1).max()),
                      footprint, corners, geometry, np.asarray(sphere.center, float),
                      float(sphere.primitive.radius))


def upright_pose(support: Support, position: np.ndarray, yaw: float, bottom: float) -> np.ndarray:
    """Metric pose (4, 4) T_camera_object of an object standing at ``position`` (3,) on the
    plane, turned by ``yaw`` about the plane normal; ``bottom`` is its lowest object-frame y."""
    pose = np.eye(4)
    pose[:3, :3] = support.plane.frame() @ rotation_about_y(yaw)
    pose[:3, 3] = position - bottom * np.asarray(support.plane.normal)
    return pose


def plane_point(support: Support, pixel: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Where the ray of pixel (row, column) meets the plane: (3,) camera frame, metres."""
    ray = np.array([(pixel[1] - intrinsics.cx) / intrinsics.fx,
                    (pixel[0] - intrinsics.cy) / intrinsics.fy, 1.0])
    normal = np.asarray(support.plane.normal)
    return ray * (-support.plane.offset / (normal @ ray))


def inside_image(points: np.ndarray, intrinsics: Intrinsics, margin: float = 1.0) -> bool:
    """Whether all (N, 3) camera-frame points are in front and project inside the image."""
    if (points[:, 2] <= 0.05).any():
        return False
    uv = project(points, intrinsics)
    return bool((uv[:, 0] >= margin).all() and (uv[:, 0] <= intrinsics.width - 1 - margin).all()
                and (uv[:, 1] >= margin).all()
                and (uv[:, 1] <= intrinsics.height - 1 - margin).all())


def on_support(spec: ObjectSpec, pose: np.ndarray, support: Support,
               intrinsics: Intrinsics) -> bool:
    """Whether the footprint outline projects onto support pixels (and inside the image)."""
    outline = transform_points(pose, spec.footprint)
    if not inside_image(outline, intrinsics):
        return False
    uv = np.round(project(outline, intrinsics)).astype(int)
    return bool(support.mask[uv[:, 1], uv[:, 0]].all())


def clear_of_clutter(spec: ObjectSpec, pose: np.ndarray, support: Support) -> bool:
    """Whether no real object stands within the footprint circle (plus a margin)."""
    if not len(support.occupied):
        return True
    centre = support.plane.to_plane_coords(pose[None, :3, 3])[0]
    gap, _ = support.occupied_tree.query(centre)
    return bool(gap > spec.radius + CLUTTER_MARGIN)


class Placer:
    """Samples valid poses for a set of objects on one background.

    Parameters
    ----------
    specs
        The objects of the scene.
    support, intrinsics
        Where they may stand and the camera.
    tries
        Pose samples per object before giving up.
    """

    def __init__(self, specs: list[ObjectSpec], support: Support, intrinsics: Intrinsics,
                 tries: int):
        self.specs, self.support, self.intrinsics, self.tries = specs, support, intrinsics, tries
        self._objects = [fcl.CollisionObject(s.geometry, fcl.Transform()) for s in specs]

    def collides(self, index: int, pose: np.ndarray, poses: list[np.ndarray | None]) -> bool:
        """Whether object ``index`` at ``pose`` intersects any other placed object."""
        centre = pose[:3, 3]
        self._objects[index].setTransform(fcl.Transform(pose[:3, :3], pose[:3, 3]))
        for other, other_pose in enumerate(poses):
            if other == index or other_pose is None:
                continue
            reach = self.specs[index].radius + self.specs[other].radius
            if np.linalg.norm(other_pose[:3, 3] - centre) > reach + abs(
                    self.specs[index].bottom) + abs(self.specs[other].bottom):
                continue  # bounding spheres apart
            self._objects[other].setTransform(fcl.Transform(other_pose[:3, :3],
                                                            other_pose[:3, 3]))
            if fcl.collide(self._objects[index], self._objects[other], fcl.CollisionRequest(),
                           fcl.CollisionResult()):
                return True
        return False

    def place(self, index: int, poses: list[np.ndarray | None],
              rng: np.random.Generator) -> np.ndarray | None:
        """A valid pose for object ``index`` given the others' ``poses``, or ``None``."""
        spec = self.specs[index]
        pixels = self.support.pixels
        if not len(pixels):
            return None
        for _ in range(self.tries):
            position = plane_point(self.support, pixels[rng.integers(len(pixels))],
                                   self.intrinsics)
            pose = upright_pose(self.support, position, rng.uniform(0.0, 2 * np.pi),
                                spec.bottom)
            if (inside_image(transform_points(pose, spec.corners), self.intrinsics)
                    and on_support(spec, pose, self.support, self.intrinsics)
                    and clear_of_clutter(spec, pose, self.support)
                    and not self.collides(index, pose, poses)):
                return pose
        return None

    def place_all(self, rng: np.random.Generator, names: list[str], fewest: int = 1,
                  layouts: int = 3) -> tuple[list[np.ndarray | None], list[str]]:
        """Poses for the objects (largest footprint placed first), starting the whole layout
        again up to ``layouts`` times while an object finds no room; the layout placing the
        most objects is kept, the others' poses ``None``.

        Returns the poses and a warning per object left out.

        Raises
        ------
        PlacementError
            No layout placed ``fewest`` objects in ``tries`` samples each (the table is too
            small or too cluttered).
        """
        order = sorted(range(len(self.specs)), key=lambda i: -self.specs[i].radius)
        best: list[np.ndarray | None] = [None] * len(self.specs)
        for _ in range(layouts):
            poses: list[np.ndarray | None] = [None] * len(self.specs)
            for index in order:
                poses[index] = self.place(index, poses, rng)
            if sum(p is not None for p in poses) > sum(p is not None for p in best):
                best = poses
            if all(p is not None for p in best):
                break
        placed = sum(p is not None for p in best)
        if placed < fewest:
            raise PlacementError(
                f"could place only {placed} of {len(self.specs)} objects on the support region "
                f"({layouts} layouts of up to {self.tries} tries per object; at least {fewest} "
                "wanted): the table is too small or too cluttered for them")
        left_out = [f"{names[i]} left out: no room on the support region in {layouts} layouts"
                    for i, pose in enumerate(best) if pose is None]
        return best, left_out
