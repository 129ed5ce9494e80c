"""The closed-form inverse kinematics (section 2.2, appendices C, D, F) as one compiled kernel,
so that task-space admittance can call it every tick (the tuple Python form cost ~95 us a call;
this one ~2 us). ``controller.kinematics.inverse`` is its Python face: it checks the input,
calls the kernel and turns its status into the documented exceptions.

The 3-vector helpers are ``controller.vec3``'s, compiled (``jit.inline``), on tuples. The corrections to the printed equations are listed in ``controller.kinematics``.
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
from controller import vec3 as v3

OK, OUT_OF_REACH, SINGULAR_REFERENCE, NO_INTERSECTION = 0, 1, 2, 3
REACH_TOL_M = 1e-9  # reach tolerance absorbed as rounding before a pose is out of reach


_add, _sub, _scale, _dot, _cross, _norm, _reject, _matvec, _mat_t_vec, _rotation, _matmul = (
    v3.add, v3.sub, v3.scale, v3.dot, v3.cross, v3.norm, v3.reject, v3.matvec, v3.mat_t_vec, v3.rotation, v3.matmul)


@jit.inline
def subproblem_one(w, point_r, p0, pd):
    """Appendix C, eq. C.2-C.4: the angle about unit axis ``w`` through ``point_r`` taking p0 to
    pd (0 when p0 lies on the axis)."""
    u = _reject(_sub(p0, point_r), w)
    v = _reject(_sub(pd, point_r), w)
    return math.atan2(_dot(w, _cross(u, v)), _dot(u, v))


@jit.inline
def subproblem_two(wi, wj, point_r, p0, pd, branch):
    """Appendix D, eq. D.2-D.7: (theta_i, theta_j, shortfall) with T_i T_j p0 = pd; ``branch``
    (+1 or -1) the sign of the root in eq. D.2. A slightly negative gamma (rounding at tangency)
    is taken as zero; shortfall > 0 (m): the two circles do not meet (the angles are then 0)."""
    u = _sub(p0, point_r)
    v = _sub(pd, point_r)
    wij = _dot(wi, wj)
    den = wij * wij - 1.0
    alpha = (wij * _dot(wj, u) - _dot(wi, v)) / den
    beta = (wij * _dot(wi, v) - _dot(wj, u)) / den
    c = _cross(wi, wj)
    uu = _dot(u, u)
    gamma = (uu - alpha * alpha - beta * beta - 2.0 * alpha * beta * wij) / _dot(c, c)
    if gamma < 0.0:
        if gamma < -1e-9 * uu:
            return 0.0, 0.0, math.sqrt(-gamma)
        gamma = 0.0
    s = branch * math.sqrt(gamma)
    pg = (alpha * wi[0] + beta * wj[0] + s * c[0] + point_r[0], alpha * wi[1] + beta * wj[1] + s * c[1] + point_r[1],
          alpha * wi[2] + beta * wj[2] + s * c[2] + point_r[2])
    return subproblem_one(wi, point_r, pg, pd), subproblem_one(wj, point_r, p0, pg), 0.0


@jit.inline
def _about(rot, point, p):
    """R (p - point) + point."""
    return _add(_matvec(rot, _sub(p, point)), point)


@jit.inline
def _row(a, i):
    return (a[i, 0], a[i, 1], a[i, 2])


@jit.kernel
def inverse_kernel(w, pts, tool0_inv, branch, lengths, tool_pose, phi, out, result) -> None:
    """Closed-form IK into ``out`` (7,) for ``tool_pose`` (4, 4) and swivel ``phi`` (rad).

    w (7, 3): joint axes at q = 0; pts (5, 3): shoulder, elbow0, wrist0, p7 (on axis 7, off axes
    5 and 6), p_th7 (off axis 7); tool0_inv (4, 4): the tool's pose at q = 0, inverted; branch
    (2,): the natural-arm signs of subproblem 2 for (theta 1, 2) and (theta 5, 6); lengths (2,):
    upper arm, forearm (m). ``result`` (2,): [status, metres]: OK; OUT_OF_REACH with the distance
    outside the shell; SINGULAR_REFERENCE (the shoulder-wrist line along joint 1's axis, eq. 1.2);
    NO_INTERSECTION with the shortfall of subproblem 2. ``out`` is written only on OK."""
    shoulder, elbow0, wrist0, p7, p_th7 = _row(pts, 0), _row(pts, 1), _row(pts, 2), _row(pts, 3), _row(pts, 4)
    w0, w1, w2, w3, w4, w5, w6 = (_row(w, 0), _row(w, 1), _row(w, 2), _row(w, 3), _row(w, 4), _row(w, 5),
                                  _row(w, 6))
    upper, lower = lengths[0], lengths[1]
    result[0], result[1] = OK, 0.0
    rd = (_row(tool_pose, 0), _row(tool_pose, 1), _row(tool_pose, 2))
    td = (tool_pose[0, 3], tool_pose[1, 3], tool_pose[2, 3])
    ri = (_row(tool0_inv, 0), _row(tool0_inv, 1), _row(tool0_inv, 2))
    ti = (tool0_inv[0, 3], tool0_inv[1, 3], tool0_inv[2, 3])
    # G = T1 ... T7 = g_d g_st^-1, as rotation rg and translation tg
    rg = _matmul(rd, ri)
    tg = _add(_matvec(rd, ti), td)
    wrist = _add(_matvec(rg, wrist0), tg)
    # the elbow circle (eq. 1.1-1.9, the cosine law of 1.8 corrected) and the reach
    r = _sub(wrist, shoulder)
    d = _norm(r)
    lo, hi = abs(upper - lower), upper + lower
    if d > hi + REACH_TOL_M or d < lo - REACH_TOL_M:
        result[0], result[1] = OUT_OF_REACH, (d - hi if d > hi else lo - d)
        return
    n = _scale(1.0 / d, r)
    u = _reject(w0, n)
    un = _norm(u)
    if un < 1e-9:
        result[0] = SINGULAR_REFERENCE
        return
    u = _scale(1.0 / un, u)
    v = _cross(n, u)
    cos_a = min(1.0, max(-1.0, (upper * upper + d * d - lower * lower) / (2.0 * upper * d)))
    sin_a = math.sqrt(1.0 - cos_a * cos_a)
    center = _add(shoulder, _scale(upper * cos_a, n))
    radius = upper * sin_a
    elbow = _add(center, _add(_scale(radius * math.cos(phi), u), _scale(radius * math.sin(phi), v)))
    # theta 4, eq. 2.8 (bottom sign): the elbow angle from the shoulder-wrist distance
    cos_e = min(1.0, max(-1.0, (lower * lower + upper * upper - d * d) / (2.0 * lower * upper)))
    th4 = math.pi - math.acos(cos_e)
    # theta 1, 2 from the elbow point, eq. 2.5 and appendix D
    th1, th2, short = subproblem_two(w0, w1, shoulder, elbow0, elbow, branch[0])
    if short > 0.0:
        result[0], result[1] = NO_INTERSECTION, short
        return
    r12 = _matmul(_rotation(w0, th1), _rotation(w1, th2))
    # theta 3, eq. 2.15: T3 T4 P_w0 = (T1 T2)^-1 P_w (joints 1-3 turn about the shoulder)
    r4 = _rotation(w3, th4)
    p0 = _about(r4, elbow0, wrist0)
    pd = _add(_mat_t_vec(r12, _sub(wrist, shoulder)), shoulder)
    off = _reject(_sub(p0, shoulder), w2)
    th3 = subproblem_one(w2, shoulder, p0, pd) if _dot(off, off) > 1e-24 else 0.0
    # theta 5, 6, eq. 2.19: T5 T6 P_7 = (T1..T4)^-1 G P_7: undo T1 T2 T3 about the shoulder, then T4 about the elbow
    r123 = _matmul(r12, _rotation(w2, th3))
    p = _add(_matvec(rg, p7), tg)
    p = _add(_mat_t_vec(r123, _sub(p, shoulder)), shoulder)
    pd56 = _add(_mat_t_vec(r4, _sub(p, elbow0)), elbow0)
    th5, th6, short = subproblem_two(w4, w5, wrist0, p7, pd56, branch[1])
    if short > 0.0:
        result[0], result[1] = NO_INTERSECTION, short
        return
    # theta 7, eq. 2.25: T7 P = (T1..T6)^-1 G P for a point P off axis 7
    r56 = _matmul(_rotation(w4, th5), _rotation(w5, th6))
    p = _add(_matvec(rg, p_th7), tg)
    p = _add(_mat_t_vec(r123, _sub(p, shoulder)), shoulder)
    pd7 = _add(_mat_t_vec(r4, _sub(p, elbow0)), elbow0)
    pd7 = _add(_mat_t_vec(r56, _sub(pd7, wrist0)), wrist0)
    th7 = subproblem_one(w6, wrist0, p_th7, pd7)
    out[0], out[1], out[2], out[3], out[4], out[5], out[6] = th1, th2, th3, th4, th5, th6, th7


class IkConsts:
    """An arm's constant arrays for ``inverse_kernel`` (derived once per arm)."""

    def __init__(self, a):
        from controller.kinematics import _consts

        c = _consts(a)
        self.w = jit.buffer(a.axes)
        self.pts = jit.buffer([c.shoulder, c.elbow0, c.wrist0, c.p7, c.p_th7])
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = c.tool0_inv
        self.tool0_inv = jit.buffer(t)
        self.branch = jit.buffer([c.branch12, c.branch56])
        self.lengths = jit.buffer([a.upper_length_m, a.lower_length_m])
        self.wrist_in_tool = jit.buffer(t[:3, :3] @ np.asarray(c.wrist0) + t[:3, 3])  # the wrist point, tool frame

    def solve(self, tool_pose: np.ndarray, phi: float, out: np.ndarray, result: np.ndarray) -> None:
        inverse_kernel(self.w, self.pts, self.tool0_inv, self.branch, self.lengths, tool_pose, phi, out, result)


@jit.warms
def _warm() -> None:
    from controller.model import arm

    ik = IkConsts(arm("right"))
    pose = np.eye(4)
    pose[:3, 3] = (0.2, 0.3, -0.3)
    ik.solve(pose, 0.3, np.zeros(7), np.zeros(2))
