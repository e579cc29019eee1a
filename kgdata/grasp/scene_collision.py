"""Scene collision of gripper poses decided from distance bounds (the fast path's kernels).

First, per grasp point, a ball that holds every sweep's cylinder below, against the support
plane and each obstacle's bounding sphere; then per **sweep** (the consecutive poses at one
grasp point and approach axis: a candidate's angles, depths and openings at one view), one
bound: the cylinder about the axis that holds the gripper at every angle, opening and depth,
against the plane, each obstacle's bounding sphere and its distance field in four balls along
the axis. A sweep clear of the plane or of an obstacle skips that test for all its poses (in a
sparse frame, most).

Then for every pose left, in compiled loops (numba):

1. **Support plane**: the lowest convex-hull vertex of the gripper at the pose's opening and
   depth below the plane is a collision (exact, as :func:`~kgdata.grasp.collision.
   plane_collisions`). Its height is the least of a few affine functions of opening and depth
   per rotation (one per class of vertices that move alike), so bounds over every opening and
   depth come per rotation, and over every angle per approach axis: a sweep whose every
   rotation reaches below the plane is hit whole, most other poses are decided by their
   rotation's bounds (two loads), the rest by the affine functions; the vertices are summed
   one by one only for a height within a nanometre of the plane.
2. **Broad phase**: an obstacle whose bounding sphere misses the sphere around the gripper's
   boxes is not touched.
3. **Certificates** from the obstacle's :class:`~kgdata.mesh.distance_field.DistanceField`,
   whose bounds are rigorous: a box whose circumscribed sphere is farther from the obstacle's
   surface than its radius holds none of the surface; for a box gripper (the boxes are the
   solid) a box whose inscribed sphere reaches the surface holds the nearest surface point, and
   a box whose centre lies inside the obstacle (an enclosed node of the field with no surface
   in between) crosses its surface, as the rest of the gripper is outside: both collisions.
   Boxes that neither clear nor hit are halved along their longest side, depth first, down to
   ``levels`` halvings.
4. **Exact test** of the boxes still open then (a millimetre or two across, by the surface)
   against the obstacle's triangles in their cells of a
   :class:`~kgdata.mesh.triangle_grid.TriangleGrid` (separating axes, Akenine-Moeller 2001).
   Mesh grippers' boxes only outline the parts, so for them only freedom is certified and the
   open pairs are left to FCL (:class:`~kgdata.grasp.collision.SceneCollider`).
5. **Witnesses**: each hit leaves a ball in the obstacle's frame that holds a point of its solid
   or its surface (the box centre found inside, the inscribed sphere reached, the exact test's
   box); a solid box of a later pose that holds one of the obstacle's last :data:`WITNESSES`
   balls is a hit without any lookup.
6. **Groups**: consecutive poses at one grasp point and rotation (a candidate's depths, each
   with its opening) share a test: once one of them is clear of an obstacle, the boxes swept
   over the others' openings and depths are tested; clear, they clear all of them.

Every decision is implied by the geometry, so the flags equal the exact FCL test's: the
gripper's surface meets the obstacle's surface exactly when the solid boxes meet it, unless a
whole obstacle lies inside a finger (then only the fast path reports the collision).
"""

from __future__ import annotations

import numba
import numpy as np

from kgdata.compiled import listen

listen()  # count this process's compilations of the kernels below

FREE, HIT, UNKNOWN = 0, 1, -1
#: Hits remembered per obstacle (their witness balls decide later poses at no field lookup).
WITNESSES = 8


@numba.njit(cache=True, inline="always")
def _field_bounds(values, origin, spacing, slack_low, slack_high, low, high, scale,
                  px, py, pz):
    nx, ny, nz = values.shape
    inverse = 1.0 / spacing
    # any node gives valid bounds (the distance is 1-Lipschitz): the nearest, clipped
    ix = min(max(int(np.floor((px - origin[0]) * inverse + 0.5)), 0), nx - 1)
    iy = min(max(int(np.floor((py - origin[1]) * inverse + 0.5)), 0), ny - 1)
    iz = min(max(int(np.floor((pz - origin[2]) * inverse + 0.5)), 0), nz - 1)
    dx = px - (origin[0] + ix * spacing)
    dy = py - (origin[1] + iy * spacing)
    dz = pz - (origin[2] + iz * spacing)
    away = np.sqrt(dx * dx + dy * dy + dz * dz)
    signed = values[ix, iy, iz]
    value = abs(signed) * scale
    ox = max(max(low[0] - px, px - high[0]), 0.0)
    oy = max(max(low[1] - py, py - high[1]), 0.0)
    oz = max(max(low[2] - pz, pz - high[2]), 0.0)
    lower = value - slack_low - away
    if ox > 0.0 or oy > 0.0 or oz > 0.0:  # off the surface's bounds: their distance bounds too
        lower = max(lower, np.sqrt(ox * ox + oy * oy + oz * oz))
    lower -= 1e-6 * scale
    # inside: the node is enclosed and no surface lies between it and the point
    inside = signed < 0 and value - slack_low - away - 1e-6 * scale > 0.0
    return lower, value + slack_high + away + 1e-6 * scale, inside


@numba.njit(cache=True, inline="always")
def _separated(lo, hi, r):
    return lo > r or hi < -r


