"""Target geometry of the dissertation's protocols, relative to the patient's shoulder.

Chapter 4 gives the peg-in-hole targets with x, y from the shoulder and z from the floor; the
shoulder sits at the device height of the patient (table 4.1), so z_shoulder = z - height. The
targets are for the right arm; a left-arm patient gets their mirror image (x -> -x).

Peg orientation: the targets are vertical plates with two slotted holes one above the other,
so the holes are horizontal. The dissertation gives neither the plates' facing (yaw) nor the
slot's roll; ``scripts/choose_peg_orientation.py`` picks, per target, the horizontal hole axis and
roll that keep the wrist nearest its neutral range and every joint inside its limits for the
shipped patients' natural (mouth-point) swivel angles: the plates then face the patient's
shoulder within 20-50 degrees and the palm faces down (roll 75-105 degrees).
"""

from __future__ import annotations

import math

import numpy as np

from controller import validate
from controller.model import MIRROR

# Chapter 4.2: x right, y forward from the shoulder; z up from the floor (m).
PEG_TARGETS_FLOOR_M = {
    1: (0.450, 0.431, 0.870), 2: (0.450, 0.431, 0.978), 3: (0.09, 0.597, 0.870),
    4: (0.09, 0.597, 0.978), 5: (-0.325, 0.575, 0.870), 6: (-0.325, 0.575, 0.978),
}
# Hole axis yaw (degrees from +y towards -x, i.e. positive = facing right of the patient) and peg roll.
PEG_HOLE_YAW_DEG = {1: -20.0, 2: -20.0, 3: 20.0, 4: 20.0, 5: 50.0, 6: 50.0}
PEG_ROLL_DEG = {1: 90.0, 2: 105.0, 3: 90.0, 4: 105.0, 5: 75.0, 6: 105.0}
# Chapter 6.2.3: start and three targets (x, y from the shoulder, z from the floor). T3 is
# printed with y = -0.575 (behind the patient); with T3 "to the subject's left" and chapter 4's
# target 5 at (-0.325, 0.575), the sign of y is a typo: the code uses +0.575.
EMG_TARGETS_FLOOR_M = {"S": (0.223, 0.423, 0.612), "T1": (0.450, 0.431, 0.924), "T2": (0.09, 0.597, 0.924),
                       "T3": (-0.325, 0.575, 0.924)}


def relative_to_shoulder(point_floor_m, device_height_m: float, side: str = "right") -> np.ndarray:
    """A floor-referenced protocol point in the arm's world frame (shoulder origin)."""
    p = validate.vector(point_floor_m, "point_floor_m", 3).copy()
    p[2] -= validate.scalar(device_height_m, "device_height_m", 0.5, 1.3, " m")
    return MIRROR @ p if validate.choice(side, "side", ("right", "left")) == "left" else p


def hole_axis(yaw_deg: float, side: str = "right") -> np.ndarray:
    """Unit horizontal insertion direction, ``yaw_deg`` from +y towards -x (mirrored for left)."""
    y = math.radians(yaw_deg)
    a = np.array([-math.sin(y), math.cos(y), 0.0])
    return MIRROR @ a if side == "left" else a


def peg_pose(position_m, axis=(0.0, 1.0, 0.0), roll_rad: float = 0.0, side: str = "right") -> np.ndarray:
    """Tool pose (4x4) with the peg (the tool's -z axis) along ``axis`` and rolled by
    ``roll_rad`` about it. At roll 0 and axis +y the hand points forward, palm towards the body."""
    a = validate.vector(axis, "axis", 3)
    a = a / np.linalg.norm(a)
    if side == "left":
        roll_rad = -roll_rad
    yaw = math.atan2(-a[0], a[1])
    pitch = math.asin(max(-1.0, min(1.0, a[2])))
    cz, sz = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1.0]])
    cx, sx = math.cos(math.pi / 2 + pitch), math.sin(math.pi / 2 + pitch)
    rx = np.array([[1.0, 0, 0], [0, cx, -sx], [0, sx, cx]])  # -z to the axis' elevation
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    roll = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ rx @ roll
    pose[:3, 3] = validate.vector(position_m, "position_m", 3)
    return pose


def peg_target(number: int, device_height_m: float, side: str = "right", standoff_m: float = 0.0) -> np.ndarray:
    """Chapter 4's target ``number`` (1-6) as a tool pose; ``standoff_m`` > 0 stops short of
    the plate's face along the hole axis (the pre-insertion pose), < 0 goes into the hole."""
    if number not in PEG_TARGETS_FLOOR_M:
        raise validate.InputError("target", f"is {number!r}", "1 .. 6")
    p = relative_to_shoulder(PEG_TARGETS_FLOOR_M[number], device_height_m, side)
    axis = hole_axis(PEG_HOLE_YAW_DEG[number], side)
    return peg_pose(p - standoff_m * axis, axis, math.radians(PEG_ROLL_DEG[number]), side)
