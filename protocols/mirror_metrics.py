"""Mirror therapy's metrics from a two-arm recording's rows (issue 18, item 4): how well the
affected hand followed the mirrored path, and the force at its straps.

The mirrored path: the unaffected arm's tool point mirrored into the affected arm's frame (M p,
``controller.mirror``) and its swivel (pi - phi). The error is counted while both arms are
released and from the moment the affected hand first came within ``CAUGHT_UP_M`` of the mirrored
one (before that it approaches from where it rested, at the mode's bounded speed: ``approach_s``).
"""

from __future__ import annotations

import math

import numpy as np

from controller.model import MIRROR

CAUGHT_UP_M = 0.01


def tracking(rows: np.ndarray, slices: dict, affected: str, unaffected: str, rate_hz: float = 1000.0) -> dict:
    """One reach's figures: approach_s, the hand's error p50/p95/max (cm) and the time over 2 cm
    (ms), the swivel's error p95/max (deg), the largest force at the affected arm's three straps (N)."""
    released = (rows[:, slices[f"{affected}.brakes"]] == 0) & (rows[:, slices[f"{unaffected}.brakes"]] == 0)
    mirrored = rows[:, slices[f"{unaffected}.tool_m"]] @ MIRROR
    err_all = np.linalg.norm(rows[:, slices[f"{affected}.tool_m"]] - mirrored, axis=1)
    index = np.arange(len(rows))
    first = int(np.argmax(released)) if released.any() else len(rows)
    met = np.flatnonzero(released & (index >= first) & (err_all < CAUGHT_UP_M))
    tracking_rows = released & (index >= (met[0] if len(met) else len(rows)))
    if not tracking_rows.any():
        return {"tracking_s": 0.0, "approach_s": None}
    err = err_all[tracking_rows]
    phi = rows[:, slices[f"{affected}.swivel_rad"]] - (math.pi - rows[:, slices[f"{unaffected}.swivel_rad"]])
    swivel = np.abs(np.remainder(phi + math.pi, 2 * math.pi) - math.pi)[tracking_rows]
    straps = rows[:, slices[f"{affected}.wrench"]].reshape(-1, 4, 6)[:, :3, :3]
    strap_n = np.linalg.norm(straps, axis=2).max(axis=1)[released]
    return {"tracking_s": round(tracking_rows.sum() / rate_hz, 3),
            "approach_s": round((met[0] - first) / rate_hz, 3),
            "error_cm": [round(float(x) * 100, 2) for x in np.percentile(err, [50, 95, 100])],
            "over_2cm_ms": round(float(np.sum(err > 0.02)) * 1000 / rate_hz, 1),
            "swivel_error_deg": [round(math.degrees(float(x)), 2) for x in np.percentile(swivel, [95, 100])],
            "strap_force_max_n": round(float(strap_n.max()), 1)}