@numba.njit(cache=True)
def _triangle_box_overlap(hx, hy, hz, v0, v1, v2):
    """Does a triangle (3 vertices, box frame) meet the box |x| <= hx, |y| <= hy, |z| <= hz?

    The separating-axis test of Akenine-Moeller (2001): the box's three axes, the triangle's
    normal and the nine products of a box axis with an edge; touching counts as meeting.
    """
    for k, h in ((0, hx), (1, hy), (2, hz)):
        if min(v0[k], min(v1[k], v2[k])) > h or max(v0[k], max(v1[k], v2[k])) < -h:
            return False
    # the triangle's plane next: near a surface it is the axis that most often separates
    ax, ay, az = v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2]
    bx, by, bz = v2[0] - v1[0], v2[1] - v1[1], v2[2] - v1[2]
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    offset = nx * v0[0] + ny * v0[1] + nz * v0[2]
    if abs(offset) > hx * abs(nx) + hy * abs(ny) + hz * abs(nz):
        return False
    for e in range(3):
        a = v0 if e == 0 else (v1 if e == 1 else v2)
        b = v1 if e == 0 else (v2 if e == 1 else v0)
        ex, ey, ez = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        # x cross e = (0, -ez, ey)
        p0, p1, p2 = (-ez * v0[1] + ey * v0[2], -ez * v1[1] + ey * v1[2],
                      -ez * v2[1] + ey * v2[2])
        if _separated(min(p0, min(p1, p2)), max(p0, max(p1, p2)),
                      hy * abs(ez) + hz * abs(ey)):
            return False
        # y cross e = (ez, 0, -ex)
        p0, p1, p2 = (ez * v0[0] - ex * v0[2], ez * v1[0] - ex * v1[2],
                      ez * v2[0] - ex * v2[2])
        if _separated(min(p0, min(p1, p2)), max(p0, max(p1, p2)),
                      hx * abs(ez) + hz * abs(ex)):
            return False
        # z cross e = (-ey, ex, 0)
        p0, p1, p2 = (-ey * v0[0] + ex * v0[1], -ey * v1[0] + ex * v1[1],
                      -ey * v2[0] + ex * v2[1])
        if _separated(min(p0, min(p1, p2)), max(p0, max(p1, p2)),
                      hx * abs(ey) + hy * abs(ex)):
            return False
    return True


@numba.njit(cache=True)
def _box_meets_mesh(px, py, pz, hx, hy, hz, turn, vertices, faces, bounds, grid_origin,
                    grid_spacing, grid_shape, grid_start, grid_items, triangle, tested):
    """Exact: does the box (centre p, half extents h, axes the columns of ``turn``; obstacle
    frame) meet a triangle of the obstacle?"""
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    box_lo = np.empty(3)
    box_hi = np.empty(3)
    centre = (px, py, pz)
    for k in range(3):
        reach = abs(turn[k, 0]) * hx + abs(turn[k, 1]) * hy + abs(turn[k, 2]) * hz
        box_lo[k], box_hi[k] = centre[k] - reach, centre[k] + reach
        lo[k] = int(np.floor((box_lo[k] - grid_origin[k]) / grid_spacing))
        hi[k] = int(np.floor((box_hi[k] - grid_origin[k]) / grid_spacing))
        if hi[k] < 0 or lo[k] >= grid_shape[k]:
            return False
        lo[k] = max(lo[k], 0)
        hi[k] = min(hi[k], grid_shape[k] - 1)
    tested[-1] += 1
    stamp = tested[-1]
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            for k in range(lo[2], hi[2] + 1):
                cell = (i * grid_shape[1] + j) * grid_shape[2] + k
                for n in range(grid_start[cell], grid_start[cell + 1]):
                    t = grid_items[n]
                    if tested[t] == stamp:  # met in an earlier cell of this box
                        continue
                    tested[t] = stamp
                    if (bounds[t, 0] > box_hi[0] or bounds[t, 3] < box_lo[0]
                            or bounds[t, 1] > box_hi[1] or bounds[t, 4] < box_lo[1]
                            or bounds[t, 2] > box_hi[2] or bounds[t, 5] < box_lo[2]):
                        continue  # the triangle's bounds miss the box's: no test needed
                    face = faces[t]
                    for corner in range(3):
                        w = vertices[face[corner]]
                        dx, dy, dz = w[0] - px, w[1] - py, w[2] - pz
                        for axis in range(3):  # into the box frame: turn^T (w - p)
                            triangle[corner, axis] = (turn[0, axis] * dx + turn[1, axis] * dy
                                                      + turn[2, axis] * dz)
                    if _triangle_box_overlap(hx, hy, hz, triangle[0], triangle[1],
                                             triangle[2]):
                        return True
    return False


@numba.njit(cache=True, inline="always")
def _to_obstacle(turn, shift, cx, cy, cz):
    """A grasp-frame point in the obstacle's frame: shift + turn @ c."""
    return (shift[0] + turn[0, 0] * cx + turn[0, 1] * cy + turn[0, 2] * cz,
            shift[1] + turn[1, 0] * cx + turn[1, 1] * cy + turn[1, 2] * cz,
            shift[2] + turn[2, 0] * cx + turn[2, 1] * cy + turn[2, 2] * cz)


@numba.njit(cache=True, inline="always")
def _witness(witness, px, py, pz, radius):
    witness[0], witness[1], witness[2], witness[3] = px, py, pz, radius


@numba.njit(cache=True, inline="always")
def _box_state(values, origin, spacing, slack_low, slack_high, low, high, scale, turn, shift,
               solid, cx, cy, cz, hx, hy, hz, witness):
    """(state, lower bound) of a box (grasp frame): ``HIT``, ``FREE``, or ``UNKNOWN`` (open);
    a hit is written to ``witness``."""
    px, py, pz = _to_obstacle(turn, shift, cx, cy, cz)
    lower, upper, inside = _field_bounds(values, origin, spacing, slack_low, slack_high, low,
                                         high, scale, px, py, pz)
    if solid and (inside or upper <= min(hx, min(hy, hz))):
        # inside: p is a point of the solid; else the surface meets the ball (p, upper)
        _witness(witness, px, py, pz, 0.0 if inside else upper)
        return HIT, lower
    if lower > np.sqrt(hx * hx + hy * hy + hz * hz):
        return FREE, lower
    return UNKNOWN, lower


