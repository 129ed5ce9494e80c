"""The swivel angle of the elbow (section 1.4, eq. 1.10), on points, so that it serves the
device (its estimator, every tick) and motion capture alike.

All positions are in one trunk-fixed frame; ``up`` is the reference vector (joint 1's axis on
the device). With n the unit shoulder -> wrist direction, u the reference ``up`` projected on the
plane normal to n (eq. 1.2) and p_e the elbow projected on that plane (relative to the shoulder),
eq. 1.10 is phi = atan2(n . (u x p_e), u . p_e): zero with the elbow on the ``up`` side, positive
turning about n. Undefined (NaN) at a straight elbow (p_e = 0) and when the shoulder-wrist line is
parallel to ``up``.
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
from controller.errors import InputError

# Below these the angle is undefined: the elbow's distance from the shoulder-wrist line (m), and
# the length of up's projection (unitless; up is normalised).
MIN_ELBOW_OFFSET_M = 1e-7
MIN_REFERENCE = 1e-9


@jit.kernel
def swivel_kernel(sx, sy, sz, ex, ey, ez, wx, wy, wz, ux, uy, uz) -> float:
    """Eq. 1.10 for one arm pose (scalars: shoulder, elbow, wrist, up); NaN where undefined."""
    nx, ny, nz = wx - sx, wy - sy, wz - sz
    d = math.sqrt(nx * nx + ny * ny + nz * nz)
    un = math.sqrt(ux * ux + uy * uy + uz * uz)
    if d == 0.0 or un == 0.0:
        return math.nan
    nx, ny, nz = nx / d, ny / d, nz / d
    ux, uy, uz = ux / un, uy / un, uz / un
    k = ux * nx + uy * ny + uz * nz
    ux, uy, uz = ux - k * nx, uy - k * ny, uz - k * nz
    r = math.sqrt(ux * ux + uy * uy + uz * uz)
    if r < MIN_REFERENCE:
        return math.nan
    ux, uy, uz = ux / r, uy / r, uz / r
    px, py, pz = ex - sx, ey - sy, ez - sz
    k = px * nx + py * ny + pz * nz
    px, py, pz = px - k * nx, py - k * ny, pz - k * nz
    if math.sqrt(px * px + py * py + pz * pz) < MIN_ELBOW_OFFSET_M:
        return math.nan
    cx, cy, cz = uy * pz - uz * py, uz * px - ux * pz, ux * py - uy * px
    return math.atan2(nx * cx + ny * cy + nz * cz, ux * px + uy * py + uz * pz)


@jit.kernel
def _measured_many(shoulder, elbow, wrist, up, out):
    for i in range(out.shape[0]):
        out[i] = swivel_kernel(shoulder[i, 0], shoulder[i, 1], shoulder[i, 2], elbow[i, 0], elbow[i, 1], elbow[i, 2],
                               wrist[i, 0], wrist[i, 1], wrist[i, 2], up[i, 0], up[i, 1], up[i, 2])


def _points(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(name, f"has shape {np.shape(value)}", "(N, 3) or (3,) positions in metres")
    if not np.all(np.isfinite(arr)):
        raise InputError(name, "contains NaN or infinity", "finite positions")
    return arr


def broadcast_points(**named) -> list[np.ndarray]:
    """The named position arguments, each (N, 3) or (3,), checked and broadcast to one (N, 3)."""
    arrays = {name: _points(v, name) for name, v in named.items()}
    n = max(len(a) for a in arrays.values())
    for name, a in arrays.items():
        if len(a) not in (1, n):
            raise InputError(name, f"has {len(a)} rows where another argument has {n}", f"{n} rows or one")
    return [np.ascontiguousarray(np.broadcast_to(a, (n, 3))) for a in arrays.values()]


def measured(shoulder, elbow, wrist, up) -> np.ndarray:
    """Eq. 1.10: the swivel angle (N,) rad of N arm poses; each argument (N, 3) or (3,) (the same
    for every pose). NaN where the angle is undefined (straight elbow, wrist along ``up``)."""
    s, e, w, u = broadcast_points(shoulder=shoulder, elbow=elbow, wrist=wrist, up=up)
    n = len(s)
    out = np.empty(n)
    _measured_many(s, e, w, u, out)
    return out


@jit.warms
def _warm() -> None:
    measured((0.0, 0.0, 0.0), (0.0, 0.01, -0.3), (0.0, 0.2, -0.5), (0.7, -0.5, -0.5))
    swivel_kernel(0.0, 0.0, 0.0, 0.0, 0.01, -0.3, 0.0, 0.2, -0.5, 0.7, -0.5, -0.5)  # called from Python too
