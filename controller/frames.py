"""Every link and named frame of one arm, their world axes and the frames' Jacobians, in one
compiled call (eq. 2.1-2.4, 4.25-4.29): what the loop's estimator, the mock, the metrics and the
UI's scene all need of the forward kinematics.

Product of exponentials (eq. 2.4): T_k = [R_k, (I - R_k) p_k] with R_k = exp(hat(w_k) q_k)
(Rodrigues: cos q I + sin q hat(w) + (1 - cos q) w w^T), G_k = T_1 ... T_k. Link k's pose is
G_k Trans(p_k); a named frame on link k has the pose G_k g_f(0); joint k's current axis is
R(G_k) w_k through the point G_k p_k. The Jacobian (6 x 7, rows [linear; angular], world frame,
Pinocchio's LOCAL_WORLD_ALIGNED) of a frame with origin o on link n has, for joints j <= n, the
columns [w_j x (o - p_j); w_j], and zeros beyond n.

Checked against Pinocchio's frames and Jacobians on the exported URDF and against
``kinematics.forward_poe`` (the numpy form of the same map), to 1e-10 on 10,000 random
configurations per arm (tests/controller/test_frames.py).
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
from controller.model import N_JOINTS, Arm


@jit.kernel
def links_kernel(axes, points, q, links, axes_world):
    """Only the link poses (7, 4, 4) and world axes (7, 3) of ``frames_kernel`` (the mock's
    dynamics need no named frames or Jacobians at its intermediate stages)."""
    g00, g01, g02, g10, g11, g12, g20, g21, g22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    gt0, gt1, gt2 = 0.0, 0.0, 0.0
    for k in range(axes.shape[0]):
        w0, w1, w2 = axes[k, 0], axes[k, 1], axes[k, 2]
        p0, p1, p2 = points[k, 0], points[k, 1], points[k, 2]
        c, s = math.cos(q[k]), math.sin(q[k])
        v = 1.0 - c
        r00, r01, r02 = c + w0 * w0 * v, w0 * w1 * v - w2 * s, w0 * w2 * v + w1 * s
        r10, r11, r12 = w1 * w0 * v + w2 * s, c + w1 * w1 * v, w1 * w2 * v - w0 * s
        r20, r21, r22 = w2 * w0 * v - w1 * s, w2 * w1 * v + w0 * s, c + w2 * w2 * v
        t0 = p0 - (r00 * p0 + r01 * p1 + r02 * p2)
        t1 = p1 - (r10 * p0 + r11 * p1 + r12 * p2)
        t2 = p2 - (r20 * p0 + r21 * p1 + r22 * p2)
        n0 = g00 * t0 + g01 * t1 + g02 * t2 + gt0
        n1 = g10 * t0 + g11 * t1 + g12 * t2 + gt1
        n2 = g20 * t0 + g21 * t1 + g22 * t2 + gt2
        gt0, gt1, gt2 = n0, n1, n2
        a00, a01, a02 = g00 * r00 + g01 * r10 + g02 * r20, g00 * r01 + g01 * r11 + g02 * r21, g00 * r02 + g01 * r12 + g02 * r22
        a10, a11, a12 = g10 * r00 + g11 * r10 + g12 * r20, g10 * r01 + g11 * r11 + g12 * r21, g10 * r02 + g11 * r12 + g12 * r22
        a20, a21, a22 = g20 * r00 + g21 * r10 + g22 * r20, g20 * r01 + g21 * r11 + g22 * r21, g20 * r02 + g21 * r12 + g22 * r22
        g00, g01, g02, g10, g11, g12, g20, g21, g22 = a00, a01, a02, a10, a11, a12, a20, a21, a22
        lk = links[k]
        lk[0, 0], lk[0, 1], lk[0, 2] = g00, g01, g02
        lk[1, 0], lk[1, 1], lk[1, 2] = g10, g11, g12
        lk[2, 0], lk[2, 1], lk[2, 2] = g20, g21, g22
        lk[0, 3] = g00 * p0 + g01 * p1 + g02 * p2 + gt0
        lk[1, 3] = g10 * p0 + g11 * p1 + g12 * p2 + gt1
        lk[2, 3] = g20 * p0 + g21 * p1 + g22 * p2 + gt2
        lk[3, 0], lk[3, 1], lk[3, 2], lk[3, 3] = 0.0, 0.0, 0.0, 1.0
        axes_world[k, 0] = g00 * w0 + g01 * w1 + g02 * w2
        axes_world[k, 1] = g10 * w0 + g11 * w1 + g12 * w2
        axes_world[k, 2] = g20 * w0 + g21 * w1 + g22 * w2


@jit.kernel
def frames_kernel(axes, points, frame_parent, frame_pose0, q, links, frames, axes_world, jac):
    """Writes links (7, 4, 4), frames (F, 4, 4), axes_world (7, 3) and jac (F, 6, 7) for q (7,).

    axes, points (7, 3): joint axes and a point on each at q = 0; frame_parent (F,): the 0-based
    link of each frame; frame_pose0 (F, 4, 4): each frame's pose at q = 0."""
    links_kernel(axes, points, q, links, axes_world)
    for f in range(frame_parent.shape[0]):
        n = frame_parent[f]
        lk, p0f, out = links[n], frame_pose0[f], frames[f]
        # G_n = links[n] without the Trans(p_n): same rotation, translation lk_t - R p_n
        gx = lk[0, 3] - (lk[0, 0] * points[n, 0] + lk[0, 1] * points[n, 1] + lk[0, 2] * points[n, 2])
        gy = lk[1, 3] - (lk[1, 0] * points[n, 0] + lk[1, 1] * points[n, 1] + lk[1, 2] * points[n, 2])
        gz = lk[2, 3] - (lk[2, 0] * points[n, 0] + lk[2, 1] * points[n, 1] + lk[2, 2] * points[n, 2])
        for i in range(3):
            for j in range(4):
                out[i, j] = lk[i, 0] * p0f[0, j] + lk[i, 1] * p0f[1, j] + lk[i, 2] * p0f[2, j]
        out[0, 3] += gx
        out[1, 3] += gy
        out[2, 3] += gz
        out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0
        ox, oy, oz = out[0, 3], out[1, 3], out[2, 3]
        jf = jac[f]
        for j in range(axes.shape[0]):
            if j <= n:
                ax, ay, az = axes_world[j, 0], axes_world[j, 1], axes_world[j, 2]
                dx, dy, dz = ox - links[j, 0, 3], oy - links[j, 1, 3], oz - links[j, 2, 3]
                jf[0, j] = ay * dz - az * dy
                jf[1, j] = az * dx - ax * dz
                jf[2, j] = ax * dy - ay * dx
                jf[3, j], jf[4, j], jf[5, j] = ax, ay, az
            else:
                for i in range(6):
                    jf[i, j] = 0.0