@numba.njit(cache=True)
def _pair_status(values, origin, spacing, slack_low, slack_high, low, high, scale,
                 turn, shift, centres, halves, levels, solid, stack, vertices, faces,
                 bounds, grid_origin, grid_spacing, grid_shape, grid_start, grid_items, corners,
                 tested, witness):
    """FREE/HIT/UNKNOWN of one pose against one obstacle (boxes in the grasp frame); with
    ``solid`` boxes, those still open at the last level are tested against the triangles. A hit
    leaves its witness (obstacle frame: a ball that holds a point of the solid or of its
    surface) in ``witness``.

    A box is classified when it is made; of two open halves the one nearer the surface is
    explored first, so a collision is found early."""
    top = 0
    for b in range(centres.shape[0]):
        state, lower = _box_state(values, origin, spacing, slack_low, slack_high, low, high,
                                  scale, turn, shift, solid, centres[b, 0], centres[b, 1],
                                  centres[b, 2], halves[b, 0], halves[b, 1], halves[b, 2], witness)
        if state == HIT:
            return HIT
        if state == UNKNOWN:
            for k in range(3):
                stack[top, k] = centres[b, k]
                stack[top, 3 + k] = halves[b, k]
            stack[top, 6] = 0
            top += 1
    unknown = False
    while top > 0:
        top -= 1
        cx, cy, cz = stack[top, 0], stack[top, 1], stack[top, 2]
        hx, hy, hz = stack[top, 3], stack[top, 4], stack[top, 5]
        level = stack[top, 6]
        if level >= levels:
            if solid:
                px, py, pz = _to_obstacle(turn, shift, cx, cy, cz)
                if _box_meets_mesh(px, py, pz, hx, hy, hz, turn, vertices, faces, bounds,
                                   grid_origin, grid_spacing, grid_shape, grid_start, grid_items,
                                   corners, tested):
                    _witness(witness, px, py, pz, np.sqrt(hx * hx + hy * hy + hz * hz))
                    return HIT
            else:
                unknown = True
            continue
        axis = 0 if hx >= hy and hx >= hz else (1 if hy >= hz else 2)
        half = (hx / 2.0 if axis == 0 else hx, hy / 2.0 if axis == 1 else hy,
                hz / 2.0 if axis == 2 else hz)
        step = half[axis]
        dx, dy, dz = (step if axis == 0 else 0.0), (step if axis == 1 else 0.0), \
            (step if axis == 2 else 0.0)
        low_state, low_lower = _box_state(values, origin, spacing, slack_low, slack_high, low,
                                          high, scale, turn, shift, solid, cx - dx, cy - dy,
                                          cz - dz, half[0], half[1], half[2], witness)
        if low_state == HIT:
            return HIT
        high_state, high_lower = _box_state(values, origin, spacing, slack_low, slack_high, low,
                                            high, scale, turn, shift, solid, cx + dx, cy + dy,
                                            cz + dz, half[0], half[1], half[2], witness)
        if high_state == HIT:
            return HIT
        # push the farther open half first: the nearer is popped, and explored, first
        for i in range(2):
            sign = -1.0 if (i == 0) == (low_lower >= high_lower) else 1.0
            if (low_state if sign < 0 else high_state) != UNKNOWN:
                continue
            stack[top, 0], stack[top, 1], stack[top, 2] = cx + sign * dx, cy + sign * dy, \
                cz + sign * dz
            stack[top, 3], stack[top, 4], stack[top, 5] = half[0], half[1], half[2]
            stack[top, 6] = level + 1
            top += 1
    return UNKNOWN if unknown else FREE


@numba.njit(cache=True)
def _holds_witness(witnesses, count, turn, shift, centres, halves):
    """Does a box (grasp frame: ``centres``, ``halves``) hold one of the ``count`` witness
    balls (obstacle frame; the obstacle -> grasp frame map is ``turn``, ``shift``)?"""
    for k in range(count):
        wx, wy, wz, r = witnesses[k, 0], witnesses[k, 1], witnesses[k, 2], witnesses[k, 3]
        dx, dy, dz = wx - shift[0], wy - shift[1], wz - shift[2]
        qx = turn[0, 0] * dx + turn[1, 0] * dy + turn[2, 0] * dz
        qy = turn[0, 1] * dx + turn[1, 1] * dy + turn[2, 1] * dz
        qz = turn[0, 2] * dx + turn[1, 2] * dy + turn[2, 2] * dz
        for b in range(centres.shape[0]):
            if (abs(qx - centres[b, 0]) + r <= halves[b, 0]
                    and abs(qy - centres[b, 1]) + r <= halves[b, 1]
                    and abs(qz - centres[b, 2]) + r <= halves[b, 2]):
                return True
    return False


@numba.njit(cache=True, inline="always")
def _boxes_over(boxes, w_lo, w_hi, d_lo, d_hi, centres, halves, mid):
    """The gripper's solid boxes (grasp frame) bounding it at every opening in [w_lo, w_hi]
    and depth in [d_lo, d_hi] (extents are affine in each, so their ends bound them):
    ``centres``, ``halves`` (B, 3) and the centre ``mid`` (3,) of their bounding box, filled;
    returns the radius of the sphere about ``mid`` that holds them."""
    radius = 0.0
    for k in range(3):
        lo, hi = np.inf, -np.inf
        for b in range(boxes.shape[0]):
            if k == 0:
                a, z = min(boxes[b, 0] + boxes[b, 2] * d_lo, boxes[b, 0] + boxes[b, 2] * d_hi), \
                    max(boxes[b, 1] + boxes[b, 3] * d_lo, boxes[b, 1] + boxes[b, 3] * d_hi)
            elif k == 1:
                a = min(boxes[b, 6] * w_lo, boxes[b, 6] * w_hi) / 2.0 + boxes[b, 4]
                z = max(boxes[b, 7] * w_lo, boxes[b, 7] * w_hi) / 2.0 + boxes[b, 5]
            else:
                a, z = boxes[b, 8], boxes[b, 9]
            centres[b, k], halves[b, k] = (a + z) / 2.0, (z - a) / 2.0
            lo, hi = min(lo, a), max(hi, z)
        mid[k] = (lo + hi) / 2.0
        radius += ((hi - lo) / 2.0) ** 2
    return np.sqrt(radius)


