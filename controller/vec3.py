"""3-vector and 3x3 helpers on plain tuples, for the closed-form IK on the 1 kHz path.

Why hand-written (docs/decisions.md, "Tuple math in the IK"): numpy's per-call overhead is about
a microsecond and np.cross on two 3-vectors about 20 us (numpy 2.4); the IK makes ~150 such
operations per call, which costs ~250 us with numpy arrays and ~40 us on tuples. Everything
here is a one-line formula; the IK's round-trip tests cover it.
Matrices are row-major tuples of 3 row tuples.
"""

from __future__ import annotations

import math


def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def reject(a, unit):
    """The part of ``a`` orthogonal to the unit vector ``unit``."""
    d = dot(a, unit)
    return (a[0] - d * unit[0], a[1] - d * unit[1], a[2] - d * unit[2])


def matvec(m, v):
    return (dot(m[0], v), dot(m[1], v), dot(m[2], v))


def mat_t_vec(m, v):
    """m^T v."""
    return (m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
            m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
            m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2])


def matmul(a, b):
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return tuple((r0 * b00 + r1 * b10 + r2 * b20, r0 * b01 + r1 * b11 + r2 * b21, r0 * b02 + r1 * b12 + r2 * b22)
                 for r0, r1, r2 in a)


def rotation(axis, theta):
    """Rodrigues' formula, eq. 2.2: R = I + sin(theta) hat(w) + (1 - cos(theta)) hat(w)^2."""
    x, y, z = axis
    s, c = math.sin(theta), math.cos(theta)
    v = 1.0 - c
    return ((c + x * x * v, x * y * v - z * s, x * z * v + y * s),
            (y * x * v + z * s, c + y * y * v, y * z * v - x * s),
            (z * x * v - y * s, z * y * v + x * s, c + z * z * v))
