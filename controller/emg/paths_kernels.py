"""The compiled kernels of ``controller.emg.paths`` (section 6.1.2, eq. 6.1): OpenSim's sphere and
cylinder wrapping, the lengths of DAS4's path elements at one posture, the moving bodies' poses
from the device's joints, and the muscles' weighted lengths at one device posture (the EMG mode's
per-tick call). The geometry they read and the Python API are in ``paths``."""

from __future__ import annotations

import math

import numpy as np

from controller import jit

PS_NEUTRAL_RAD = 1.5  # DAS4's PS_y at the device's q5 = 0 (mid-range of 0 .. 3 rad)
SPHERE, CYLINDER = 0, 1
MAX_POINTS, MAX_WRAPS = 4, 2


@jit.inline
def wrap_sphere(p1, p2, radius):
    """Points (3,) in the sphere's frame: (wrapped, length). Wraps where the segment crosses the
    sphere (neither point inside): the shortest path around it, two tangents and a great arc."""
    d1 = math.sqrt(p1[0] * p1[0] + p1[1] * p1[1] + p1[2] * p1[2])
    d2 = math.sqrt(p2[0] * p2[0] + p2[1] * p2[1] + p2[2] * p2[2])
    s0, s1, s2 = p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]
    straight = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    if d1 <= radius or d2 <= radius or straight == 0.0:
        return False, straight
    t = -(p1[0] * s0 + p1[1] * s1 + p1[2] * s2) / (straight * straight)
    t = min(max(t, 0.0), 1.0)
    c0, c1, c2 = p1[0] + t * s0, p1[1] + t * s1, p1[2] + t * s2
    if c0 * c0 + c1 * c1 + c2 * c2 >= radius * radius:
        return False, straight
    cos12 = min(max((p1[0] * p2[0] + p1[1] * p2[1] + p1[2] * p2[2]) / (d1 * d2), -1.0), 1.0)
    arc = math.acos(cos12) - math.acos(radius / d1) - math.acos(radius / d2)
    if arc <= 0.0:
        return False, straight
    return True, math.sqrt(d1 * d1 - radius * radius) + math.sqrt(d2 * d2 - radius * radius) + radius * arc


@jit.inline
def wrap_cylinder(p1, p2, radius, axis, sign):
    """Points (3,) in the cylinder's frame (axis z): (wrapped, length). ``axis`` -1: wraps where the
    segment crosses it; 0 or 1 (x or y, ``sign`` +-1): the path must pass on that side, so it also
    wraps where it would pass on the other (OpenSim's quadrant rules). The length is the geodesic's:
    tangent, arc, tangent in the cross-section, one straight line unrolled."""
    s0, s1, s2 = p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]
    straight = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    d1 = math.sqrt(p1[0] * p1[0] + p1[1] * p1[1])
    d2 = math.sqrt(p2[0] * p2[0] + p2[1] * p2[1])
    if d1 <= radius or d2 <= radius:
        return False, straight
    ss = s0 * s0 + s1 * s1
    t = -(p1[0] * s0 + p1[1] * s1) / ss if ss > 0.0 else 0.0
    tc = min(max(t, 0.0), 1.0)
    n0, n1 = p1[0] + tc * s0, p1[1] + tc * s1
    crosses = n0 * n0 + n1 * n1 < radius * radius and 0.0 < t < 1.0
    th1, th2 = math.atan2(p1[1], p1[0]), math.atan2(p2[1], p2[0])
    a1, a2 = math.acos(radius / d1), math.acos(radius / d2)
    two_pi = 2.0 * math.pi
    ccw = ((th2 - a2) - (th1 + a1)) % two_pi  # the arc going counter-clockwise, in [0, 2 pi)
    cw = ((th1 - a1) - (th2 + a2)) % two_pi
    if axis < 0:
        if not crosses:
            return False, straight
        arc = min(ccw, cw)
    else:
        c1 = p1[axis] * sign > 0.0
        c2 = p2[axis] * sign > 0.0
        line = (p1[axis] + t * (s0 if axis == 0 else s1)) * sign > 0.0  # the line's closest point to the axis
        if (c1 or c2) and not crosses and not (c1 != c2 and not line):
            return False, straight
        m_ccw, m_cw = th1 + a1 + 0.5 * ccw, th1 - a1 - 0.5 * cw  # the arcs' midpoints on the constrained side?
        on_ccw = (math.cos(m_ccw) if axis == 0 else math.sin(m_ccw)) * sign > 0.0
        on_cw = (math.cos(m_cw) if axis == 0 else math.sin(m_cw)) * sign > 0.0
        arc = min(ccw, cw) if on_ccw and on_cw else (ccw if on_ccw else cw)
    planar = math.sqrt(d1 * d1 - radius * radius) + math.sqrt(d2 * d2 - radius * radius) + radius * arc
    return True, math.sqrt(planar * planar + s2 * s2)


