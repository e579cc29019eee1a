"""Pictures of the grasp stages: a gripper, the best grasps on an object, a graspness heat map.

Matplotlib with the Agg backend (:mod:`kgdata.figures` selects it); PNGs written atomically.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from kgdata.figures import plt
from kgdata.grasp.candidates import fibonacci_views, grasp_rotations, inplane_angles
from kgdata.grasp.gripper import GripperGeometry
from kgdata.io.atomic import write_bytes


def _save(figure, path: Path) -> Path:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90, metadata={"Software": None})
    plt.close(figure)
    write_bytes(path, buffer.getvalue())
    return Path(path)


def _draw_gripper(ax, geometry: GripperGeometry, width: float, depth: float, h: int, v: int,
                  colour, transform=None) -> None:
    """The gripper's surface at (width, depth) projected on grasp-frame axes (h, v)."""
    from matplotlib.collections import PolyCollection

    triangles = np.asarray(geometry.surface(width, depth).triangles)
    if transform is not None:
        triangles = transform(triangles)
    ax.add_collection(PolyCollection(triangles[:, :, [h, v]], facecolor=colour,
                                     edgecolor="none"))


def gripper_figure(path: Path, geometry: GripperGeometry, depth: float = 0.02) -> Path:
    """The gripper at its largest opening and ``depth`` in the grasp frame: three projections,
    the grasp point (origin) marked, the collision boxes dashed."""
    figure, axes = plt.subplots(1, 3, figsize=(11, 3.8))
    for ax, (title, h, v) in zip(axes, (("side: x approach, y closing", 0, 1),
                                        ("x approach, z height", 0, 2),
                                        ("front: y closing, z height", 1, 2)), strict=True):
        _draw_gripper(ax, geometry, geometry.max_width, depth, h, v, (0.3, 0.5, 0.8, 0.25))
        for box in (*geometry.solids, geometry.inner):
            lo, hi = box.bounds(geometry.max_width, depth)
            ax.add_patch(plt.Rectangle((lo[h], lo[v]), hi[h] - lo[h], hi[v] - lo[v], fill=False,
                                       edgecolor="tab:green" if box is geometry.inner
                                       else "tab:red", linewidth=0.8, linestyle="--"))
        ax.plot([0], [0], "k+", markersize=8)
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=6)
    figure.suptitle(f"{geometry.name}: opening {geometry.max_width * 1000:.0f} mm, depth "
                    f"{depth * 1000:.0f} mm; + grasp point (dashed red: solids, green: between "
                    f"the fingers; collision by {geometry.collision})", fontsize=9)
    figure.tight_layout()
    return _save(figure, path)


def nearest_point_image(across: np.ndarray, up: np.ndarray, depth: np.ndarray, lo: np.ndarray,
                        hi: np.ndarray, pixels: int = 240) -> np.ndarray:
    """Points (N,) at picture coordinates ``across``, ``up`` (m) inside the box ``lo``..``hi``
    (2,) as an image: per pixel the smallest ``depth`` of its points (the nearest one), NaN
    where there is none; ``pixels`` along the box's longer side, row 0 at the top.

    One image per panel costs a fraction of drawing each point as a marker (Agg strokes every
    marker, and layout asks each one for its extent)."""
    scale = (pixels - 1) / float(max(hi - lo))
    shape = (int((hi[1] - lo[1]) * scale) + 1, int((hi[0] - lo[0]) * scale) + 1)
    rows = np.clip(((hi[1] - up) * scale).astype(np.int64), 0, shape[0] - 1)
    cols = np.clip(((across - lo[0]) * scale).astype(np.int64), 0, shape[1] - 1)
    image = np.full(shape, np.inf)
    np.minimum.at(image, (rows, cols), depth)
    image[np.isinf(image)] = np.nan
    return image


def best_grasps_figure(path: Path, surface_points: np.ndarray, points: np.ndarray,
                       best: np.ndarray, grid: dict, geometry: GripperGeometry,
                       title: str) -> Path:
    """The best collision-free grasps, one panel each, with the gripper's true geometry.

    Each panel looks along the grasp's finger-height axis z, so the approach (x, up the panel)
    and the closing direction (y, across) both lie in the picture plane; the object's points
    are drawn in that grasp frame, nearer ones darker.

    Parameters
    ----------
    surface_points
        (N, 3) object points (m).
    points
        (Np, 3) grasp points.
    best
        (K, 6) rows ``[point, view, angle, depth index, width, mu]`` (over all depths).
    grid
        ``views``, ``angles``, ``depths`` of the labels.
    """
    rotations = grasp_rotations(fibonacci_views(grid["views"]), inplane_angles(grid["angles"]))
    count = max(1, len(best))
    columns = min(4, count)
    rows = int(np.ceil(count / columns))
    height = 2.8 * rows + 0.4  # inches
    figure, axes = plt.subplots(rows, columns, figsize=(2.6 * columns, height), squeeze=False)
    colours = plt.get_cmap("viridis_r")
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, (i, view, angle, depth, width, mu) in zip(axes.ravel(), best, strict=False):
        rotation = rotations[int(view), int(angle)]
        local = (surface_points - points[int(i)]) @ rotation  # grasp frame
        d = grid["depths"][int(depth)]
        hand = geometry.surface(float(width), d).vertices
        corners = np.vstack([local[:, [1, 0]], hand[:, [1, 0]]])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        lo, hi = lo - 0.04 * (hi - lo), hi + 0.04 * (hi - lo)
        ax.imshow(nearest_point_image(local[:, 1], local[:, 0], local[:, 2], lo, hi),
                  extent=(lo[0], hi[0], lo[1], hi[1]), cmap="Greys_r", interpolation="nearest",
                  vmin=float(local[:, 2].min()), vmax=float(local[:, 2].max()))
        _draw_gripper(ax, geometry, float(width), d, 1, 0, (*colours(float(mu))[:3], 0.45))
        ax.plot([0], [0], "r+", markersize=6)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        # a text, not a title: placing titles measures every axis (most of a figure's time)
        ax.text(0.5, 1.01, f"mu {mu:.1f}, depth {d * 1000:.0f} mm, width {width * 1000:.0f} mm",
                transform=ax.transAxes, ha="center", va="bottom", fontsize=7)
    figure.suptitle(title + "\n(each panel: closing across, approach up, + grasp point)",
                    fontsize=8)
    figure.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=1 - 0.85 / height,
                           wspace=0.08, hspace=0.3)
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
