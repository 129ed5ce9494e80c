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

import numpy as np

from controller import ik, validate
from controller import kinematics as K
from controller.swivel.angle import swivel_kernel

TWO_PI = 2.0 * math.pi
SAME_RAD = 1e-12  # candidates closer than this are one


def _rot(w, th: float) -> np.ndarray:
    w = np.asarray(w, float)
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    return np.eye(3) + math.sin(th) * k + (1.0 - math.cos(th)) * (k @ k)


class _Chain:
    """One arm's axes, their points, and one hand pose's wrist and G = T1 ... T7 (eq. 2.4)."""

    def __init__(self, arm, pose: np.ndarray):
        c = K._consts(arm)
        self.w = np.asarray(arm.axes, float)
        self.s, self.e0, self.w0 = (np.asarray(p, float) for p in (c.shoulder, c.elbow0, c.wrist0))
        self.at = [self.s, self.s, self.s, self.e0, self.w0, self.w0, self.w0]
        g = pose @ np.linalg.inv(arm.tool0)
        self.rg, self.tg = g[:3, :3], g[:3, 3]
        self.wrist = self.rg @ self.w0 + self.tg
        self.limits = np.asarray(arm.joint_limits_rad, float)
        self.upper, self.lower = arm.upper_length_m, arm.lower_length_m

    def turn(self, k: int, th: float, x, axis=None) -> np.ndarray:
        """T_k(th) x: a turn of th about joint k's axis (or ``axis``) through joint k's point."""
        p = self.at[k]
        return _rot(self.w[k] if axis is None else axis, th) @ (np.asarray(x, float) - p) + p

    def swivel(self, elbow) -> float:
        s, e, w, u = self.s, elbow, self.wrist, self.w[0]
        return swivel_kernel(s[0], s[1], s[2], e[0], e[1], e[2], w[0], w[1], w[2], u[0], u[1], u[2])


def _sp2(wi, wj, point, p0, pd, branch: float):
    t = ik.subproblem_two(*(tuple(float(x) for x in v) for v in (wi, wj, point, p0, pd)), float(branch))
    return None if t[2] > 0.0 else (t[0], t[1])


def elbow_angle(ch: _Chain) -> float | None:
    """Theta 4 from the shoulder-wrist distance (eq. 2.8), None out of reach."""
    d = float(np.linalg.norm(ch.wrist - ch.s))
    if d > ch.upper + ch.lower + ik.REACH_TOL_M or d < abs(ch.upper - ch.lower) - ik.REACH_TOL_M:
        return None
    cos_e = min(1.0, max(-1.0, (ch.lower ** 2 + ch.upper ** 2 - d * d) / (2.0 * ch.lower * ch.upper)))
    return math.pi - math.acos(cos_e)


def shoulder_case(arm, wrist_pose, tol_rad: float = 1e-9) -> tuple[str, float, float]:
    """Step 1 (eq. 5.31): ("beta > alpha" | "beta = alpha" | "beta < alpha", beta, alpha) rad,
    beta between joint 1's axis taken as a line (acos |w1 . n|) and the shoulder-wrist
    direction n, alpha the upper arm's angle from n (the cosine law of eq. 1.8)."""
    ch = _Chain(arm, validate.pose(wrist_pose, "wrist_pose"))
    r = ch.wrist - ch.s
    d = float(np.linalg.norm(r))
    beta = math.acos(min(1.0, abs(float(ch.w[0] @ r) / d)))
    cos_a = (ch.upper ** 2 + d * d - ch.lower ** 2) / (2.0 * ch.upper * d)
    alpha = math.acos(min(1.0, max(-1.0, cos_a)))
    case = "beta = alpha" if abs(beta - alpha) <= tol_rad else ("beta > alpha" if beta > alpha else "beta < alpha")
    return case, beta, alpha