# ---------------------------------------------------------------- the kernel
@jit.kernel
def element_lengths_kernel(poses, point_body, point_xyz, element_points, element_wraps, wrap_body, wrap_rot,
                           wrap_pos, wrap_radius, wrap_kind, wrap_axis, wrap_sign, out) -> None:
    """Each element's muscle-tendon length (E,) for body poses (6, 3, 4) [R | p] in the thorax."""
    pts = np.empty((MAX_POINTS, 3))
    seg = np.empty(MAX_POINTS)
    taken = np.zeros(MAX_POINTS, dtype=np.bool_)
    a = np.empty(3)
    b = np.empty(3)
    for e in range(element_points.shape[0]):
        first, end = element_points[e, 0], element_points[e, 1]
        n = end - first
        for k in range(n):
            body = point_body[first + k]
            for i in range(3):
                pts[k, i] = poses[body, i, 3] + poses[body, i, 0] * point_xyz[first + k, 0] \
                    + poses[body, i, 1] * point_xyz[first + k, 1] + poses[body, i, 2] * point_xyz[first + k, 2]
        for k in range(n - 1):
            d0, d1, d2 = pts[k + 1, 0] - pts[k, 0], pts[k + 1, 1] - pts[k, 1], pts[k + 1, 2] - pts[k, 2]
            seg[k] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            taken[k] = False
        for slot in range(element_wraps.shape[1]):
            w = element_wraps[e, slot]
            if w < 0:
                continue
            body = wrap_body[w]
            # the wrap's frame in the thorax: R = R_body R_w, o = p_body + R_body p_w
            rw = np.empty((3, 3))
            ow = np.empty(3)
            for i in range(3):
                ow[i] = poses[body, i, 3]
                for j in range(3):
                    ow[i] += poses[body, i, j] * wrap_pos[w, j]
                    acc = 0.0
                    for m in range(3):
                        acc += poses[body, i, m] * wrap_rot[w, m, j]
                    rw[i, j] = acc
            for k in range(n - 1):
                if taken[k]:
                    continue
                for j in range(3):  # a = R^T (p - o)
                    a[j] = rw[0, j] * (pts[k, 0] - ow[0]) + rw[1, j] * (pts[k, 1] - ow[1]) + rw[2, j] * (pts[k, 2] - ow[2])
                    b[j] = rw[0, j] * (pts[k + 1, 0] - ow[0]) + rw[1, j] * (pts[k + 1, 1] - ow[1]) \
                        + rw[2, j] * (pts[k + 1, 2] - ow[2])
                if wrap_kind[w] == SPHERE:
                    wrapped, length = wrap_sphere(a, b, wrap_radius[w])
                else:
                    wrapped, length = wrap_cylinder(a, b, wrap_radius[w], wrap_axis[w], wrap_sign[w])
                if wrapped:
                    seg[k] = length
                    taken[k] = True
                    break
        total = 0.0
        for k in range(n - 1):
            total += seg[k]
        out[e] = total