@jit.kernel
def frames_batch_kernel(axes, points, frame_parent, frame_pose0, q, links, frames, axes_world, jac):
    """``frames_kernel`` for each row of q (n, 7), into (n, ...) buffers."""
    for i in range(q.shape[0]):
        frames_kernel(axes, points, frame_parent, frame_pose0, q[i], links[i], frames[i], axes_world[i], jac[i])


class ArmConsts:
    """An arm's constant arrays for the kernel, derived once (``Arm`` holds them read-only)."""

    def __init__(self, a: Arm):
        self.names = tuple(a.frames0)
        self.index = {name: i for i, name in enumerate(self.names)}
        self.axes = jit.buffer(a.axes)
        self.points = jit.buffer(a.axis_points_m)
        self.parent = np.array([a.frames0[k][0] - 1 for k in self.names], dtype=np.int64)
        self.pose0 = jit.buffer([a.frames0[k][1] for k in self.names])


class FrameSet:
    """The poses, axes and Jacobians of one arm at one configuration, in buffers it owns and
    ``update`` overwrites: the loop's estimator and the mock keep one and never allocate."""

    def __init__(self, a: Arm):
        self.arm = a
        self.c = ArmConsts(a)
        nf = len(self.c.names)
        self.q = np.zeros(N_JOINTS)
        self.links = np.zeros((N_JOINTS, 4, 4))
        self.frames = np.zeros((nf, 4, 4))
        self.axes = np.zeros((N_JOINTS, 3))
        self.jac = np.zeros((nf, 6, N_JOINTS))
        self.update(self.q)

    def update(self, q: np.ndarray) -> None:
        """Recompute everything at q (7,), a finite float64 array (checked by the caller)."""
        self.q[:] = q
        c = self.c
        frames_kernel(c.axes, c.points, c.parent, c.pose0, self.q, self.links, self.frames, self.axes, self.jac)

    def pose(self, name: str) -> np.ndarray:
        return self.frames[self.c.index[name]]

    def jacobian(self, name: str) -> np.ndarray:
        """6 x 7 (zero columns beyond the frame's link)."""
        return self.jac[self.c.index[name]]


def batch(a: Arm, q: np.ndarray):
    """links (n, 7, 4, 4), frames (n, F, 4, 4), axes (n, 7, 3), jac (n, F, 6, 7) for q (n, 7); the
    frames in ``tuple(a.frames0)`` order."""
    c = ArmConsts(a)
    q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, N_JOINTS)
    n, nf = len(q), len(c.names)
    links, frames = np.empty((n, N_JOINTS, 4, 4)), np.empty((n, nf, 4, 4))
    axes, jac = np.empty((n, N_JOINTS, 3)), np.empty((n, nf, 6, N_JOINTS))
    frames_batch_kernel(c.axes, c.points, c.parent, c.pose0, q, links, frames, axes, jac)
    return links, frames, axes, jac


@jit.warms
def _warm() -> None:
    from controller.model import arm

    FrameSet(arm("right")).update(np.full(N_JOINTS, 0.1))
    batch(arm("right"), np.zeros((2, N_JOINTS)))