def _candidates(ch: _Chain, th4: float) -> list[float]:
    out: list[float] = []
    elbows = []
    q = ch.turn(3, th4, ch.w0)  # T4 P_w0
    for lim in ch.limits[0]:
        for br in (1.0, -1.0):
            t = _sp2(ch.w[1], ch.w[2], ch.s, q, ch.turn(0, -lim, ch.wrist), br)
            if t:
                elbows.append(ch.turn(0, lim, ch.turn(1, t[0], ch.e0)))
    for lim in ch.limits[1]:
        w3 = _rot(ch.w[1], lim) @ ch.w[2]
        for br in (1.0, -1.0):
            t = _sp2(ch.w[0], w3, ch.s, ch.turn(1, lim, q), ch.wrist, br)
            if t:
                elbows.append(ch.turn(0, t[0], ch.turn(1, lim, ch.e0)))
    for lim in ch.limits[2]:
        for br in (1.0, -1.0):
            t = _sp2(ch.w[0], ch.w[1], ch.s, ch.turn(2, lim, q), ch.wrist, br)
            if t:
                elbows.append(ch.turn(0, t[0], ch.turn(1, t[1], ch.e0)))
    z = ch.rg.T @ (ch.s - ch.tg)  # G^-1 P_s
    a = ch.turn(3, -th4, ch.s)  # T4^-1 P_s

    def from_wrist(t5, t6, t7):
        return ch.rg @ ch.turn(6, -t7, ch.turn(5, -t6, ch.turn(4, -t5, ch.e0))) + ch.tg

    for lim in ch.limits[4]:
        for br in (1.0, -1.0):
            t = _sp2(ch.w[5], ch.w[6], ch.w0, z, ch.turn(4, -lim, a), br)
            if t:
                elbows.append(from_wrist(lim, t[0], t[1]))
    for lim in ch.limits[5]:
        w7 = _rot(ch.w[5], lim) @ ch.w[6]
        for br in (1.0, -1.0):
            t = _sp2(ch.w[4], w7, ch.w0, ch.turn(5, lim, z), a, br)
            if t:
                elbows.append(from_wrist(t[0], lim, t[1]))
    for lim in ch.limits[6]:
        for br in (1.0, -1.0):
            t = _sp2(ch.w[4], ch.w[5], ch.w0, ch.turn(6, lim, z), a, br)
            if t:
                elbows.append(from_wrist(t[0], t[1], lim))
    # the singular swivels: the elbow on joint 1's line, the forearm along joint 7's axis
    for sign in (1.0, -1.0):
        elbows.append(ch.s + sign * ch.w[0])
        elbows.append(ch.wrist + sign * (ch.rg @ ch.w[6]))
    for e in elbows:
        phi = ch.swivel(e)
        if math.isfinite(phi):
            out.append(phi)
    return out


def _valid_at(ik_consts: ik.IkConsts, pose: np.ndarray, phi: float, limits: np.ndarray, q: np.ndarray,
              res: np.ndarray) -> bool:
    ik_consts.solve(pose, phi, q, res)
    return res[0] == ik.OK and bool(np.all(q >= limits[:, 0]) and np.all(q <= limits[:, 1]))


def valid_intervals(arm, wrist_pose) -> list[tuple[float, float]]:
    """Section 5.4.1: the swivel intervals (rad, module docstring) at which the closed-form IK
    puts every joint of ``arm`` within its limits for the hand pose ``wrist_pose`` (4x4, the
    tool frame's pose in the arm's world frame, as ``kinematics.inverse`` takes it). Empty when
    no swivel does (or the pose is out of reach); [(-pi, pi)] when every swivel does."""
    pose = np.ascontiguousarray(validate.pose(wrist_pose, "wrist_pose"))
    ch = _Chain(arm, pose)
    th4 = elbow_angle(ch)
    if th4 is None or not ch.limits[3, 0] <= th4 <= ch.limits[3, 1]:
        return []
    cuts = np.sort(np.array([(c + math.pi) % TWO_PI - math.pi for c in _candidates(ch, th4)]))
    keep = [float(c) for i, c in enumerate(cuts) if i == 0 or c - cuts[i - 1] > SAME_RAD]
    solver, q, res = K._ik(arm), np.zeros(7), np.zeros(2)
    if not keep:
        return [(-math.pi, math.pi)] if _valid_at(solver, pose, 0.0, ch.limits, q, res) else []
    spans = [(keep[i], keep[i + 1] if i + 1 < len(keep) else keep[0] + TWO_PI) for i in range(len(keep))]
    valid = [_valid_at(solver, pose, 0.5 * (lo + hi), ch.limits, q, res) for lo, hi in spans]
    if all(valid):
        return [(-math.pi, math.pi)]
    merged: list[list[float]] = []
    prev = -1
    start = valid.index(False)  # begin after an invalid span so that merging never wraps
    for k in range(1, len(spans) + 1):
        i = (start + k) % len(spans)
        if not valid[i]:
            continue
        lo, hi = spans[i]
        if prev >= 0 and i == (prev + 1) % len(spans):
            merged[-1][1] += hi - lo
        else:
            merged.append([lo, hi])
        prev = i
    result = []
    for lo, hi in merged:
        w = (lo + math.pi) % TWO_PI - math.pi
        result.append((w, w + hi - lo))
    return sorted(result)


def contains(intervals, phi: float) -> bool:
    """Whether swivel ``phi`` (any turn) lies in one of ``intervals``."""
    return any(lo <= lo + (phi - lo) % TWO_PI <= hi for lo, hi in intervals)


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