@jit.kernel
def moving_poses_kernel(fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, hum_in_scap, el, ps, poses) -> None:
    """Body poses (6, 3, 4): the fixed girdle, then the humerus turned by ``hum_in_scap`` about
    the glenohumeral centre, the ulna by ``el`` about the elbow's axis, the radius by ``ps``."""
    for b in range(3):
        for i in range(3):
            for j in range(4):
                poses[b, i, j] = fixed[b, i, j]
    turn = np.empty((3, 3))
    for i in range(3):  # humerus: R = R_scap H
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += fixed[2, i, m] * hum_in_scap[m, j]
            poses[3, i, j] = acc
        poses[3, i, 3] = gh_origin[i]
    _rodrigues(el_axis, el, turn)
    _child(poses, 3, 4, hu_offset, turn)
    _rodrigues(ps_axis, ps, turn)
    _child(poses, 4, 5, ur_offset, turn)


@jit.inline
def _rodrigues(k, angle, out):
    s, c = math.sin(angle), math.cos(angle)
    v = 1.0 - c
    out[0, 0], out[0, 1], out[0, 2] = c + k[0] * k[0] * v, k[0] * k[1] * v - k[2] * s, k[0] * k[2] * v + k[1] * s
    out[1, 0], out[1, 1], out[1, 2] = k[1] * k[0] * v + k[2] * s, c + k[1] * k[1] * v, k[1] * k[2] * v - k[0] * s
    out[2, 0], out[2, 1], out[2, 2] = k[2] * k[0] * v - k[1] * s, k[2] * k[1] * v + k[0] * s, c + k[2] * k[2] * v


@jit.inline
def _child(poses, parent, child, offset, turn):
    for i in range(3):
        poses[child, i, 3] = poses[parent, i, 3]
        for m in range(3):
            poses[child, i, 3] += poses[parent, i, m] * offset[m]
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += poses[parent, i, m] * turn[m, j]
            poses[child, i, j] = acc


@jit.kernel
def batch_kernel(fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, hum, el, ps, point_body, point_xyz,
                 element_points, element_wraps, wrap_body, wrap_rot, wrap_pos, wrap_radius, wrap_kind, wrap_axis,
                 wrap_sign, out) -> None:
    """Element lengths (N, E) for N postures: humerus rotations in the scapula (N, 3, 3), elbow and
    forearm angles (N,)."""
    poses = np.empty((6, 3, 4))
    for i in range(hum.shape[0]):
        moving_poses_kernel(fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, hum[i], el[i], ps[i], poses)
        element_lengths_kernel(poses, point_body, point_xyz, element_points, element_wraps, wrap_body, wrap_rot,
                               wrap_pos, wrap_radius, wrap_kind, wrap_axis, wrap_sign, out[i])


@jit.kernel
def group_lengths_kernel(q, m1, m2, axes, fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, point_body,
                         point_xyz, element_points, element_wraps, wrap_body, wrap_rot, wrap_pos, wrap_radius, wrap_kind,
                         wrap_axis, wrap_sign, weights, poses, elements, turn, hum, out) -> None:
    """``lengths`` for one device posture q (>= 5,) into out (7,): the humerus M1 R_device(q) M2
    (``device_coordinates``), the poses, the elements, their weighted means."""
    for i in range(3):
        for j in range(3):
            hum[i, j] = m1[i, j]
    for k in range(3):  # hum <- hum Rod(axis_k, q_k)
        _rodrigues(axes[k], q[k], turn)
        for i in range(3):
            r0, r1, r2 = hum[i, 0], hum[i, 1], hum[i, 2]
            for j in range(3):
                poses[0, 0, j] = r0 * turn[0, j] + r1 * turn[1, j] + r2 * turn[2, j]
            for j in range(3):
                hum[i, j] = poses[0, 0, j]
    for i in range(3):
        r0, r1, r2 = hum[i, 0], hum[i, 1], hum[i, 2]
        for j in range(3):
            turn[i, j] = r0 * m2[0, j] + r1 * m2[1, j] + r2 * m2[2, j]
    moving_poses_kernel(fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, turn, q[3], PS_NEUTRAL_RAD + q[4],
                        poses)
    element_lengths_kernel(poses, point_body, point_xyz, element_points, element_wraps, wrap_body, wrap_rot, wrap_pos,
                           wrap_radius, wrap_kind, wrap_axis, wrap_sign, elements)
    for m in range(weights.shape[0]):
        acc = 0.0
        for e in range(weights.shape[1]):
            acc += weights[m, e] * elements[e]
        out[m] = acc