@numba.njit(cache=True, inline="always")
def _obstacle_map(pose, rot, org, turn, shift):
    """The grasp -> obstacle frame map, x_obstacle = shift + turn @ x_grasp (``turn``,
    ``shift`` filled), of a grasp frame (rotation ``rot``, origin ``org``; scene frame) and an
    obstacle at the 4x4 ``pose``."""
    for i in range(3):
        shift[i] = 0.0
        for j in range(3):
            shift[i] += pose[j, i] * (org[j] - pose[j, 3])
            acc = 0.0
            for k in range(3):
                acc += pose[k, i] * rot[k, j]
            turn[i, j] = acc


@numba.njit(cache=True, inline="always")
def _segment_gap(px, py, pz, ax, ay, az, x_lo, x_hi, cx, cy, cz):
    """Distance from the point c to the segment p + x a, x in [x_lo, x_hi] (a a unit vector)."""
    t = min(max((cx - px) * ax + (cy - py) * ay + (cz - pz) * az, x_lo), x_hi)
    dx, dy, dz = cx - (px + t * ax), cy - (py + t * ay), cz - (pz + t * az)
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@numba.njit(cache=True)
def _sweep_reach(boxes, hull, w_lo, w_hi, d_lo, d_hi, centres, halves, mid):
    """The cylinder about the approach axis (grasp frame x) holding the gripper's boxes and hull
    at every turn about that axis, opening in [w_lo, w_hi] and depth in [d_lo, d_hi]:
    ``(x_lo, x_hi, radius)``."""
    _boxes_over(boxes, w_lo, w_hi, d_lo, d_hi, centres, halves, mid)
    x_lo, x_hi, r2 = np.inf, -np.inf, 0.0
    for b in range(boxes.shape[0]):
        x_lo = min(x_lo, centres[b, 0] - halves[b, 0])
        x_hi = max(x_hi, centres[b, 0] + halves[b, 0])
        y = abs(centres[b, 1]) + halves[b, 1]
        z = abs(centres[b, 2]) + halves[b, 2]
        r2 = max(r2, y * y + z * z)
    for v in range(hull.shape[0]):
        for d in (d_lo, d_hi):
            x = hull[v, 0] + hull[v, 4] * d
            x_lo, x_hi = min(x_lo, x), max(x_hi, x)
        for w in (w_lo, w_hi):
            y = hull[v, 1] + hull[v, 3] * w / 2.0
            r2 = max(r2, y * y + hull[v, 2] * hull[v, 2])
    return x_lo, x_hi, np.sqrt(r2)


@numba.njit(cache=True)
def _axis_runs(rotations):
    """(R,) int64: the run of each row of a rotation table, consecutive rows with one approach
    axis (the first column) sharing one (a view's angles in the stage's tables)."""
    run = np.zeros(rotations.shape[0], np.int64)
    for r in range(1, rotations.shape[0]):
        same = rotations[r, 0, 0] == rotations[r - 1, 0, 0] \
            and rotations[r, 1, 0] == rotations[r - 1, 1, 0] \
            and rotations[r, 2, 0] == rotations[r - 1, 2, 0]
        run[r] = run[r - 1] + (0 if same else 1)
    return run


@numba.njit(cache=True)
def _sweeps(rotation_index, origin_index, axis_run, widths, depths):
    """The sweeps of C >= 1 poses, and the range of their openings and depths, in one pass:
    ``(start, w_lo, w_hi, d_lo, d_hi)``. ``start`` (S + 1,) int64 holds the sweeps' first
    poses, then C; sweep s is poses ``start[s]`` .. ``start[s + 1] - 1``, a run with one
    origin and rotations of one :func:`_axis_runs` run (one approach axis: a candidate's
    angles and depths at a view).

    Branch-free (a sweep is a few poses long): each pose writes the next free slot, which only
    a new sweep keeps."""
    n_poses = len(origin_index)
    start = np.empty(n_poses + 1, np.int64)
    n_sweeps = 0
    run_before, origin_before = -1, -1
    w_lo, w_hi, d_lo, d_hi = np.inf, -np.inf, np.inf, -np.inf
    for c in range(n_poses):
        run, origin = axis_run[rotation_index[c]], origin_index[c]
        start[n_sweeps] = c
        n_sweeps += (run != run_before) | (origin != origin_before)
        run_before, origin_before = run, origin
        w, d = widths[c], depths[c]
        w_lo, w_hi = (w if w < w_lo else w_lo), (w if w > w_hi else w_hi)
        d_lo, d_hi = (d if d < d_lo else d_lo), (d if d > d_hi else d_hi)
    start[n_sweeps] = n_poses
    return start[:n_sweeps + 1], w_lo, w_hi, d_lo, d_hi


@numba.njit(cache=True)
def _extent(values):
    """(lowest, highest) of a (C,) array; (inf, -inf) when empty."""
    lo, hi = np.inf, -np.inf
    for v in values:
        lo, hi = min(lo, v), max(hi, v)
    return lo, hi


@numba.njit(cache=True)
def _field(field_values, field_span, field_shape, m):
    """Obstacle m's (X, Y, Z) distance-field values, a view of their concatenation."""
    return field_values[field_span[m, 0]:field_span[m, 1]].reshape(
        (field_shape[m, 0], field_shape[m, 1], field_shape[m, 2]))


