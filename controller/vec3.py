"""3-vector and 3x3 helpers on plain tuples, for the closed-form IK on the 1 kHz path.

Why hand-written (docs/decisions.md, "Tuple math in the IK"): numpy's per-call overhead is about
a microsecond and np.cross on two 3-vectors about 20 us (numpy 2.4); the IK makes ~150 such
operations per call, which costs ~250 us with numpy arrays and ~40 us on tuples. Everything
here is a one-line formula; the IK's round-trip tests cover it.
Matrices are row-major tuples of 3 row tuples.

The same functions are compiled by numba (``controller.jit.inline``) so that the compiled IK
(``controller.ik``) calls them; from Python they are called as they are.
"""

from __future__ import annotations

import math

from controller.jit import inline


@inline
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@inline
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@inline
def scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


@inline
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@inline
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@inline
def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@inline
def reject(a, unit):
    """The part of ``a`` orthogonal to the unit vector ``unit``."""
    d = dot(a, unit)
    return (a[0] - d * unit[0], a[1] - d * unit[1], a[2] - d * unit[2])


@inline
def matvec(m, v):
    return (dot(m[0], v), dot(m[1], v), dot(m[2], v))


@inline
def mat_t_vec(m, v):
    """m^T v."""
    return (m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
            m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
            m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2])


@inline
def matmul(a, b):
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    return ((a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22),
            (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22),
            (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22))


@inline
def rotation(axis, theta):
    """Rodrigues' formula, eq. 2.2: R = I + sin(theta) hat(w) + (1 - cos(theta)) hat(w)^2."""
    x, y, z = axis
    s, c = math.sin(theta), math.cos(theta)
    v = 1.0 - c
    return ((c + x * x * v, x * y * v - z * s, x * z * v + y * s),
            (y * x * v + z * s, c + y * y * v, y * z * v - x * s),
            (z * x * v - y * s, z * y * v + x * s, c + z * z * v))


@inline
def matmul_t(a, b):
    """a b^T."""
    return ((dot(a[0], b[0]), dot(a[0], b[1]), dot(a[0], b[2])),
            (dot(a[1], b[0]), dot(a[1], b[1]), dot(a[1], b[2])),
            (dot(a[2], b[0]), dot(a[2], b[1]), dot(a[2], b[2])))


@inline
def exp_rotation(r):
    """The rotation of rotation vector ``r`` (axis times angle; eq. 4.13-4.15)."""
    th = norm(r)
    if th < 1e-12:
        return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    return rotation(scale(1.0 / th, r), th)


@inline
def log_rotation(m):
    """The rotation vector of rotation ``m`` (angles below pi)."""
    c = min(1.0, max(-1.0, 0.5 * (m[0][0] + m[1][1] + m[2][2] - 1.0)))
    th = math.acos(c)
    k = 0.5 if th < 1e-9 else 0.5 * th / math.sin(th)
    return (k * (m[2][1] - m[1][2]), k * (m[0][2] - m[2][0]), k * (m[1][0] - m[0][1]))
