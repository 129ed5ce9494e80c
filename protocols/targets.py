"""Target geometry of the dissertation's protocols, relative to the patient's shoulder.

Chapter 4 gives the peg-in-hole targets with x, y from the shoulder and z from the floor; the
shoulder sits at the device height of the patient (table 4.1), so z_shoulder = z - height. The
targets are for the right arm; a left-arm patient gets their mirror image (x -> -x). The values
are in the protocol files (protocols/builtin/*.toml); this module turns them into tool poses.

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

# Chapter 6.2.3's T3 is printed with y = -0.575 (behind the patient); with T3 "to the subject's
# left" and chapter 4's target 5 at (-0.325, 0.575), the sign of y is a typo: protocols/builtin/
# emg-reach.toml uses +0.575. The targets themselves live in the protocol files.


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