@numba.njit(cache=True)
def _clear_sweeps(rotations, rotation_index, origins, origin_index, sweep_start, x_lo, x_hi,
                  reach, plane, obstacle_poses, obstacle_spheres, field_values,
                  field_span, field_shape, field_origin, field_spacing, field_slack,
                  field_bounds, field_scale):
    """(S, M + 1) bool: sweep s clears obstacle m (m < M) or the plane (m = M; true when there
    is none), for a gripper held at every turn, opening and depth in the cylinder about the
    approach axis over [x_lo, x_hi] of radius ``reach`` (m, :func:`_sweep_reach`).

    First per grasp point o, for all its sweeps at once: every such cylinder lies in the ball
    about o of radius sqrt(max(x_lo^2, x_hi^2) + reach^2), which clears the plane when
    n.o + offset exceeds |n| times that radius, and an obstacle when its bounding sphere is
    farther. Then per sweep, the plane: the cylinder's lowest point, at the end lower along
    the normal n and ``reach`` out along n's part across the axis a, is
    base + min(x_lo n.a, x_hi n.a) - reach sqrt(|n|^2 - (n.a)^2) above it (base = n.o +
    offset). An obstacle: the axis segment is farther from its bounding sphere's centre than
    its radius plus ``reach``, or each of four balls covering the cylinder (centres on the
    axis at the quarters' middles, radius sqrt((quarter / 2)^2 + reach^2)) is farther from
    the surface than its radius (the field's lower bound); then no surface lies within the
    gripper (as the exact path, an obstacle wholly inside a swept gripper counts as clear)."""
    n_sweeps, n_obstacles = len(sweep_start) - 1, len(obstacle_poses)
    clear = np.zeros((n_sweeps, n_obstacles + 1), np.bool_)
    n2 = plane[0] * plane[0] + plane[1] * plane[1] + plane[2] * plane[2]
    balls = 4
    piece = (x_hi - x_lo) / balls
    ball = np.sqrt((piece / 2.0) ** 2 + reach * reach)
    around = np.sqrt(max(x_lo * x_lo, x_hi * x_hi) + reach * reach)
    turn, shift = np.empty((3, 3)), np.empty(3)
    point_clear = np.zeros(n_obstacles + 1, np.bool_)
    point = -1
    for s in range(n_sweeps):
        c = sweep_start[s]
        rot, org = rotations[rotation_index[c]], origins[origin_index[c]]
        base = plane[0] * org[0] + plane[1] * org[1] + plane[2] * org[2] + plane[3]
        if origin_index[c] != point:
            point = origin_index[c]
            point_clear[n_obstacles] = n2 == 0.0 or base > np.sqrt(n2) * around + 1e-9
            for m in range(n_obstacles):
                sphere = obstacle_spheres[m]
                gap = np.sqrt((org[0] - sphere[0]) ** 2 + (org[1] - sphere[1]) ** 2
                              + (org[2] - sphere[2]) ** 2)
                point_clear[m] = gap > around + sphere[3] + 1e-9
        ax, ay, az = rot[0, 0], rot[1, 0], rot[2, 0]
        if point_clear[n_obstacles]:
            clear[s, n_obstacles] = True
        else:
            along = plane[0] * ax + plane[1] * ay + plane[2] * az
            lowest = base + min(x_lo * along, x_hi * along) \
                - reach * np.sqrt(max(n2 - along * along, 0.0))
            clear[s, n_obstacles] = lowest > 1e-9
        for m in range(n_obstacles):
            if point_clear[m]:
                clear[s, m] = True
                continue
            sphere = obstacle_spheres[m]
            if _segment_gap(org[0], org[1], org[2], ax, ay, az, x_lo, x_hi, sphere[0],
                            sphere[1], sphere[2]) > reach + sphere[3] + 1e-9:
                clear[s, m] = True
                continue
            values = _field(field_values, field_span, field_shape, m)
            _obstacle_map(obstacle_poses[m], rot, org, turn, shift)
            clear[s, m] = True
            for k in range(balls):
                qx, qy, qz = _to_obstacle(turn, shift, x_lo + (k + 0.5) * piece, 0.0, 0.0)
                lower, _, _ = _field_bounds(values, field_origin[m], field_spacing[m],
                                            field_slack[m, 0], field_slack[m, 1],
                                            field_bounds[m, 0], field_bounds[m, 1],
                                            field_scale[m], qx, qy, qz)
                if not lower > ball + 1e-9:
                    clear[s, m] = False
                    break
    return clear


@numba.njit(cache=True)
def _hull_classes(hull):
    """The hull's vertices by how they move: (H,) int64 class of each vertex and (K, 2) the
    classes' (alpha, beta) (all the vertices of a class move alike with opening and depth)."""
    vertex_class = np.empty(hull.shape[0], np.int64)
    classes = np.empty((hull.shape[0], 2))
    n_classes = 0
    for v in range(hull.shape[0]):
        vertex_class[v] = n_classes
        for k in range(n_classes):
            if classes[k, 0] == hull[v, 3] and classes[k, 1] == hull[v, 4]:
                vertex_class[v] = k
                break
        if vertex_class[v] == n_classes:
            classes[n_classes, 0], classes[n_classes, 1] = hull[v, 3], hull[v, 4]
            n_classes += 1
    return vertex_class, classes[:n_classes]


@numba.njit(cache=True)
def _plane_terms(rotations, hull, vertex_class, classes, plane):
    """(R, K, 3): per rotation and hull class, the height above the plane of the class's lowest
    vertex as an affine function of opening w and depth d, less the grasp point's height
    (n.o + offset): ``t0 + t1 d + t2 w``.

    Vertex v at (w, d) lies at (x_v + beta_v d, y_v + alpha_v w / 2, z_v) in the grasp frame,
    at height n.o + offset + l.(x_v, y_v, z_v) + l_x beta_v d + l_y alpha_v w / 2 with
    l = R^T n. The last two terms are the class's, so its lowest vertex is the one of least
    l.(x_v, y_v, z_v): t0 that least value, t1 = l_x beta, t2 = l_y alpha / 2."""
    terms = np.empty((rotations.shape[0], classes.shape[0], 3))
    for r in range(rotations.shape[0]):
        rot = rotations[r]
        lx = rot[0, 0] * plane[0] + rot[1, 0] * plane[1] + rot[2, 0] * plane[2]
        ly = rot[0, 1] * plane[0] + rot[1, 1] * plane[1] + rot[2, 1] * plane[2]
        lz = rot[0, 2] * plane[0] + rot[1, 2] * plane[1] + rot[2, 2] * plane[2]
        for k in range(classes.shape[0]):
            terms[r, k, 0] = np.inf
            terms[r, k, 1] = lx * classes[k, 1]
            terms[r, k, 2] = ly * classes[k, 0] / 2.0
        for v in range(hull.shape[0]):
            k = vertex_class[v]
            terms[r, k, 0] = min(terms[r, k, 0],
                                 lx * hull[v, 0] + ly * hull[v, 1] + lz * hull[v, 2])
    return terms


