"""Mirror therapy's geometry (issue 18): a pose mirrored about the sagittal plane from one arm to
the other, the mirrored arm's joint target, and the smallest distance between the two arms' links.

Frames. Each arm's world frame has its origin at its own shoulder, x to the patient's right, y
forward, z up (``controller.model``). The trunk frame is parallel to both, with its origin midway
between the shoulders: the right shoulder at (+w/2, 0, 0), the left at (-w/2, 0, 0) for a
shoulder width w. The sagittal plane is the trunk's x = 0. A point p of the right arm's frame is
(w/2 + x, y, z) in the trunk, (-(w/2 + x), y, z) mirrored, and (-x, y, z) = M p in the left arm's
frame, M = diag(-1, 1, 1): the mirror between the arms' own frames is M whatever the width, and a
rotation R becomes M R M (a proper rotation again: det M^2 = 1).

The swivel. Eq. 1.10 measures the elbow's angle about the shoulder-wrist axis from a reference
built on joint 1's axis; the left arm's axes are w_L = -M w_R (``controller.model``), so a
reflection turns the angle's sense and its reference over: the mirrored swivel is pi - phi
(wrapped to (-pi, pi]). Not taken on faith: the left arm's IK at the mirrored pose with pi - phi
gives back the right arm's joint angles to 1e-9 rad on random configurations
(tests/controller/test_mirror.py), as the model's construction (equal angles, mirrored poses)
requires.

The target. The mirrored pose's joint angles are therefore the other arm's own angles, and the
mode takes those rather than solving the IK each tick: the IK reaches the same angles on its
branch, but where the leader's configuration lies on the other shoulder or wrist branch, or its
elbow is nearly straight (the swivel undefined), it returns an equivalent configuration far from
the arm's (measured on the mock: a mirrored target jumping by more than 20 degrees during a high
reach, docs/decisions.md). The mirrored pose is still what is checked: the target's links
against the other arm's.

The arms' links are three segments each: shoulder-elbow, elbow-wrist, wrist-tool; their
distance is the smallest of the nine segment-segment distances (Ericson, Real-Time Collision
Detection, 5.1.9), between centre lines: the links' and cuffs' thickness is in the limit.
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
from controller.frames import links_kernel

TARGET_OK, TARGET_TOO_CLOSE = 0, 2  # mirror_target_kernel's verdicts


def shoulder_in_trunk_m(side: str, shoulder_width_m: float) -> np.ndarray:
    """The arm's shoulder (its world frame's origin) in the trunk frame."""
    return np.array([0.5 * shoulder_width_m if side == "right" else -0.5 * shoulder_width_m, 0.0, 0.0])


@jit.inline
def mirrored_swivel(phi_rad):
    """The swivel of the mirrored arm: pi - phi, wrapped to (-pi, pi] (module docstring)."""
    out = math.pi - phi_rad
    if out > math.pi:
        out -= 2.0 * math.pi
    elif out <= -math.pi:
        out += 2.0 * math.pi
    return out


@jit.kernel
def mirror_pose_kernel(pose, out) -> None:
    """The 4x4 pose mirrored into the other arm's frame: rotation M R M, position M p."""
    for i in range(3):
        si = -1.0 if i == 0 else 1.0
        for j in range(3):
            sj = -1.0 if j == 0 else 1.0
            out[i, j] = si * sj * pose[i, j]
        out[i, 3] = si * pose[i, 3]
        out[3, i] = 0.0
    out[3, 3] = 1.0


@jit.inline
def _clamp01(x):
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@jit.inline
def segment_distance(p0, p1, p2, q0, q1, q2, r0, r1, r2, s0, s1, s2):
    """The distance between segments [p, q] and [r, s] (Ericson 5.1.9, closest points)."""
    d10, d11, d12 = q0 - p0, q1 - p1, q2 - p2
    d20, d21, d22 = s0 - r0, s1 - r1, s2 - r2
    e0, e1, e2 = p0 - r0, p1 - r1, p2 - r2
    a = d10 * d10 + d11 * d11 + d12 * d12
    e = d20 * d20 + d21 * d21 + d22 * d22
    f = d20 * e0 + d21 * e1 + d22 * e2
    eps = 1e-18
    if a <= eps and e <= eps:
        s = t = 0.0
    elif a <= eps:
        s, t = 0.0, _clamp01(f / e)
    else:
        c = d10 * e0 + d11 * e1 + d12 * e2
        if e <= eps:
            s, t = _clamp01(-c / a), 0.0
        else:
            b = d10 * d20 + d11 * d21 + d12 * d22
            den = a * e - b * b
            s = _clamp01((b * f - c * e) / den) if den > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = _clamp01(-c / a), 0.0
            elif t > 1.0:
                s, t = _clamp01((b - c) / a), 1.0
    x0 = p0 + d10 * s - (r0 + d20 * t)
    x1 = p1 + d11 * s - (r1 + d21 * t)
    x2 = p2 + d12 * s - (r2 + d22 * t)
    return math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)


