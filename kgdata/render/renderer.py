"""The pyrender passes, with one offscreen renderer and one scene reused across frames.

Headless OpenGL through EGL (Mesa llvmpipe on a CPU, the NVIDIA driver on a GPU): the platform
is chosen here, before pyrender is first imported, unless ``PYOPENGL_PLATFORM`` is already set.

The pyrender world frame is the OpenCV camera frame of the frame being rendered, so object
poses ``T_camera_object`` go into the scene unchanged; :func:`opengl_camera_pose` is the one
place where OpenCV and OpenGL camera axes meet. Two rasterisations per frame, both flat and
unlit (pyrender's lit PBR shader costs ~5x a flat pass on llvmpipe):

- ``instances``: pyrender's segmentation pass (no multisampling): object index + 1 per pixel
  and the depth of the surface at the pixel centre, the labels' one geometry pass (the mask,
  the depth and the NOCS map all come from it);
- ``normals``: vertex colours = (object-frame vertex normal + 1) / 2, 4x multisampled, RGBA
  over a transparent background (premultiplied: alpha is the silhouette coverage).

and, when objects have appearances, a third:

- ``albedo``: pyrender's flat shader over the materials of :mod:`kgdata.render.materials`
  (textures trilinearly mipmapped), 4x multisampled, premultiplied RGBA;

and, for shadows, a depth-only pass from an orthographic camera looking along the sun
(:meth:`SceneRenderer.render_light_depth`, at its own resolution: the viewport is resized for
it and back).

Read-back: pyrender resolves and reads the colour and the depth buffer after every pass and
linearises the depth for a perspective camera. None of the passes needs all of that, so
:func:`read_only_what_is_needed` hooks the read-back of pyrender 0.1.45's
``Renderer._read_main_framebuffer`` (the one place it does this): the colour passes read
their resolved colour only, the light pass its raw window depth (orthographic), and the
instance pass (:func:`read_labels`) its depth, then the colour resolved and one channel read
over the box of the pixels the depth shows covered only, the depth linearised on those pixels
only: pyrender's own ids and depths, pixel for pixel (``tests/render/test_renderer.py``).

Shading with randomised lights and materials is computed from the normal and albedo passes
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
from OpenGL import GL  # noqa: E402

from kgdata.mesh.appearance import Appearance  # noqa: E402
from kgdata.render.camera import Intrinsics  # noqa: E402
from kgdata.render.materials import albedo_mesh  # noqa: E402

#: OpenCV camera axes (x right, y down, z forward) -> OpenGL camera axes (x right, y up, z back).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
_Z_NEAR, _Z_FAR = 0.05, 20.0
#: Render-flag bits pyrender does not use: read back the colour only / the window depth only /
#: the labels (:func:`read_labels`).
_COLOR_ONLY, _WINDOW_DEPTH, _LABELS = 1 << 20, 1 << 21, 1 << 22
_FLAT = pyrender.RenderFlags.FLAT | pyrender.RenderFlags.RGBA | _COLOR_ONLY
_SEG = pyrender.RenderFlags.SEG | _LABELS
_DEPTH = pyrender.RenderFlags.DEPTH_ONLY | _WINDOW_DEPTH


def opengl_camera_pose(world_from_camera_cv: np.ndarray) -> np.ndarray:
    """pyrender camera-node pose (4, 4) of a camera whose OpenCV pose in the world is given."""
    return world_from_camera_cv @ _CV_TO_GL


def read_only_what_is_needed(offscreen: pyrender.OffscreenRenderer) -> None:
    """Make ``offscreen`` read back only the buffer a pass asks for.

    With ``_COLOR_ONLY`` in the flags a pass returns ``(color, None)``: (H, W, 4) uint8 RGBA,
    the multisampled colour resolved as pyrender resolves it, no depth resolved or read; with
    ``_WINDOW_DEPTH`` it returns the (H, W) float32 window depth in [0, 1] (1 = nothing),
    not linearised; with ``_LABELS`` (a pass without multisampling: ``SEG``) it returns
    :func:`read_labels`' ``(red, depth)``. Other passes go through pyrender's read unchanged.
    """
    inner = offscreen._renderer
    read_both = inner._read_main_framebuffer

    def read(scene, flags):
        if flags & _LABELS:
            camera = scene.main_camera_node.camera
            return read_labels(inner._main_fb_ms, inner._main_fb, *inner._main_fb_dims,
                               camera.znear, camera.zfar)
        if not flags & (_COLOR_ONLY | _WINDOW_DEPTH):
            return read_both(scene, flags)
        width, height = inner._main_fb_dims
        buffer_bit, filter_, form, dtype, channels = (
            (GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, 4)
            if flags & _COLOR_ONLY else
            (GL.GL_DEPTH_BUFFER_BIT, GL.GL_NEAREST, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT, 1))
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, inner._main_fb_ms)
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, inner._main_fb)
        GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, buffer_bit, filter_)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, inner._main_fb)
        data = GL.glReadPixels(0, 0, width, height, form, dtype)
        image = np.frombuffer(data, np.uint8 if channels == 4 else np.float32)
        image = image.reshape((height, width, 4) if channels == 4 else (height, width))[::-1]
        return (image, None) if channels == 4 else image

    inner._read_main_framebuffer = read


def read_labels(multisampled: int, resolved: int, width: int, height: int, near: float,
                far: float) -> tuple[np.ndarray, np.ndarray]:
    """The red channel and the linear depth of a pass drawn without multisampling.

    ``multisampled`` and ``resolved``: pyrender's framebuffers (4x, drawn into, and single
    sample, read from), ``width`` x ``height`` pixels. The depth is resolved and read, then
    the colour is resolved and its red channel read only over the box of the pixels drawn
    (window depth < 1: nothing is drawn elsewhere, the clear colour's red is 0).

    Returns (H, W) uint8 red (rows top first) and (H, W) float32 depth (m) along the optical
    axis, ``2 n f / (f + n − d (f − n))`` of the window depth mapped to ``d`` in [−1, 1], for
    a perspective camera with clip planes ``near``, ``far`` (m), in pyrender's float32
    arithmetic, on the drawn pixels only; 0 elsewhere.
    """
    GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, multisampled)
    GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, resolved)
    GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, GL.GL_DEPTH_BUFFER_BIT,
                         GL.GL_NEAREST)
    GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, resolved)
    window = GL.glReadPixels(0, 0, width, height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
    window = np.frombuffer(window, np.float32).reshape(height, width)  # rows bottom first
    drawn = window != 1.0
    red = np.zeros((height, width), np.uint8)
    depth = np.zeros((height, width), np.float32)
    if drawn.any():
        rows, cols = np.flatnonzero(drawn.any(axis=1)), np.flatnonzero(drawn.any(axis=0))
        y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, multisampled)
        GL.glBlitFramebuffer(x0, y0, x1, y1, x0, y0, x1, y1, GL.GL_COLOR_BUFFER_BIT,
                             GL.GL_LINEAR)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, resolved)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        box = GL.glReadPixels(x0, y0, x1 - x0, y1 - y0, GL.GL_RED, GL.GL_UNSIGNED_BYTE)
        red[y0:y1, x0:x1] = np.frombuffer(box, np.uint8).reshape(y1 - y0, x1 - x0)
        ndc = 2.0 * window[drawn] - 1.0
        depth[drawn] = (2.0 * near * far) / (far + near - ndc * (far - near))
    return red[::-1].copy(), depth[::-1].copy()


def rasterise_in_the_worker_thread() -> None:
    """In a worker process, make Mesa's llvmpipe rasterise in the thread that draws
    (``LP_NUM_THREADS=0``, read when the first context is made), unless it is set already.

    kgdata runs a worker per core, so llvmpipe's own threads (one per core by default) only
    contend with the other workers: 2 render workers on 2 cores ran 9.9 frames/s with them,
    10.7 with one each (``bench/render.py``, 300 frames); with none, the passes cost 6 % less
    CPU again than with one (59.3 against 62.9 ms a frame, alternated 3 times), the hand-over
    to the rasteriser thread and back saved, and draw the same pixels. A single process
    (``--workers 1``) keeps llvmpipe's threads. GPU drivers ignore the variable.
    """
    import multiprocessing

    if multiprocessing.parent_process() is not None:
        os.environ.setdefault("LP_NUM_THREADS", "0")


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
        rasterise_in_the_worker_thread()
        self._renderer = pyrender.OffscreenRenderer(width, height)
        read_only_what_is_needed(self._renderer)
        self._scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0] * 3)
        self._camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=_Z_NEAR, zfar=_Z_FAR)
        self._scene.add(self._camera, pose=opengl_camera_pose(np.eye(4)))
        self._camera_node = self._scene.main_camera_node
        self._light_camera = pyrender.OrthographicCamera(1.0, 1.0, znear=0.01, zfar=10.0)
        self._light_node = self._scene.add(self._light_camera, pose=np.eye(4))
        self._scene.main_camera_node = self._camera_node
        self._objects: list[pyrender.Node] = []
        self._albedo: list[pyrender.Node | None] = []
        self._material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[1.0] * 4)

    def set_intrinsics(self, intrinsics: Intrinsics) -> None:
        """Use these OpenCV intrinsics (pyrender's principal point is in pixel-edge units)."""
        if (intrinsics.width, intrinsics.height) != (self.width, self.height):
            raise ValueError(f"intrinsics are for {intrinsics.width}x{intrinsics.height}, the "
                             f"renderer is {self.width}x{self.height}")
        self._camera.fx, self._camera.fy = intrinsics.fx, intrinsics.fy
        self._camera.cx, self._camera.cy = intrinsics.cx + 0.5, intrinsics.cy + 0.5

    def set_objects(self, meshes: list[trimesh.Trimesh],
                    appearances: list[Appearance] | None = None) -> None:
        """Replace the scene's objects: metric meshes in their object frames, uploaded once
        and then posed per frame (all hidden until posed); ``appearances`` (aligned with each
        mesh's faces) add the albedo pass."""
        for node in self._objects + [n for n in self._albedo if n is not None]:
            self._scene.remove_node(node)
        self._objects, self._albedo = [], []
        for index, mesh in enumerate(meshes):
            node = pyrender.Node(mesh=pyrender.Mesh.from_trimesh(
                render_mesh(mesh), material=self._material, smooth=True), matrix=np.eye(4))
            node.mesh.is_visible = False
            self._scene.add_node(node)
            self._objects.append(node)
            albedo = None
            if appearances is not None:
                albedo = pyrender.Node(mesh=albedo_mesh(mesh, appearances[index]),
                                       matrix=np.eye(4))
                albedo.mesh.is_visible = False
                self._scene.add_node(albedo)
            self._albedo.append(albedo)

    def set_pose(self, index: int, pose: np.ndarray | None) -> None:
        """Pose object ``index`` (4, 4) T_camera_object, metric; ``None`` hides it."""
        for node in (self._objects[index], self._albedo[index]):
            if node is None:
                continue
            node.mesh.is_visible = pose is not None
            if pose is not None:
                node.matrix = pose

    def _showing(self, nodes: list[pyrender.Node | None], hidden: list[pyrender.Node | None]):
        """Visibility for one pass: ``hidden`` nodes off, ``nodes`` as posed; returns a
        function restoring it."""
        states = [(n, n.mesh.is_visible) for n in hidden if n is not None]
        shown = [(n, bool(o.mesh.is_visible)) for n, o in zip(nodes, self._objects, strict=True)
                 if n is not None]
        for node, _ in states:
            node.mesh.is_visible = False
        for node, visible in shown:
            node.mesh.is_visible = visible

        def restore() -> None:
            for node, visible in states:
                node.mesh.is_visible = visible
        return restore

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
        return self._renderer.render(self._scene, flags=_SEG, seg_node_map=seg_map)

    def _flat_pass(self, nodes: list[pyrender.Node | None], hidden: list[pyrender.Node | None],
                   window: tuple[int, int, int, int] | None) -> np.ndarray:
        """A flat RGBA pass of ``nodes`` over the image, or over the pixel ``window`` (y0, x0,
        y1, x1) of it only (the viewport shrunk to it, the principal point moved with it)."""
        restore = self._showing(nodes, hidden)
        camera, renderer = self._camera, self._renderer
        principal = camera.cx, camera.cy
        if window is not None:
            y0, x0, y1, x1 = window
            renderer.viewport_width, renderer.viewport_height = x1 - x0, y1 - y0
            camera.cx, camera.cy = principal[0] - x0, principal[1] - y0
        try:
            color, _ = renderer.render(self._scene, flags=_FLAT)
        finally:
            restore()
            camera.cx, camera.cy = principal
            renderer.viewport_width, renderer.viewport_height = self.width, self.height
        return color

    def render_normals(self, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Normal pass: (H, W, 4) uint8, RGB = (object-frame normal + 1)/2 premultiplied by
        alpha = silhouette coverage; over the pixels ``window`` (y0, x0, y1, x1) only when
        given ((y1 − y0, x1 − x0, 4))."""
        return self._flat_pass(self._objects, self._albedo, window)

    def render_albedo(self, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """Albedo pass: (H, W, 4) uint8, RGB = material colour x texture x vertex colour
        (display values) premultiplied by alpha = coverage; ``window`` as for
        :meth:`render_normals`. Needs appearances."""
        if any(node is None for node in self._albedo):
            raise ValueError("set_objects was given no appearances: no albedo pass")
        return self._flat_pass(self._albedo, self._objects, window)

    def render_light_depth(self, light_from_camera: np.ndarray, half_width: float,
                           half_height: float, near: float, far: float,
                           size: tuple[int, int] | None = None) -> np.ndarray:
        """Depth of the objects seen along a directional light (orthographic).

        Parameters
        ----------
        light_from_camera
            (4, 4) rigid transform from the (OpenCV) camera frame to a light frame whose
            +z is the direction the light travels, x/y across it (OpenCV-like axes).
        half_width, half_height
            Half extents (m) of the light's view along its x and y.
        near, far
            Depth range (m) along +z.
        size
            (W, H) of the depth map in texels; default: the renderer's output size.

        Returns
        -------
        (H, W) float32 distance (m) along +z of the first surface, 0 where none; row r, column
        c sees light-frame ``x = (c + 0.5) / W · 2w − w``, ``y = (r + 0.5) / H · 2h − h``.
        """
        self._light_camera.xmag, self._light_camera.ymag = half_width, half_height
        self._light_camera.znear, self._light_camera.zfar = near, far
        self._scene.set_pose(self._light_node,
                             opengl_camera_pose(np.linalg.inv(light_from_camera)))
        self._scene.main_camera_node = self._light_node
        restore = self._showing(self._objects, self._albedo)
        if size is not None:
            self._renderer.viewport_width, self._renderer.viewport_height = size
        try:
            depth = self._renderer.render(self._scene, flags=_DEPTH)
        finally:
            restore()
            self._scene.main_camera_node = self._camera_node
            self._renderer.viewport_width, self._renderer.viewport_height = (self.width,
                                                                             self.height)
        # orthographic: the window depth is linear in the distance
        return np.where(depth < 1.0, near + depth * (far - near), 0.0).astype(np.float32)

    def close(self) -> None:
        """Release the OpenGL context."""
        self._renderer.delete()