@numba.njit(cache=True, inline="always")
def _hull_below(hull, plane, rot, org, w, d, first):
    """(below, vertex): does a hull vertex of the gripper at opening w, depth d (grasp frame
    ``rot``, ``org``) lie below the plane, and which; vertex ``first`` is tried first. Each
    step of the sums rounds monotonically, so the answer does not depend on the order tried."""
    lx = rot[0, 0] * plane[0] + rot[1, 0] * plane[1] + rot[2, 0] * plane[2]
    ly = rot[0, 1] * plane[0] + rot[1, 1] * plane[1] + rot[2, 1] * plane[2]
    lz = rot[0, 2] * plane[0] + rot[1, 2] * plane[1] + rot[2, 2] * plane[2]
    a, b, e = org[0] * plane[0], org[1] * plane[1], org[2] * plane[2]
    n_hull = hull.shape[0]
    for i in range(n_hull):
        v = (first + i) % n_hull
        x = hull[v, 0] + hull[v, 4] * d
        y = hull[v, 1] + hull[v, 3] * w / 2.0
        if lx * x + ly * y + lz * hull[v, 2] + a + b + e + plane[3] < 0.0:
            return True, v
    return False, first


@numba.njit(cache=True)
def _plane_range(terms, w_lo, w_hi, d_lo, d_hi):
    """(R, 2): per rotation, bounds on the height of the hull's lowest vertex above the plane,
    less the grasp point's, at every opening in [w_lo, w_hi] and depth in [d_lo, d_hi].

    A class's height (:func:`_plane_terms`) is affine in (w, d), so its least and greatest
    over the box are at corners: t0 + min(t1 d_lo, t1 d_hi) + min(t2 w_lo, t2 w_hi) and the
    same with max. The lowest vertex is the least class, so it lies above the least of the
    classes' least (column 0) and, at every (w, d), below the least of their greatest
    (column 1): each class is below its own greatest there."""
    bounds = np.empty((terms.shape[0], 2))
    for r in range(terms.shape[0]):
        low, high = np.inf, np.inf
        for k in range(terms.shape[1]):
            t0, t1, t2 = terms[r, k, 0], terms[r, k, 1], terms[r, k, 2]
            low = min(low, t0 + min(t1 * d_lo, t1 * d_hi) + min(t2 * w_lo, t2 * w_hi))
            high = min(high, t0 + max(t1 * d_lo, t1 * d_hi) + max(t2 * w_lo, t2 * w_hi))
        bounds[r, 0], bounds[r, 1] = low, high
    return bounds


@numba.njit(cache=True)
def _run_range(bounds, axis_run):
    """(N, 2): per :func:`_axis_runs` run, the least of its rotations' lower bounds and the
    greatest of their upper bounds (``bounds`` (R, 2), :func:`_plane_range`): bounds for
    every turn, opening and depth about that axis."""
    ranges = np.empty((axis_run[-1] + 1, 2))
    ranges[:, 0], ranges[:, 1] = np.inf, -np.inf
    for r in range(len(axis_run)):
        ranges[axis_run[r], 0] = min(ranges[axis_run[r], 0], bounds[r, 0])
        ranges[axis_run[r], 1] = max(ranges[axis_run[r], 1], bounds[r, 1])
    return ranges


@numba.njit(cache=True)
def _plane_status(status, rotations, rotation_index, origins, origin_index, widths, depths,
                  w_lo, w_hi, d_lo, d_hi, hull, plane, axis_run, sweep_start, clear):
    """``status`` HIT for the poses whose gripper reaches below the plane (a hull vertex
    below it, as :func:`~kgdata.grasp.collision.plane_collisions`), in the sweeps not
    ``clear`` ((S,) bool) of it; all openings lie in [w_lo, w_hi], depths in [d_lo, d_hi].

    Per sweep, first the bounds of its axis over every turn in the table, opening and depth
    (:func:`_run_range`): all its poses clear the plane, or all reach below it. Else per
    pose the bounds of its rotation (:func:`_plane_range`, two loads), which decide most;
    then the lowest vertex's height as the least of the hull classes' affine terms
    (:func:`_plane_terms`). These and the per-vertex sums (:func:`_hull_below`) sum at most
    eight terms each at most T = |n|_1 (|o|_inf + E) + |offset| in size (E the hull's reach
    at the largest opening and depth), so each is within 8 T 2^-52 of its true value; a
    height farther than ``margin`` = 1e-9 (1 + T) from 0 is decided with the sign the sums
    give, the rest by the sums."""
    vertex_class, classes = _hull_classes(hull)
    terms = _plane_terms(rotations, hull, vertex_class, classes, plane)
    bounds = _plane_range(terms, w_lo, w_hi, d_lo, d_hi)
    ranges = _run_range(bounds, axis_run)
    reach = 0.0
    for v in range(hull.shape[0]):
        reach = max(reach, abs(hull[v, 0]) + abs(hull[v, 4]) * max(abs(d_lo), abs(d_hi))
                    + abs(hull[v, 1]) + abs(hull[v, 3]) * max(abs(w_lo), abs(w_hi)) / 2.0
                    + abs(hull[v, 2]))
    n1 = abs(plane[0]) + abs(plane[1]) + abs(plane[2])
    n_classes, first = classes.shape[0], 0
    for s in range(len(sweep_start) - 1):
        if clear[s]:
            continue
        begin, stop = sweep_start[s], sweep_start[s + 1]
        org = origins[origin_index[begin]]
        base = plane[0] * org[0] + plane[1] * org[1] + plane[2] * org[2] + plane[3]
        margin = 1e-9 * (1.0 + n1 * (max(abs(org[0]), max(abs(org[1]), abs(org[2]))) + reach)
                         + abs(plane[3]))
        run = axis_run[rotation_index[begin]]
        if base + ranges[run, 0] > margin:
            continue
        if base + ranges[run, 1] < -margin:
            status[begin:stop] = HIT
            continue
        for c in range(begin, stop):
            r = rotation_index[c]
            if base + bounds[r, 0] > margin:
                continue
            if base + bounds[r, 1] < -margin:
                status[c] = HIT
                continue
            w, d = widths[c], depths[c]
            low = np.inf
            for k in range(n_classes):
                low = min(low, terms[r, k, 0] + terms[r, k, 1] * d + terms[r, k, 2] * w)
            low += base
            if low < -margin:
                status[c] = HIT
            elif low <= margin:  # within rounding of the plane: the vertices' own sums
                below, first = _hull_below(hull, plane, rotations[r], org, w, d, first)
                if below:
                    status[c] = HIT


