"""The pyrender passes, with one offscreen renderer and one scene reused across frames.

Headless OpenGL through EGL (Mesa llvmpipe on a CPU, the NVIDIA driver on a GPU): the platform
is chosen here, before pyrender is first imported, unless ``PYOPENGL_PLATFORM`` is already set.

The pyrender world frame is the OpenCV camera frame of the frame being rendered, so object
poses ``T_camera_object`` go into the scene unchanged; :func:`opengl_camera_pose` is the one
place where OpenCV and OpenGL camera axes meet. Two rasterisations per frame, both flat and
unlit (pyrender's lit PBR shader costs ~5x a flat pass on llvmpipe):

- ``instances``: pyrender's segmentation pass (no multisampling): object index + 1 per pixel
  and the depth of the surface at the pixel centre;
- ``normals``: vertex colours = (object-frame vertex normal + 1) / 2, 4x multisampled, RGBA
  over a transparent background (premultiplied: alpha is the silhouette coverage).

Shading with randomised lights and materials is computed from the normal pass
(:mod:`kgdata.render.shading`); the NOCS map exactly from the instance pass
(:func:`kgdata.render.composite.nocs_map`): a vertex-colour NOCS pass through pyrender's
multisampled framebuffer would blend every silhouette pixel with the clear colour.
"""

from __future__ import annotations

import os

import numpy as np
import trimesh

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
import pyrender  # noqa: E402

from kgdata.render.camera import Intrinsics  # noqa: E402

#: OpenCV camera axes (x right, y down, z forward) -> OpenGL camera axes (x right, y up, z back).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
_Z_NEAR, _Z_FAR = 0.05, 20.0
_FLAT = pyrender.RenderFlags.FLAT | pyrender.RenderFlags.RGBA
_SEG = pyrender.RenderFlags.SEG


def opengl_camera_pose(world_from_camera_cv: np.ndarray) -> np.ndarray:
    """pyrender camera-node pose (4, 4) of a camera whose OpenCV pose in the world is given."""
    return world_from_camera_cv @ _CV_TO_GL


def render_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh as the passes draw it: two-sided and coloured by its normals.

    Every face is added again with reversed winding (pyrender's segmentation pass culls back
    faces whatever the flags, which would open holes where the inside of an open mesh, a
    scanned bowl, faces the camera); vertex colours are (vertex normal + 1) / 2, uint8 RGBA,
    taken from the original one-sided mesh.
    """
    normals = np.asarray(mesh.vertex_normals)
    colors = np.clip(np.round((normals + 1.0) * 127.5), 0, 255).astype(np.uint8)
    faces = np.asarray(mesh.faces)
    doubled = trimesh.Trimesh(mesh.vertices, np.vstack([faces, faces[:, ::-1]]), process=False)
    doubled.visual = trimesh.visual.ColorVisuals(
        doubled, vertex_colors=np.column_stack([colors, np.full(len(colors), 255, np.uint8)]))
    return doubled


class SceneRenderer:
    """An offscreen renderer and its scene, reused for every frame of every scene.

    Parameters
    ----------
    width, height
        Output size in pixels.
    """

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self._renderer = pyrender.OffscreenRenderer(width, height)
        self._scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0] * 3)
        self._camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=_Z_NEAR, zfar=_Z_FAR)
        self._scene.add(self._camera, pose=opengl_camera_pose(np.eye(4)))
        self._objects: list[pyrender.Node] = []
        self._material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0] * 4)

    def set_intrinsics(self, intrinsics: Intrinsics) -> None:
        """Use these OpenCV intrinsics (pyrender's principal point is in pixel-edge units)."""
        if (intrinsics.width, intrinsics.height) != (self.width, self.height):
            raise ValueError(f"intrinsics are for {intrinsics.width}x{intrinsics.height}, the "
                             f"renderer is {self.width}x{self.height}")
        self._camera.fx, self._camera.fy = intrinsics.fx, intrinsics.fy
        self._camera.cx, self._camera.cy = intrinsics.cx + 0.5, intrinsics.cy + 0.5

    def set_objects(self, meshes: list[trimesh.Trimesh]) -> None:
        """Replace the scene's objects: metric meshes in their object frames, uploaded once
        and then posed per frame (all hidden until posed)."""
        for node in self._objects:
            self._scene.remove_node(node)
        self._objects = []
        for mesh in meshes:
            node = pyrender.Node(mesh=pyrender.Mesh.from_trimesh(
                render_mesh(mesh), material=self._material, smooth=True), matrix=np.eye(4))
            node.mesh.is_visible = False
            self._scene.add_node(node)
            self._objects.append(node)

    def set_pose(self, index: int, pose: np.ndarray | None) -> None:
        """Pose object ``index`` (4, 4) T_camera_object, metric; ``None`` hides it."""
        node = self._objects[index]
        node.mesh.is_visible = pose is not None
        if pose is not None:
            node.matrix = pose

    def render_instances(self) -> tuple[np.ndarray, np.ndarray]:
        """Instance pass.

        Returns
        -------
        ids
            (H, W) uint8: object index + 1 per pixel, 0 where no object is.
        depth
            (H, W) float32 metres along the optical axis at pixel centres, 0 where no object.
        """
        seg_map = {node: [index + 1] * 3 for index, node in enumerate(self._objects)}
        ids, depth = self._renderer.render(self._scene, flags=_SEG, seg_node_map=seg_map)
        return np.ascontiguousarray(ids[..., 0]), depth

    def render_normals(self) -> np.ndarray:
        """Normal pass: (H, W, 4) uint8, RGB = (object-frame normal + 1)/2 premultiplied by
        alpha = silhouette coverage."""
        color, _ = self._renderer.render(self._scene, flags=_FLAT)
        return color

    def close(self) -> None:
        """Release the OpenGL context."""
        self._renderer.delete()
