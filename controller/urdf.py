"""Export an EXO-UL7 arm as URDF, so Pinocchio, viser and RViz load the same device.

Link k's frame is on joint k's axis point and parallel to the world frame at q = 0 (as in
``controller.kinematics``); joint k's origin is the offset between consecutive axis points and
its axis is table 2.2's (corrected) axis. Masses and centres of mass are table A.3's. Rotational
inertias are not published: ``LINK_GYRATION_RADIUS_M`` gives each link a radius of gyration
(an estimate, used only by the mock device's dynamics; gravity does not depend on it). The
sensor, handle and tool frames are massless links on fixed joints named as in
``controller.model.FRAME_NAMES``. Visuals are plain cylinders and boxes.
"""

from __future__ import annotations

import math

import numpy as np

from controller.model import FRAME_NAMES, N_JOINTS, Arm

LINK_GYRATION_RADIUS_M = (0.09, 0.06, 0.05, 0.05, 0.045, 0.03, 0.04)
JOINT_EFFORT_NM = (60.0, 60.0, 30.0, 30.0, 10.0, 5.0, 5.0)  # URDF needs one; the safety layer sets ours
JOINT_VELOCITY_RADPS = (2.0,) * N_JOINTS

_COLORS = {"frame": "0.55 0.58 0.62 1", "cuff": "0.20 0.45 0.80 1", "hand": "0.85 0.60 0.20 1"}


def _v(x) -> str:
    return " ".join(repr(float(c)) for c in x)


def _visuals(a: Arm, k: int) -> list[str]:
    """Simple shapes, in link k's frame (1-based)."""
    upper, lower = a.upper_length_m, a.lower_length_m
    s = 1.0 if a.side == "right" else -1.0
    shapes = {
        1: [("box", "0.06 0.06 0.06", (s * 0.10, -0.02, 0.02), "frame")],
        2: [("box", "0.05 0.05 0.05", (s * 0.04, 0.0, 0.0), "frame")],
        3: [("cylinder", f'radius="0.035" length="{upper:.6g}"', (0, 0, -upper / 2), "frame")],
        4: [("cylinder", f'radius="0.03" length="{lower / 2:.6g}"', (0, 0, -lower / 4), "frame")],
        5: [("cylinder", f'radius="0.028" length="{lower / 2:.6g}"', (0, 0, lower / 4), "cuff")],
        6: [("sphere", 'radius="0.025"', (0, 0, 0), "frame")],
        7: [("box", "0.03 0.08 0.14", (0, 0, -0.09), "hand"),
            ("cylinder", 'radius="0.006" length="0.04"', (0, 0, -0.16), "hand")],
    }
    out = []
    for kind, size, xyz, color in shapes[k]:
        geom = f'<box size="{size}"/>' if kind == "box" else f"<{kind} {size}/>"
        out.append(f'    <visual><origin xyz="{_v(xyz)}" rpy="0 0 0"/><geometry>{geom}</geometry>'
                   f'<material name="{color}"><color rgba="{_COLORS[color]}"/></material></visual>')
    return out


def urdf_text(a: Arm, gyration_radius_m=LINK_GYRATION_RADIUS_M, name: str | None = None, visuals: bool = True,
              prefix: str = "") -> str:
    """The URDF of arm ``a`` as a string (``gyration_radius_m`` per link sets the inertias;
    ``prefix`` is put before every link and joint name)."""
    name = name or f"exo_ul7_{a.side}"
    p_ = prefix
    lines = ['<?xml version="1.0"?>', f'<robot name="{name}">', f'  <link name="{p_}base"/>']
    prev = np.zeros(3)
    for k in range(N_JOINTS):
        p = a.axis_points_m[k]
        lo, hi = a.joint_limits_rad[k]
        lines.append(
            f'  <joint name="{p_}joint{k + 1}" type="revolute"><parent link="{p_}{"base" if k == 0 else f"link{k}"}"/>'
            f'<child link="{p_}link{k + 1}"/><origin xyz="{_v(p - prev)}" rpy="0 0 0"/><axis xyz="{_v(a.axes[k])}"/>'
            f'<limit lower="{float(lo)!r}" upper="{float(hi)!r}" effort="{JOINT_EFFORT_NM[k]:g}" '
            f'velocity="{JOINT_VELOCITY_RADPS[k]:g}"/></joint>')
        m = a.link_mass_kg[k]
        i = m * gyration_radius_m[k] ** 2
        lines.append(f'  <link name="{p_}link{k + 1}">')
        lines.append(f'    <inertial><origin xyz="{_v(a.link_com0_m[k] - p)}" rpy="0 0 0"/><mass value="{m:.9g}"/>'
                     f'<inertia ixx="{i:.9g}" ixy="0" ixz="0" iyy="{i:.9g}" iyz="0" izz="{i:.9g}"/></inertial>')
        if visuals:
            lines.extend(_visuals(a, k + 1))
        lines.append("  </link>")
        prev = p
    for frame in FRAME_NAMES:
        parent, pose = a.frames0[frame]
        xyz = pose[:3, 3] - a.axis_points_m[parent - 1]
        rpy = _rpy(pose[:3, :3])
        lines.append(f'  <joint name="{p_}{frame}_joint" type="fixed"><parent link="{p_}link{parent}"/>'
                     f'<child link="{p_}{frame}"/><origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/></joint>')
        lines.append(f'  <link name="{p_}{frame}"/>')
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def _rpy(r: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return roll, pitch, yaw