@numba.njit(cache=True)
def _obstacle_status(status, pair, m, rotations, rotation_index, origins, origin_index, widths,
                     depths, boxes, sweep_start, clear, pose, sphere, values,
                     origin, spacing, slack_low, slack_high, low, high, scale, vertices, faces,
                     bounds, cells_origin, cells_spacing, cells_shape, cells_start, cells_items,
                     levels, solid):
    """``pair[:, m]`` of the poses not yet hit in the sweeps not ``clear`` ((S,) bool) of
    obstacle m (at the 4x4 ``pose``, bounding sphere ``sphere`` (4,), its field and grid
    given), and ``status`` HIT where it hits, UNKNOWN where the exact test must decide (a hit
    by a later obstacle overrides it)."""
    n_boxes = boxes.shape[0]
    stack = np.empty((n_boxes + 2 * levels + 2, 7))
    corners = np.empty((3, 3))
    centres, halves, mid = np.empty((n_boxes, 3)), np.empty((n_boxes, 3)), np.empty(3)
    swept_centres, swept_halves, swept_mid = np.empty((n_boxes, 3)), np.empty((n_boxes, 3)), \
        np.empty(3)
    turn, shift = np.empty((3, 3)), np.empty(3)
    found = np.empty(4)
    # per triangle the last exact test that looked at it (the last entry counts the tests)
    tested = np.zeros(len(faces) + 1, np.int64)
    # the last WITNESSES hits (x, y, z, r in the obstacle's frame): a ball holding a point of
    # its solid or surface; a solid box of a later pose that holds the ball is a hit
    witnesses = np.zeros((WITNESSES, 4))
    known = 0
    for s in range(len(sweep_start) - 1):
        if clear[s]:
            continue
        first, stop = sweep_start[s], sweep_start[s + 1]
        while first < stop:  # group by group: poses with one rotation (a candidate's depths)
            end = first + 1
            while end < stop and rotation_index[end] == rotation_index[first]:
                end += 1
            # once a pose of a group is clear of the obstacle, the boxes swept over the
            # openings and depths of the rest of the group are tried, once: clear, they clear
            # all of them
            tried = False
            for c in range(first, end):
                if status[c] == HIT:
                    continue
                rot, org = rotations[rotation_index[c]], origins[origin_index[c]]
                w, d = widths[c], depths[c]
                radius = _boxes_over(boxes, w, w, d, d, centres, halves, mid)
                gap = 0.0
                for k in range(3):
                    gap += (org[k] + rot[k, 0] * mid[0] + rot[k, 1] * mid[1]
                            + rot[k, 2] * mid[2] - sphere[k]) ** 2
                if np.sqrt(gap) >= radius + sphere[3]:
                    continue
                _obstacle_map(pose, rot, org, turn, shift)
                # the sphere around all boxes first: most far pairs end here
                sx, sy, sz = _to_obstacle(turn, shift, mid[0], mid[1], mid[2])
                lower, _, _ = _field_bounds(values, origin, spacing, slack_low, slack_high, low,
                                            high, scale, sx, sy, sz)
                if lower > radius:
                    continue
                if _holds_witness(witnesses, min(known, WITNESSES), turn, shift, centres,
                                  halves):
                    pair[c, m] = HIT
                    status[c] = HIT
                    continue
                result = _pair_status(values, origin, spacing, slack_low, slack_high, low,
                                      high, scale, turn, shift, centres, halves, levels, solid,
                                      stack, vertices, faces, bounds, cells_origin,
                                      cells_spacing, cells_shape, cells_start, cells_items,
                                      corners, tested, found)
                pair[c, m] = result
                if result == HIT:
                    if solid:  # only solid boxes' hits hold a point of the obstacle
                        witnesses[known % WITNESSES] = found
                        known += 1
                    status[c] = HIT
                elif result == UNKNOWN:
                    status[c] = UNKNOWN
                elif end - c > 2 and not tried:
                    tried = True
                    w_lo, w_hi = _extent(widths[c + 1:end])
                    d_lo, d_hi = _extent(depths[c + 1:end])
                    _boxes_over(boxes, w_lo, w_hi, d_lo, d_hi, swept_centres, swept_halves,
                                swept_mid)
                    swept = _pair_status(values, origin, spacing, slack_low, slack_high, low,
                                         high, scale, turn, shift, swept_centres, swept_halves,
                                         levels, solid, stack, vertices, faces, bounds,
                                         cells_origin, cells_spacing, cells_shape, cells_start,
                                         cells_items, corners, tested, found)
                    if swept == FREE:
                        break
                    if swept == HIT and solid:  # says nothing of a pose; the witness holds
                        witnesses[known % WITNESSES] = found  # a point of the obstacle
                        known += 1
            first = end


@numba.njit(cache=True)
def _nearest_first(clear):
    """(M,) int64: the obstacles by how many sweeps are not ``clear`` ((S, M) bool) of them,
    most first (ties in index order)."""
    near = np.zeros(clear.shape[1], np.int64)
    for s in range(clear.shape[0]):
        for m in range(clear.shape[1]):
            near[m] -= not clear[s, m]
    return np.argsort(near, kind="mergesort")