@jit.kernel
def arms_distance_kernel(points_a, shoulder_a, points_b, shoulder_b) -> float:
    """The smallest distance (m) between two arms' links. points: (3, 3) elbow, wrist, tool in
    the arm's own frame; shoulder: the arm's shoulder in the trunk frame (both arms' frames are
    parallel to it)."""
    best = math.inf
    for i in range(3):
        a0x, a0y, a0z = shoulder_a[0], shoulder_a[1], shoulder_a[2]
        if i > 0:
            a0x, a0y, a0z = a0x + points_a[i - 1, 0], a0y + points_a[i - 1, 1], a0z + points_a[i - 1, 2]
        a1x, a1y, a1z = shoulder_a[0] + points_a[i, 0], shoulder_a[1] + points_a[i, 1], shoulder_a[2] + points_a[i, 2]
        for k in range(3):
            b0x, b0y, b0z = shoulder_b[0], shoulder_b[1], shoulder_b[2]
            if k > 0:
                b0x, b0y, b0z = b0x + points_b[k - 1, 0], b0y + points_b[k - 1, 1], b0z + points_b[k - 1, 2]
            b1x = shoulder_b[0] + points_b[k, 0]
            b1y = shoulder_b[1] + points_b[k, 1]
            b1z = shoulder_b[2] + points_b[k, 2]
            d = segment_distance(a0x, a0y, a0z, a1x, a1y, a1z, b0x, b0y, b0z, b1x, b1y, b1z)
            if d < best:
                best = d
    return best


@jit.kernel
def mirror_target_kernel(peer_q, peer_tool_pose, peer_points, peer_shoulder, shoulder, axes, axis_points, lo, hi,
                         min_distance_m, pose_work, links_work, axes_work, points_work, q_out, result) -> int:
    """The mirrored arm's joint target (q_out) for the other arm's pose: the other arm's joint
    angles, which put this arm's hand at the mirrored pose with the mirrored swivel (module
    docstring), each clamped into [lo, hi] (the other arm may go where this one's stops do not
    let it: that joint waits at its limit, the others follow); refused when its links would come
    closer than ``min_distance_m`` to the other arm's as they are now. Returns TARGET_OK or
    TARGET_TOO_CLOSE (q_out is then not to be used); result[0] the target's link distance (m),
    result[1] how many joints were clamped."""
    result[0] = math.nan
    clamped = 0
    for j in range(q_out.shape[0]):
        q_out[j] = min(max(peer_q[j], lo[j]), hi[j])
        if q_out[j] != peer_q[j]:
            clamped += 1
    result[1] = clamped
    mirror_pose_kernel(peer_tool_pose, pose_work)
    links_kernel(axes, axis_points, q_out, links_work, axes_work)
    for i in range(3):  # elbow (joint 4's point), wrist (joint 5's), tool (the mirrored pose)
        points_work[0, i] = links_work[3, i, 3]
        points_work[1, i] = links_work[4, i, 3]
        points_work[2, i] = pose_work[i, 3]
    d = arms_distance_kernel(points_work, shoulder, peer_points, peer_shoulder)
    result[0] = d
    if d < min_distance_m:
        return TARGET_TOO_CLOSE
    return TARGET_OK


@jit.warms
def _warm() -> None:
    from controller import kinematics as K
    from controller.model import arm

    r, left = arm("right"), arm("left")
    q = np.radians([20.0, 10.0, 0.0, 60.0, 0.0, 0.0, 0.0])
    f = K.forward(r, q)
    pts = np.array([f.elbow, f.wrist, f.tool[:3, 3]])
    lim = np.array(left.joint_limits_rad)
    mirror_target_kernel(q, np.ascontiguousarray(f.tool), pts, shoulder_in_trunk_m("right", 0.4),
                         shoulder_in_trunk_m("left", 0.4), jit.buffer(left.axes), jit.buffer(left.axis_points_m),
                         np.ascontiguousarray(lim[:, 0]), np.ascontiguousarray(lim[:, 1]), 0.1, np.zeros((4, 4)),
                         np.zeros((7, 4, 4)), np.zeros((7, 3)), np.zeros((3, 3)), np.zeros(7), np.zeros(2))
    arms_distance_kernel(pts, shoulder_in_trunk_m("right", 0.4), pts, shoulder_in_trunk_m("left", 0.4))
    mirror_pose_kernel(np.ascontiguousarray(f.tool), np.zeros((4, 4)))  # the two-arm mock's mirrored moves
