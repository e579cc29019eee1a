"""Pictures of the grasp stages: a gripper, the best grasps on an object, a graspness heat map.

Matplotlib with the Agg backend (:mod:`kgdata.report` selects it); PNGs written atomically.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles
from kgdata.grasp.gripper import GripperGeometry
from kgdata.io.atomic import write_bytes
from kgdata.report import plt

#: Orthographic views: (title, horizontal axis, vertical axis).
_VIEWS = (("front (x right, y up)", 0, 1), ("top (x right, z down)", 0, 2))


def _save(figure, path: Path) -> Path:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90, metadata={"Software": None})
    plt.close(figure)
    write_bytes(path, buffer.getvalue())
    return Path(path)


def gripper_figure(path: Path, geometry: GripperGeometry) -> Path:
    """The gripper at its largest opening in the grasp frame: x-y, x-z and y-z projections."""
    from matplotlib.collections import PolyCollection

    mesh = geometry.surface(geometry.max_width)
    triangles = np.asarray(mesh.triangles)
    figure, axes = plt.subplots(1, 3, figsize=(11, 3.8))
    for ax, (title, h, v) in zip(axes, (("side: x approach, y closing", 0, 1),
                                        ("x approach, z height", 0, 2),
                                        ("front: y closing, z height", 1, 2)), strict=True):
        ax.add_collection(PolyCollection(triangles[:, :, [h, v]], facecolor=(0.3, 0.5, 0.8, 0.15),
                                         edgecolor=(0.2, 0.3, 0.5, 0.4), linewidths=0.3))
        for box in geometry.solids:
            corners, alpha = box.corners()
            corners[:, 1] += alpha * geometry.max_width / 2.0
            lo, hi = corners.min(axis=0), corners.max(axis=0)
            ax.add_patch(plt.Rectangle((lo[h], lo[v]), hi[h] - lo[h], hi[v] - lo[v], fill=False,
                                       edgecolor="tab:red", linewidth=0.8, linestyle="--"))
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=6)
    figure.suptitle(f"{geometry.name}: opening {geometry.max_width * 1000:.0f} mm, fingertips "
                    "at x = 0 (dashed: collision boxes)", fontsize=9)
    figure.tight_layout()
    return _save(figure, path)


def best_grasps_figure(path: Path, surface_points: np.ndarray, points: np.ndarray,
                       best: np.ndarray, grid: dict, geometry: GripperGeometry,
                       title: str) -> Path:
    """The best collision-free grasps drawn as gripper outlines over the object's points.

    Parameters
    ----------
    surface_points
        (N, 3) object points (m).
    points
        (Np, 3) grasp points.
    best
        (K, 6) rows ``[point, view, angle, depth index, width, mu]``.
    grid
        ``views``, ``angles``, ``depths`` of the labels.
    """
    rotations = grasp_rotations(fibonacci_views(grid["views"]), inplane_angles(grid["angles"]))
    pad_lo, pad_hi = geometry.inner.x
    figure, axes = plt.subplots(1, 2, figsize=(8, 4.2))
    colours = plt.get_cmap("viridis_r")
    for ax, (view_title, h, v) in zip(axes, _VIEWS, strict=True):
        ax.scatter(surface_points[:, h], surface_points[:, v], s=0.5, c="0.6", linewidths=0)
        for i, view, angle, depth, width, mu in best:
            rotation = rotations[int(view), int(angle)]
            d = grid["depths"][int(depth)]
            local = np.array([[d + pad_hi, width / 2, 0], [d + pad_lo, width / 2, 0],
                              [d + pad_lo, -width / 2, 0], [d + pad_hi, -width / 2, 0]])
            stem = np.array([[d + pad_lo, 0, 0], [d + pad_lo - 0.02, 0, 0]])
            colour = colours(float(mu))
            for line in (local, stem):
                world = points[int(i)] + line @ rotation.T
                ax.plot(world[:, h], world[:, v], color=colour, linewidth=1.0)
        ax.set_aspect("equal")
        ax.set_title(view_title, fontsize=8)
        ax.tick_params(labelsize=6)
        if v == 2:
            ax.invert_yaxis()
    figure.suptitle(title, fontsize=9)
    figure.tight_layout()
    return _save(figure, path)


def graspness_figure(path: Path, color: np.ndarray, graspness_map: np.ndarray,
                     title: str) -> Path:
    """Graspness heat map (NaN transparent) over an (H, W, 3) uint8 RGB image."""
    height, width = graspness_map.shape
    figure, ax = plt.subplots(figsize=(width / 100 + 1.2, height / 100 + 0.4))
    ax.imshow(color)
    shown = ax.imshow(np.ma.masked_invalid(graspness_map), cmap="inferno", vmin=0.0,
                      vmax=max(float(np.nanmax(graspness_map)) if np.isfinite(
                          graspness_map).any() else 1.0, 1e-3), alpha=0.75)
    figure.colorbar(shown, ax=ax, fraction=0.035, pad=0.02, label="graspness")
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)
    figure.tight_layout()
    return _save(figure, path)