@numba.njit(cache=True)
def scene_status(rotations, rotation_index, origins, origin_index, widths, depths, boxes, hull,
                 plane, obstacle_poses, obstacle_spheres, field_values, field_span, field_shape,
                 field_origin, field_spacing, field_slack, field_bounds, field_scale,
                 mesh_vertices, vertex_span, mesh_faces, mesh_bounds, face_span, grid_origin,
                 grid_spacing, grid_shape, grid_start, cell_span, grid_items, item_span,
                 levels, solid):
    """Collision status of C poses against a plane and M obstacles.

    Parameters
    ----------
    rotations, rotation_index, origins, origin_index, widths, depths
        Poses (scene frame, m): pose c is rotation ``rotations[rotation_index[c]]`` ((R, 3, 3)
        table, (C,) indices) at origin ``origins[origin_index[c]]`` ((P, 3), (C,)), opening
        ``widths[c]`` and depth ``depths[c]`` ((C,) each, already as tested: the exact path's
        rounding); the tables are indexed rather than gathered per pose.
    boxes
        (B, 10) per box: x0, x1, beta0, beta1, y0, y1, alpha0, alpha1, z0, z1
        (:class:`~kgdata.grasp.gripper.Box`).
    hull
        (H, 5): x, y, z, alpha, beta of the gripper's convex-hull vertices.
    plane
        (4,) normal and offset; a zero normal means no plane.
    obstacle_poses, obstacle_spheres
        (M, 4, 4) obstacle -> scene; (M, 4) bounding sphere centre (scene) and radius.
    field_values, field_span, field_shape, field_origin, field_spacing, field_slack,
    field_bounds, field_scale
        The obstacles' fields (:class:`~kgdata.grasp.collision.ObstacleArrays`): obstacle m's
        (X, Y, Z) float32 values are ``field_values[field_span[m, 0]:field_span[m, 1]]``
        ((M, 2) spans into the concatenation) shaped ``field_shape[m]`` ((M, 3)); (M, 3)
        origins, (M,) spacings, (M, 2) slack low/high, (M, 2, 3) surface bounds, (M,) value
        scales.
    mesh_vertices, vertex_span, mesh_faces, mesh_bounds, face_span, grid_origin,
    grid_spacing, grid_shape, grid_start, cell_span, grid_items, item_span
        Their triangle grids (:class:`~kgdata.mesh.triangle_grid.TriangleGrid`), concatenated
        the same way (``vertex_span`` rows of the (V, 3) vertices, ``face_span`` of the (F, 3)
        int32 faces, indices into the obstacle's own vertices, and their (F, 6) bounds,
        ``cell_span`` of the int64 cell offsets, ``item_span`` of the int32 items; (M, 3),
        (M,), (M, 3)), for the exact test of a solid gripper's boxes left open by the bounds.
    levels, solid
        Halvings of the boxes before the exact test; whether the boxes are the gripper's solid
        (else the pairs the bounds leave open are ``UNKNOWN``).

    Returns
    -------
    (C,) int8 status per pose and (C, M) int8 status per pose and obstacle (``UNKNOWN``
    where the exact test must decide; the pose is not a collision yet; 0 where untested: the
    obstacles are taken in :func:`_nearest_first` order and a pose's stop at its first hit).

    Sweeps (:func:`_sweeps`): consecutive poses at one grasp point and one approach axis (a
    candidate's angles and depths at a view) lie in one cylinder about that axis
    (:func:`_sweep_reach`, for the openings and depths of all C poses). A sweep whose
    cylinder clears the plane or an obstacle (:func:`_clear_sweeps`) is free of it: one
    bound per (point, view) decides all its poses, none is looked at.
    """
    n_poses, n_obstacles = len(origin_index), len(obstacle_poses)
    status = np.zeros(n_poses, np.int8)
    pair = np.zeros((n_poses, n_obstacles), np.int8)
    if n_poses == 0:
        return status, pair
    axis_run = _axis_runs(rotations)
    sweep_start, w_lo, w_hi, d_lo, d_hi = _sweeps(rotation_index, origin_index, axis_run,
                                                  widths, depths)
    n_boxes = boxes.shape[0]
    x_lo, x_hi, reach = _sweep_reach(boxes, hull, w_lo, w_hi, d_lo, d_hi,
                                     np.empty((n_boxes, 3)), np.empty((n_boxes, 3)),
                                     np.empty(3))
    clear = _clear_sweeps(rotations, rotation_index, origins, origin_index, sweep_start,
                          x_lo, x_hi, reach, plane, obstacle_poses,
                          obstacle_spheres, field_values, field_span, field_shape, field_origin,
                          field_spacing, field_slack, field_bounds, field_scale)
    _plane_status(status, rotations, rotation_index, origins, origin_index, widths, depths,
                  w_lo, w_hi, d_lo, d_hi, hull, plane, axis_run, sweep_start,
                  clear[:, n_obstacles])
    # obstacle by obstacle (its arrays taken out of the concatenations once), each pose tested
    # until its first hit; the obstacles nearest most sweeps first, so fewer poses are proved
    # free of one obstacle only to hit the next (the flags do not depend on the order)
    for m in _nearest_first(clear[:, :n_obstacles]):
        _obstacle_status(
            status, pair, m, rotations, rotation_index, origins, origin_index, widths, depths,
            boxes, sweep_start, clear[:, m], obstacle_poses[m],
            obstacle_spheres[m], _field(field_values, field_span, field_shape, m),
            field_origin[m], field_spacing[m], field_slack[m, 0], field_slack[m, 1],
            field_bounds[m, 0], field_bounds[m, 1], field_scale[m],
            mesh_vertices[vertex_span[m, 0]:vertex_span[m, 1]],
            mesh_faces[face_span[m, 0]:face_span[m, 1]],
            mesh_bounds[face_span[m, 0]:face_span[m, 1]], grid_origin[m], grid_spacing[m],
            grid_shape[m], grid_start[cell_span[m, 0]:cell_span[m, 1]],
            grid_items[item_span[m, 0]:item_span[m, 1]], levels, solid)
    return status, pair
