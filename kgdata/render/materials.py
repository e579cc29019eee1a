"""Materials as the albedo pass draws them: one pyrender primitive per material.

The albedo pass is pyrender's flat shader: per pixel ``baseColorFactor · texture(uv) · vertex
colour``, textures sampled trilinearly from their mipmaps (pyrender generates them on upload)
with repeat wrap, 4x multisampled, premultiplied by coverage. Corners are not shared between
faces, so per-corner UVs and colours go in as they are. Materials are double-sided (the inside
of a bowl shows its glaze).
"""

from __future__ import annotations

import numpy as np
import pyrender
import trimesh

from kgdata.mesh.appearance import Appearance

_REPEAT, _LINEAR, _TRILINEAR = 10497, 9729, 9987


def area_weights(mesh: trimesh.Trimesh, appearance: Appearance) -> np.ndarray:
    """(M,) share of the surface area of each material."""
    areas = np.bincount(appearance.face_material, weights=mesh.area_faces,
                        minlength=len(appearance.materials))
    return areas / max(areas.sum(), 1e-12)


def surface_finish(mesh: trimesh.Trimesh, appearance: Appearance) -> tuple[float, float]:
    """Area-weighted (roughness, metallic) of the object (the shading is per object)."""
    weights = area_weights(mesh, appearance)
    roughness = float(sum(w * m.roughness for w, m in zip(weights, appearance.materials,
                                                            strict=True)))
    metallic = float(sum(w * m.metallic for w, m in zip(weights, appearance.materials,
                                                          strict=True)))
    return roughness, metallic


def albedo_mesh(mesh: trimesh.Trimesh, appearance: Appearance) -> pyrender.Mesh:
    """The pyrender mesh of the albedo pass.

    Parameters
    ----------
    mesh
        (V, 3) metric vertices in the object frame, (F, 3) faces aligned with ``appearance``.
    """
    corners = np.asarray(mesh.vertices, np.float32)[np.asarray(mesh.faces)]
    primitives = []
    for index, material in enumerate(appearance.materials):
        pick = appearance.face_material == index
        if not pick.any():
            continue
        positions = corners[pick].reshape(-1, 3)
        texcoords = colors = texture = None
        if material.texture is not None and appearance.uv is not None:
            uv = appearance.uv[pick].reshape(-1, 2)
            texcoords = np.nan_to_num(uv, nan=0.0).astype(np.float32)
            image = material.texture
            if image.shape[2] == 3:  # RGBA rows avoid OpenGL's 4-byte row alignment issue
                image = np.concatenate([image, np.full(image.shape[:2] + (1,), 255, np.uint8)],
                                       axis=2)
            texture = pyrender.Texture(
                source=np.ascontiguousarray(image), source_channels="RGBA",
                sampler=pyrender.Sampler(magFilter=_LINEAR, minFilter=_TRILINEAR,
                                         wrapS=_REPEAT, wrapT=_REPEAT))
        if appearance.colors is not None:
            colors = appearance.colors[pick].reshape(-1, 4).astype(np.float32) / 255.0
        factor = np.asarray(material.color, np.float64).copy()
        factor[3] = 1.0  # opacity is not modelled: the objects are opaque
        primitives.append(pyrender.Primitive(
            positions=positions, texcoord_0=texcoords, color_0=colors,
            material=pyrender.MetallicRoughnessMaterial(
                baseColorFactor=factor, baseColorTexture=texture, doubleSided=True,
                metallicFactor=material.metallic, roughnessFactor=material.roughness),
            mode=pyrender.constants.GLTF.TRIANGLES))
    return pyrender.Mesh(primitives)
