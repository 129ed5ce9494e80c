"""Multi-sensor admittance (chapter 4): the four force/torque sensors' readings into a desired
pose that moves the device the way the patient pushes it (docs/admittance.md derives each
choice). One module per law, each a compiled step over a state array it is given:

- ``task``: task-space admittance (section 4.1.1, eq. 4.1-4.24, then the closed-form IK);
- ``joint``: joint-space admittance (section 4.1.2, eq. 4.25-4.31);
- ``handle``: the single-sensor baseline at the handle (ros2_control's ``admittance_controller``
  style);
- ``modes``: the four treatment modes on them (registered with ``controller.modes``).

Shared here: the sensors' order, the joint-limit margin of every target, the force filter, and
the bridges between the state arrays and ``controller.vec3``'s tuples.
"""

from __future__ import annotations

import math

from controller import jit

UPPER, FOREARM, HANDLE, TIP = 0, 1, 2, 3  # controller.model.SENSOR_NAMES
LIMIT_MARGIN_RAD = math.radians(1.0)  # targets stay this far inside the joint limits
FILTER_HZ = 20.0  # first-order low-pass of the force inputs (sensor noise would reach the PID)


@jit.inline
def filter_fraction(dt_s):
    """The first-order low-pass step at FILTER_HZ: y += a (x - y)."""
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * FILTER_HZ))


@jit.inline
def clamp(x, lo, hi):
    return min(max(x, lo), hi)


# ------------------------------------------------ state arrays <-> vec3 tuples (compiled with their callers)
@jit.inline
def vec_at(a, i):
    return (a[i], a[i + 1], a[i + 2])


@jit.inline
def mat_at(a, i):
    return (vec_at(a, i), vec_at(a, i + 3), vec_at(a, i + 6))


@jit.inline
def put_vec(a, i, v):
    a[i], a[i + 1], a[i + 2] = v[0], v[1], v[2]


@jit.inline
def put_mat(a, i, m):
    put_vec(a, i, m[0])
    put_vec(a, i + 3, m[1])
    put_vec(a, i + 6, m[2])


@jit.inline
def origin(frame):
    return (frame[0, 3], frame[1, 3], frame[2, 3])


@jit.inline
def rotation_of(frame):
    return ((frame[0, 0], frame[0, 1], frame[0, 2]), (frame[1, 0], frame[1, 1], frame[1, 2]),
            (frame[2, 0], frame[2, 1], frame[2, 2]))
