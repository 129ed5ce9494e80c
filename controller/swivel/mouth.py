"""The mouth-point rule of section 5.2.2 (eq. 5.22-5.24) and its per-subject fit (section 5.3.2,
eq. 5.29-5.30), on points in one trunk-fixed frame (``(N, 3)`` arrays, metres).

The rule chooses the swivel so that the shoulder-elbow-wrist plane contains the mouth. With n the
unit shoulder -> wrist direction, f = P_w - P_m (eq. 5.22) and f' its part normal to n (eq. 5.23),
the plane contains the mouth exactly when the elbow's own normal part p_e is parallel to +f' or to
-f'. We take +f': the elbow on the side of the shoulder-wrist line away from the mouth, as a human
arm holds it (elbow low and out, mouth high and in). In eq. 1.10's convention the angle of p_e = f'
is phi = atan2(n . (u x f'), u . f'). Eq. 5.24 as printed, atan2(n . (f' x u), f' . u), is that
angle mirrored about u (the cross product's order slipped); it leaves the mouth out of the plane,
by 3.5-7.7 cm on the mock's reaches. docs/swivel.md derives the choice and shows it on the real
recordings (the other side of the line is 180 degrees off them).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize

from controller.errors import InputError
from controller.swivel.angle import broadcast_points, measured

# The default search box for the mouth (m, relative to the mean shoulder): up to 0.45 m above it
# and 0.35 m to either side in the other two axes of the frame (a head around the shoulder's
# height and the body's midline, whatever the frame's horizontal axes are).
FACE_ABOVE_M = (0.0, 0.45)
FACE_AROUND_M = 0.35


def wrap(angle_rad):
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle_rad, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def mouth_rule(shoulder, wrist, mouth, up) -> np.ndarray:
    """Eq. 5.22-5.24 (the sign of 5.24 corrected, module docstring): the swivel (N,) rad that puts
    ``mouth`` in the shoulder-elbow-wrist plane, the elbow on the far side of the shoulder-wrist
    line from the mouth. Each argument (N, 3) or (3,). NaN where undefined (the mouth within
    0.1 um of the shoulder-wrist line, or that line along ``up``).

    It is eq. 1.10's angle of the point P_s + f (f = P_w - P_m, eq. 5.22): eq. 1.10 takes that
    point's part normal to n, which is f' (eq. 5.23), so ``measured`` computes it, compiled."""
    s, w, m, u = broadcast_points(shoulder=shoulder, wrist=wrist, mouth=mouth, up=up)
    return measured(s, s + (w - m), w, u)


class MouthFit(NamedTuple):
    """A fitted mouth point (3,) m, in the frame of the points it was fitted on, and its residual:
    the mean absolute swivel error (rad) of the rule over the fitting poses (eq. 5.30)."""

    point_m: np.ndarray
    residual_rad: float


def _error(mouth: np.ndarray, s, w, u, phi_measured: np.ndarray) -> float:
    est = mouth_rule(s, w, mouth, u)
    err = np.abs(wrap(phi_measured - est))
    return float(np.mean(np.where(np.isfinite(err), err, np.pi)))


def default_bounds(shoulder, up) -> tuple[np.ndarray, np.ndarray]:
    """The search box of ``fit_mouth_point``: around the face, from the mean shoulder and ``up``."""
    s, u = (np.mean(a, axis=0) for a in broadcast_points(shoulder=shoulder, up=up))
    u = u / np.linalg.norm(u)
    mid, half_up = 0.5 * (FACE_ABOVE_M[0] + FACE_ABOVE_M[1]), 0.5 * (FACE_ABOVE_M[1] - FACE_ABOVE_M[0])
    half = FACE_AROUND_M * np.sqrt(np.clip(1.0 - u * u, 0.0, 1.0)) + half_up * np.abs(u)  # the frame's axes
    return s + mid * u - half, s + mid * u + half


def fit_mouth_point(shoulder, elbow, wrist, up, bounds=None, grid: int = 9) -> MouthFit:
    """Eq. 5.29-5.30: the mouth point (fixed in the points' trunk frame) whose rule best follows
    the measured swivel of these poses, by the mean absolute error (the dissertation's measure),
    within ``bounds`` = (lo (3,), hi (3,)) m (default ``default_bounds``: a box around the face).

    The error is not smooth (absolute values, the wrap), so the search is a grid of ``grid``^3
    points over the box and then Nelder-Mead from the three best, kept inside the box. Poses whose
    swivel is undefined (straight elbow) are left out; at least 3 defined poses are needed."""
    s, e, w, u = broadcast_points(shoulder=shoulder, elbow=elbow, wrist=wrist, up=up)
    phi = measured(s, e, w, u)
    keep = np.isfinite(phi)
    if keep.sum() < 3:
        raise InputError("elbow", f"gives {int(keep.sum())} poses with a defined swivel",
                         "at least 3 poses with a bent elbow")
    s, w, u, phi = s[keep], w[keep], u[keep], phi[keep]
    lo, hi = default_bounds(s, u) if bounds is None else (np.asarray(bounds[0], float), np.asarray(bounds[1], float))
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo) & np.isfinite(hi)) or np.any(lo > hi):
        raise InputError("bounds", f"is {bounds!r}", "(lo, hi) with lo <= hi, each 3 finite numbers in metres")
    axes = [np.linspace(lo[k], hi[k], grid) for k in range(3)]
    candidates = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    scores = np.array([_error(c, s, w, u, phi) for c in candidates])
    best = MouthFit(candidates[int(np.argmin(scores))], float(np.min(scores)))
    box = list(zip(lo, hi))
    for start in candidates[np.argsort(scores)[:3]]:
        r = minimize(_error, start, args=(s, w, u, phi), method="Nelder-Mead", bounds=box,
                     options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 600})
        if r.fun < best.residual_rad:
            best = MouthFit(np.clip(r.x, lo, hi), float(r.fun))
    return best
