"""The virtual patient's swivel habit (chapter 5): the elbow's swivel it chooses for a hand pose
(``habit_swivel``: the mouth rule of eq. 5.22-5.24, a constant swivel, or the elbow as low as it
goes), kept inside the swivels its range of motion allows (section 5.4.1,
``controller.swivel.limits``): 10 degrees from the device's stops where the reach allows it, 6 or
3 where it does not, and one swivel for a whole trial where one serves all its poses."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from controller import kinematics as K
from controller import model, swivel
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
