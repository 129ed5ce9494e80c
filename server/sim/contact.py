"""The target plates of the peg-in-hole protocols (section 4.2) as the mock's tip feels them: a
slab with a slotted hole, stiff and damped, pushing the peg tip back out on its face, the hole's
bottom and wall."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller import jit


@dataclass(frozen=True)
class Plate:
    """A target plate with a peg hole. ``axis``: unit vector into the hole (the insertion
    direction); the plate's face passes through ``center``."""

    center: np.ndarray
    axis: np.ndarray
    hole_radius_m: float = 0.008
    hole_depth_m: float = 0.03
    half_size_m: float = 0.08
    thickness_m: float = 0.04
    stiffness_n_per_m: float = 20000.0
    damping_ns_per_m: float = 40.0

    def packed(self) -> np.ndarray:
        """The plate as 12 numbers for ``plate_force``."""
        return np.array([*self.center, *self.axis, self.hole_radius_m, self.hole_depth_m, self.half_size_m,
                         self.thickness_m, self.stiffness_n_per_m, self.damping_ns_per_m], dtype=np.float64)

    def force(self, tip: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Contact force on the peg tip (world frame, N)."""
        out = np.zeros(3)
        plate_force(self.packed()[None, :], np.asarray(tip, float), np.asarray(velocity, float), out)
        return out


@jit.kernel_fast
def plate_force(plates, tip, velocity, out) -> None:
    """Sum of the plates' contact forces on the peg tip into ``out`` (3,): pushed back out on a
    plate's face, the hole's bottom and wall (the peg's radius is 0.6 of the hole's) inside it."""
    out[0] = out[1] = out[2] = 0.0
    for p in range(plates.shape[0]):
        pl = plates[p]
        ax, ay, az = pl[3], pl[4], pl[5]
        rx, ry, rz = tip[0] - pl[0], tip[1] - pl[1], tip[2] - pl[2]
        depth = rx * ax + ry * ay + rz * az
        if depth <= 0.0 or depth > pl[9]:
            continue
        qx, qy, qz = rx - depth * ax, ry - depth * ay, rz - depth * az
        r = math.sqrt(qx * qx + qy * qy + qz * qz)
        if r > pl[8]:
            continue
        vn = velocity[0] * ax + velocity[1] * ay + velocity[2] * az
        k, d = pl[10], pl[11]
        if r > pl[6]:  # on the face
            f = -(k * depth + d * max(vn, 0.0))
            out[0] += f * ax
            out[1] += f * ay
            out[2] += f * az
            continue
        if depth > pl[7]:  # the bottom of the hole
            f = -(k * (depth - pl[7]) + d * max(vn, 0.0))
            out[0] += f * ax
            out[1] += f * ay
            out[2] += f * az
        wall = pl[6] * 0.6
        if r > wall:
            f = -k * (r - wall) / r
            out[0] += f * qx
            out[1] += f * qy
            out[2] += f * qz
