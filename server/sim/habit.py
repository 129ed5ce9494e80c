"""The virtual patient's swivel habit (chapter 5): the elbow's swivel it chooses for a hand pose
(``habit_swivel``: the mouth rule of eq. 5.22-5.24, a constant swivel, or the elbow as low as it
goes), kept inside the swivels its range of motion allows (section 5.4.1,
``controller.swivel.limits``): 10 degrees from the device's stops where the reach allows it, 6 or
3 where it does not, and one swivel for a whole trial where one serves all its poses. For a touch
that leaves the hand to the patient (``Move.hand_free``): its own hand orientation
(``touch_posture``) and its habit along the whole reach (``habit_path``), not only at the target."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.interpolate import CubicSpline

from controller import kinematics as K
from controller import model, profile, swivel
from controller.errors import ExoError
from controller.swivel import limits as swivel_limits

PLAN_MARGIN_RAD = math.radians(10.0)
PLAN_MARGINS_RAD = (PLAN_MARGIN_RAD, math.radians(6.0), math.radians(3.0))  # closer to a stop only when a reach needs it


def _swivel_of(s, e, w, u) -> float:
    """Eq. 1.10 of one pose (``swivel.swivel_kernel``, on Python floats: the types it was warmed on)."""
    return swivel.swivel_kernel(*(float(x) for x in (*s, *e, *w, *u)))


def habit_swivel(habit: str, arm: model.Arm, wrist_m: np.ndarray, mouth_m: np.ndarray, swivel_rad: float) -> float:
    """The swivel (rad) a patient of this habit chooses for a wrist position, before its range of
    motion: ``mouth`` the mouth rule (eq. 5.22-5.24, ``controller.swivel``) plus the personal offset
    ``swivel_rad``; ``constant`` ``swivel_rad`` itself; ``elbow-low`` the elbow as low as the circle
    allows (the least effort against gravity) plus ``swivel_rad``."""
    s, w, u = arm.shoulder_m, wrist_m, arm.axes[0]
    if habit == "mouth":  # eq. 1.10's angle of P_s + (P_w - P_m) (``swivel.mouth_rule``)
        e = s + (w - mouth_m)
    elif habit == "elbow-low":  # eq. 1.10's angle of the point below the shoulder
        e = s - np.array([0.0, 0.0, 1.0])
    else:
        e = None
    phi = 0.0 if e is None else _swivel_of(s, e, w, u)
    return float(swivel.wrap(phi + swivel_rad)) if math.isfinite(phi) else swivel_rad


class SwivelHabit:
    """One patient's habit on its own arm: ``habit`` ("mouth", "constant", "elbow-low"), its mouth
    point (m, the arm's world frame), its offset or constant swivel (rad), the device's limits."""

    def __init__(self, habit: str, arm: model.Arm, device_limits: np.ndarray, mouth_m: np.ndarray, swivel_rad: float):
        self.habit, self.arm, self.mouth_m, self.swivel_rad = habit, arm, mouth_m, swivel_rad
        self.plan_arms = [(m, replace(arm, joint_limits_rad=device_limits + np.array([m, -m])))
                          for m in PLAN_MARGINS_RAD]  # the ranges it plans in, widest margin first
        rest = np.ascontiguousarray(K.forward(arm, np.radians([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0])).tool)
        for _, a in self.plan_arms:  # their solvers built now, not in the first trial's tick
            swivel_limits.intervals_of(a, rest)

    def trial_intervals(self, poses: list) -> tuple[list | None, float]:
        """The swivels the patient may keep through all of a trial's tool poses (an insertion is
        made at one elbow posture), with the largest margin from the device's stops that leaves
        some (section 5.4.1's intervals, intersected), and that margin (rad); (None, the
        largest margin) when no swivel serves them all."""
        for margin, arm in self.plan_arms:
            common = None
            for pose in poses:
                try:
                    iv = swivel_limits.intervals_of(arm, np.ascontiguousarray(pose, dtype=np.float64))
                except ExoError:
                    iv = []
                common = iv if common is None else swivel_limits.intersect(common, iv)
                if not common:
                    break
            if common:
                return common, margin
        return None, PLAN_MARGIN_RAD

    def choose(self, tool_pose: np.ndarray, fallback: np.ndarray, intervals: list | None) -> float:
        """The swivel the patient takes for a tool pose: its habit's (``habit_swivel``), kept in
        ``intervals`` (the interval among them that holds its current swivel, section 5.4.1)."""
        g = tool_pose @ np.linalg.inv(self.arm.tool0)
        wrist = g[:3, :3] @ self.arm.wrist0_m + g[:3, 3]
        phi = habit_swivel(self.habit, self.arm, wrist, self.mouth_m, self.swivel_rad)
        fk, s = K.forward(self.arm, fallback), self.arm.shoulder_m
        e, w, u = fk.elbow, fk.wrist, self.arm.axes[0]
        now = _swivel_of(s, e, w, u)
        if not math.isfinite(now):  # a straight elbow: the interval nearest the habit's own choice
            now = phi
        return swivel_limits.clamp(phi, intervals, now) if intervals else phi


PATH_SAMPLES = 13  # postures along a hand-free reach (the ends included)
PATH_STEP_RAD = 0.35  # the most a joint may turn between two of them (a larger turn is a branch's flip)


def touch_posture(habit: SwivelHabit, tip_m: np.ndarray, wrist_q: np.ndarray, guess_q: np.ndarray,
                  rotation: np.ndarray) -> np.ndarray | None:
    """Joint angles (7,) that put the tool's tip at ``tip_m`` with the wrist's joints 5-7 at
    ``wrist_q`` and the elbow at the habit's swivel (inside the pose's allowed swivels): the hand's
    orientation is the one those joints give, the patient's own. A fixed point on the tool's
    orientation R (start ``rotation``): the IK of (R, tip) at the habit's swivel, then R from that
    posture with the wrist's joints set, each step taken halfway. None where it does not settle on
    the tip within 1 mm (out of reach)."""
    arm, q, rot = habit.arm, np.array(guess_q, dtype=float), np.array(rotation, dtype=float)
    pose = np.eye(4)
    pose[:3, 3] = tip_m
    for _ in range(30):
        pose[:3, :3] = rot
        try:
            phi = habit.choose(pose, q, habit.trial_intervals([pose])[0])
            q = np.array(K.inverse(arm, pose, phi), dtype=float)
        except ExoError:
            return None
        q[4:7] = wrist_q
        rot_next = K.forward(arm, q).tool[:3, :3]
        moved = float(np.abs(rot_next - rot).max())
        if moved < 1e-7:
            break
        u, _, vt = np.linalg.svd(rot + rot_next)  # halfway (the nearest rotation to the mean): the
        rot = u @ vt  # roll about the tool's axis alternates (a factor near -1) when taken whole
    return q if float(np.linalg.norm(K.forward(arm, q).tool[:3, 3] - tip_m)) < 1e-3 else None


def path_weight(x: np.ndarray) -> np.ndarray:
    """How much of the habit's path a reach follows at its fraction x: 0 at its ends (a reach that
    starts or ends at a posture off the habit, the rest posture, blends in and out), 1 at its middle."""
    return 1.0 - (1.0 - 2.0 * np.asarray(x)) ** 4


def habit_path(habit: SwivelHabit, q_from: np.ndarray, q_to: np.ndarray, n: int = PATH_SAMPLES):
    """A reach from ``q_from`` to ``q_to`` whose elbow follows the habit all along, not only at
    the target: at each of ``n`` points of the joint-space line q_from + (q_to - q_from) x the tool
    keeps the line's pose and the swivel turns from the line's toward the habit's (for that wrist
    point) as far as keeps every joint ``PLAN_MARGINS_RAD[-1]`` inside the device's stops and
    within ``PATH_STEP_RAD`` per point of the last point taken (no branch flip). Returns the
    fractions x of the points taken (the ends included) and the postures' offsets from the line
    there (n', 7), weighted by ``path_weight`` (zero at the ends: a reach from or to a posture off
    the habit, the rest posture, blends in and out)."""
    arm = habit.arm
    lo, hi = habit.plan_arms[-1][1].joint_limits_rad.T
    xs, offsets = [0.0], [np.zeros(7)]
    last, since = np.array(q_from, dtype=float), 0

    def posture(pose: np.ndarray, phi: float) -> np.ndarray | None:
        try:
            q = np.array(K.inverse(arm, pose, phi), dtype=float)
        except ExoError:
            return None
        ok = np.all(q >= lo) and np.all(q <= hi) and np.abs(q - last).max() <= PATH_STEP_RAD * since
        return q if ok else None

    for x in np.linspace(0.0, 1.0, n)[1:-1]:
        since += 1
        line = q_from + (q_to - q_from) * x
        fk = K.forward(arm, line)
        pose = np.ascontiguousarray(fk.tool)
        phi_line = _swivel_of(arm.shoulder_m, fk.elbow, fk.wrist, arm.axes[0])
        if not math.isfinite(phi_line):
            continue
        turn = float(swivel.wrap(habit_swivel(habit.habit, arm, fk.wrist, habit.mouth_m, habit.swivel_rad) - phi_line))
        q = posture(pose, phi_line + turn)
        if q is None:  # the largest part of the turn toward the habit that serves (bisection)
            q, s_lo, s_hi = posture(pose, phi_line), 0.0, 1.0
            if q is None:
                continue
            for _ in range(8):
                mid = 0.5 * (s_lo + s_hi)
                trial = posture(pose, phi_line + mid * turn)
                s_lo, s_hi, q = (mid, s_hi, trial) if trial is not None else (s_lo, mid, q)
        last, since = q, 0
        xs.append(float(x))
        offsets.append((np.mod(q - line + math.pi, 2 * math.pi) - math.pi) * path_weight(x))
    xs.append(1.0)
    offsets.append(np.zeros(7))
    return np.array(xs), np.array(offsets)


def reach_path(habit: SwivelHabit, q_from: np.ndarray, q_to: np.ndarray, peak_radps: float):
    """``habit_path`` as the plan uses it: a cubic spline of the offsets over the reach's fraction,
    and the shortest minimum-jerk duration (s) that keeps every joint along it under ``peak_radps``
    (the profile's peak speed is ``profile.PEAK_SPEED`` / duration per unit of fraction)."""
    x, offsets = habit_path(habit, q_from, q_to)
    steps = np.diff(q_from + np.outer(x, q_to - q_from) + offsets, axis=0) / np.diff(x)[:, None]
    return CubicSpline(x, offsets, axis=0), profile.duration_s(float(np.abs(steps).max()), peak_radps)
