"""The swivel angles the joint limits allow for a hand pose (section 5.4.1), so that a predicted
swivel never drives the arm into a limit.

The four steps of the dissertation, on the closed-form IK's own equations:

1. beta, the angle between joint 1's axis (as a line) and the shoulder-wrist direction n, against
   alpha, the half-angle of the cone the upper arm sweeps around n (eq. 5.31): joint 1 turns
   through less than pi as the swivel goes round when beta > alpha, through 2 pi when beta < alpha,
   and the arm passes the joint 1-3 singularity when beta = alpha (``shoulder_case``).
2-3. The swivels at which a joint sits on one of its limits L: with that joint fixed at L, the
   other two joints of its spherical triple follow from subproblem 2 (appendix D), both roots,
   and the elbow and hence the swivel from them. For the shoulder (eq. 5.40-5.43), with
   Q = T4 P_w0:  L1: T2 T3 Q = T1(L)^-1 P_w;  L2: T1 (T2 T3 T2^-1) (T2(L) Q) = P_w;
   L3: T1 T2 (T3(L) Q) = P_w, the elbow T1 T2 P_e0. The wrist's joints mirror them (the
   dissertation's "similar manner"), on the shoulder point seen from the hand: with
   Z = G^-1 P_s and A = T4^-1 P_s, T5 T6 T7 Z = A gives  L5: T6 T7 Z = T5(L)^-1 A;
   L6: T5 (T6 T7 T6^-1) (T6(L) Z) = A;  L7: T5 T6 (T7(L) Z) = A, the elbow G T7^-1 T6^-1 T5^-1 P_e0.
   Roots of the IK's other branch are candidates too: they only split an interval further.
   The swivels where the arm passes a singularity of either triple (the elbow on joint 1's
   line, the forearm along joint 7's axis) are added, since a joint angle can jump across a
   limit there without meeting it.
4. The intervals between consecutive candidates alternate between valid and not; one IK call at
   each interval's middle (every joint within its limits) says which, and neighbouring valid
   intervals are merged.

Each interval is (lo, hi) rad with lo in [-pi, pi) and lo < hi <= lo + 2 pi (an interval across
the +-pi seam ends above pi). The brute-force scan of the test suite checks the result.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from controller import ik, jit, validate
from controller import kinematics as K
from controller import vec3 as v3
from controller.swivel.angle import swivel_kernel

TWO_PI = 2.0 * math.pi
SAME_RAD = 1e-12  # candidates closer than this are one
MAX_CUTS = 32  # 6 joints x 2 limits x 2 roots + 4 singular swivels = 28

_add, _sub, _matvec, _rotation, _matmul, _norm = v3.add, v3.sub, v3.matvec, v3.rotation, v3.matmul, v3.norm


@jit.inline
def _turn(axis, th, point, x):
    """A turn of ``th`` about ``axis`` through ``point``, applied to x."""
    return _add(_matvec(_rotation(axis, th), _sub(x, point)), point)


@jit.inline
def _push(cuts, n, s, e, w, up):
    phi = swivel_kernel(s[0], s[1], s[2], e[0], e[1], e[2], w[0], w[1], w[2], up[0], up[1], up[2])
    if math.isfinite(phi):
        cuts[n] = (phi + math.pi) % (2.0 * math.pi) - math.pi
        return n + 1
    return n


@jit.kernel
def intervals_kernel(w, pts, tool0_inv, branch, lengths, limits, pose, cuts, valid, q, res) -> int:
    """Steps 2-4 (module docstring) for the tool pose ``pose`` (4, 4): the sorted candidate swivels
    into ``cuts`` and, for the span from each to the next (the last to the first plus 2 pi),
    whether the IK is within ``limits`` (7, 2) at its middle into ``valid``. Returns the number of
    cuts; 0 with ``valid[0]`` for the whole circle; -1 when no swivel can serve (out of reach, or
    the elbow angle itself outside joint 4's limits). The arrays are ``controller.ik.IkConsts``'s."""
    s, e0, w0 = (pts[0, 0], pts[0, 1], pts[0, 2]), (pts[1, 0], pts[1, 1], pts[1, 2]), (pts[2, 0], pts[2, 1], pts[2, 2])
    a1, a2, a3 = (w[0, 0], w[0, 1], w[0, 2]), (w[1, 0], w[1, 1], w[1, 2]), (w[2, 0], w[2, 1], w[2, 2])
    a4, a5, a6, a7 = ((w[3, 0], w[3, 1], w[3, 2]), (w[4, 0], w[4, 1], w[4, 2]), (w[5, 0], w[5, 1], w[5, 2]),
                      (w[6, 0], w[6, 1], w[6, 2]))
    rd = ((pose[0, 0], pose[0, 1], pose[0, 2]), (pose[1, 0], pose[1, 1], pose[1, 2]), (pose[2, 0], pose[2, 1], pose[2, 2]))
    ri = ((tool0_inv[0, 0], tool0_inv[0, 1], tool0_inv[0, 2]), (tool0_inv[1, 0], tool0_inv[1, 1], tool0_inv[1, 2]),
          (tool0_inv[2, 0], tool0_inv[2, 1], tool0_inv[2, 2]))
    rg = _matmul(rd, ri)  # G = T1 ... T7 = pose g_st^-1
    tg = _add(_matvec(rd, (tool0_inv[0, 3], tool0_inv[1, 3], tool0_inv[2, 3])), (pose[0, 3], pose[1, 3], pose[2, 3]))
    wrist = _add(_matvec(rg, w0), tg)
    upper, lower = lengths[0], lengths[1]
    d = _norm(_sub(wrist, s))
    if d > upper + lower + ik.REACH_TOL_M or d < abs(upper - lower) - ik.REACH_TOL_M:
        return -1
    th4 = math.pi - math.acos(min(1.0, max(-1.0, (lower * lower + upper * upper - d * d) / (2.0 * lower * upper))))
    if th4 < limits[3, 0] or th4 > limits[3, 1]:
        return -1
    n = 0
    qw = _turn(a4, th4, e0, w0)  # T4 P_w0
    rgt = ((rg[0][0], rg[1][0], rg[2][0]), (rg[0][1], rg[1][1], rg[2][1]), (rg[0][2], rg[1][2], rg[2][2]))
    z = _matvec(rgt, _sub(s, tg))  # G^-1 P_s
    a = _turn(a4, -th4, e0, s)  # T4^-1 P_s
    for j in range(2):
        for br in (1.0, -1.0):
            lim = limits[0, j]  # L1: T2 T3 Q = T1(L)^-1 P_w
            t_a, t_b, short = ik.subproblem_two(a2, a3, s, qw, _turn(a1, -lim, s, wrist), br)
            if short == 0.0:
                n = _push(cuts, n, s, _turn(a1, lim, s, _turn(a2, t_a, s, e0)), wrist, a1)
            lim = limits[1, j]  # L2: T1 (T2 T3 T2^-1) (T2(L) Q) = P_w
            t_a, t_b, short = ik.subproblem_two(a1, _matvec(_rotation(a2, lim), a3), s, _turn(a2, lim, s, qw), wrist, br)
            if short == 0.0:
                n = _push(cuts, n, s, _turn(a1, t_a, s, _turn(a2, lim, s, e0)), wrist, a1)
            lim = limits[2, j]  # L3: T1 T2 (T3(L) Q) = P_w
            t_a, t_b, short = ik.subproblem_two(a1, a2, s, _turn(a3, lim, s, qw), wrist, br)
            if short == 0.0:
                n = _push(cuts, n, s, _turn(a1, t_a, s, _turn(a2, t_b, s, e0)), wrist, a1)
            # the wrist's mirror, the elbow G T7^-1 T6^-1 T5^-1 P_e0
            lim = limits[4, j]  # L5: T6 T7 Z = T5(L)^-1 A
            t_a, t_b, short = ik.subproblem_two(a6, a7, w0, z, _turn(a5, -lim, w0, a), br)
            if short == 0.0:
                e = _turn(a7, -t_b, w0, _turn(a6, -t_a, w0, _turn(a5, -lim, w0, e0)))
                n = _push(cuts, n, s, _add(_matvec(rg, e), tg), wrist, a1)
            lim = limits[5, j]  # L6: T5 (T6 T7 T6^-1) (T6(L) Z) = A
            t_a, t_b, short = ik.subproblem_two(a5, _matvec(_rotation(a6, lim), a7), w0, _turn(a6, lim, w0, z), a, br)
            if short == 0.0:
                e = _turn(a7, -t_b, w0, _turn(a6, -lim, w0, _turn(a5, -t_a, w0, e0)))
                n = _push(cuts, n, s, _add(_matvec(rg, e), tg), wrist, a1)
            lim = limits[6, j]  # L7: T5 T6 (T7(L) Z) = A
            t_a, t_b, short = ik.subproblem_two(a5, a6, w0, _turn(a7, lim, w0, z), a, br)
            if short == 0.0:
                e = _turn(a7, -lim, w0, _turn(a6, -t_b, w0, _turn(a5, -t_a, w0, e0)))
                n = _push(cuts, n, s, _add(_matvec(rg, e), tg), wrist, a1)
    # the singular swivels: the elbow on joint 1's line, the forearm along joint 7's axis
    f7 = _matvec(rg, a7)
    for sign in (1.0, -1.0):
        n = _push(cuts, n, s, _add(s, (sign * a1[0], sign * a1[1], sign * a1[2])), wrist, a1)
        n = _push(cuts, n, s, _add(wrist, (sign * f7[0], sign * f7[1], sign * f7[2])), wrist, a1)
    cuts[:n] = np.sort(cuts[:n])
    m = 0
    for i in range(n):
        if m == 0 or cuts[i] - cuts[m - 1] > SAME_RAD:
            cuts[m] = cuts[i]
            m += 1
    for i in range(max(m, 1)):
        if m == 0:
            mid = 0.0
        else:
            mid = 0.5 * (cuts[i] + (cuts[i + 1] if i + 1 < m else cuts[0] + 2.0 * math.pi))
        ik.inverse_kernel(w, pts, tool0_inv, branch, lengths, pose, mid, q, res)
        ok = res[0] == ik.OK
        for k in range(7):
            ok = ok and limits[k, 0] <= q[k] <= limits[k, 1]
        valid[i] = ok
    return m


class _Solver:
    """An arm's kernel arrays and scratch (one per arm: ``_solver``)."""

    def __init__(self, arm):
        self.ik = ik.IkConsts(arm)
        self.limits = jit.buffer(arm.joint_limits_rad)
        self.cuts, self.valid = np.zeros(MAX_CUTS), np.zeros(MAX_CUTS, dtype=np.bool_)
        self.q, self.res = np.zeros(7), np.zeros(2)

    def run(self, pose: np.ndarray) -> int:
        c = self.ik
        return intervals_kernel(c.w, c.pts, c.tool0_inv, c.branch, c.lengths, self.limits, pose, self.cuts,
                                self.valid, self.q, self.res)


@lru_cache(maxsize=32)
def _solver(arm) -> _Solver:
    return _Solver(arm)


def shoulder_case(arm, wrist_pose, tol_rad: float = 1e-9) -> tuple[str, float, float]:
    """Step 1 (eq. 5.31): ("beta > alpha" | "beta = alpha" | "beta < alpha", beta, alpha) rad,
    beta between joint 1's axis taken as a line (acos |w1 . n|) and the shoulder-wrist
    direction n, alpha the upper arm's angle from n (the cosine law of eq. 1.8)."""
    pose = validate.pose(wrist_pose, "wrist_pose")
    g = pose @ np.linalg.inv(arm.tool0)
    r = g[:3, :3] @ arm.wrist0_m + g[:3, 3] - arm.shoulder_m
    d = float(np.linalg.norm(r))
    beta = math.acos(min(1.0, abs(float(arm.axes[0] @ r) / d)))
    cos_a = (arm.upper_length_m ** 2 + d * d - arm.lower_length_m ** 2) / (2.0 * arm.upper_length_m * d)
    alpha = math.acos(min(1.0, max(-1.0, cos_a)))
    case = "beta = alpha" if abs(beta - alpha) <= tol_rad else ("beta > alpha" if beta > alpha else "beta < alpha")
    return case, beta, alpha


def valid_intervals(arm, wrist_pose) -> list[tuple[float, float]]:
    """Section 5.4.1: the swivel intervals (rad, module docstring) at which the closed-form IK
    puts every joint of ``arm`` within its limits for the hand pose ``wrist_pose`` (4x4, the
    tool frame's pose in the arm's world frame, as ``kinematics.inverse`` takes it). Empty when
    no swivel does (or the pose is out of reach); [(-pi, pi)] when every swivel does. About
    20 us (``intervals_kernel``)."""
    return intervals_of(K._check_arm(arm), np.ascontiguousarray(validate.pose(wrist_pose, "wrist_pose"), dtype=np.float64))


def intervals_of(arm, pose: np.ndarray) -> list[tuple[float, float]]:
    """``valid_intervals`` for a caller whose ``arm`` and pose (a C-contiguous float64 4x4 rigid
    transform) are already checked: the simulated patient plans with it every trial."""
    sv = _solver(arm)
    m = sv.run(pose)
    if m < 0:
        return []
    if m == 0 or bool(np.all(sv.valid[:m])):
        return [(-math.pi, math.pi)] if sv.valid[0] else []
    cuts, valid = sv.cuts[:m].tolist(), sv.valid[:m].tolist()
    spans = [(cuts[i], cuts[i + 1] if i + 1 < m else cuts[0] + TWO_PI) for i in range(m)]
    merged: list[list[float]] = []
    prev = -1
    start = valid.index(False)  # begin after an invalid span so that merging never wraps
    for k in range(1, m + 1):
        i = (start + k) % m
        if not valid[i]:
            continue
        lo, hi = spans[i]
        if prev >= 0 and i == (prev + 1) % m:
            merged[-1][1] += hi - lo
        else:
            merged.append([lo, hi])
        prev = i
    result = []
    for lo, hi in merged:
        w = (lo + math.pi) % TWO_PI - math.pi
        result.append((w, w + hi - lo))
    return sorted(result)


@jit.warms
def _warm() -> None:
    from controller.model import arm

    pose = np.eye(4)
    pose[:3, 3] = (0.2, 0.3, -0.3)
    valid_intervals(arm("right"), pose)


def intersect(a, b) -> list[tuple[float, float]]:
    """The swivels in both interval lists (each as ``valid_intervals`` gives them): the
    intervals a whole movement may keep to, when each of its poses has its own."""
    out = []
    for lo1, hi1 in a:
        for lo2, hi2 in b:
            lo2s = lo1 + (lo2 - lo1) % TWO_PI  # the second interval's start in [lo1, lo1 + 2 pi)
            for shift in (0.0, -TWO_PI):  # ... and one turn back, for one that began before lo1
                lo, hi = max(lo1, lo2s + shift), min(hi1, lo2s + shift + (hi2 - lo2))
                if hi > lo:
                    w = (lo + math.pi) % TWO_PI - math.pi
                    out.append((w, w + hi - lo))
    return sorted(set(out))


def contains(intervals, phi: float) -> bool:
    """Whether swivel ``phi`` (any turn) lies in one of ``intervals``."""
    return any((phi - lo) % TWO_PI <= hi - lo for lo, hi in intervals)


def clamp(phi: float, intervals, current: float) -> float:
    """Section 5.4.1's last step: ``phi`` kept in the interval that holds the ``current`` swivel
    (the arm cannot pass from one interval to another but through a singularity): ``phi`` itself
    when inside it, else the interval's nearer end. With no interval holding ``current`` (a pose
    at a limit) the nearest interval's; ``phi`` unchanged with no interval at all."""
    if not intervals:
        return phi

    def gap(lo, hi, x):
        off = (x - lo) % TWO_PI
        return 0.0 if off <= hi - lo else min(off - (hi - lo), TWO_PI - off)

    lo, hi = min(intervals, key=lambda iv: gap(iv[0], iv[1], current))
    off = (phi - lo) % TWO_PI
    if off <= hi - lo:
        return phi
    end = hi if off - (hi - lo) < TWO_PI - off else lo
    return (end + math.pi) % TWO_PI - math.pi
