"""Chapter 5's swivel estimation on real motion (section 5.3, table 5.1): on each recording, each
predictor is fitted on the first fifth of a trial and scored on the rest, beside the
dissertation's 3.78 degrees. ``exo-clinic experiment swivel-mocap``; figures in docs/swivel.md.

The predictors: the mouth rule with the mouth point fitted on the fifth (eq. 5.24, 5.30), a
constant swivel (the fifth's circular mean) and the per-patient predictor
(``controller.swivel.predictor``). The reference vector ``up`` is the device's joint 1 axis (right
arm) expressed in each recording's trunk frame, so that "a constant swivel" means what it means
on the device. Only frames with a bent elbow (>= ``MIN_FLEXION_DEG``) count: the swivel of a
nearly straight arm is not defined.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from controller import swivel as S
from controller.model import arm
from server.storage import mocap as M

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "mocap"
MIN_FLEXION_DEG = 20.0
DISSERTATION_MEAN_DEG = 3.781  # table 5.1, "Total" mean error


def device_up(trunk: str) -> np.ndarray:
    """The right arm's joint 1 axis (device frame: x right, y forward, z up) in a trunk frame:
    ``bvh`` (CMU's Spine1: x left, y up, z forward) or ``isb`` (x forward, y up, z right)."""
    r, f, u = arm("right").axes[0]
    return np.array([-r, u, f]) if trunk == "bvh" else np.array([f, u, r])


def _flexion_deg(s, e, w) -> np.ndarray:
    a, b = s - e, w - e
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return 180.0 - np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


class Trial(NamedTuple):
    """One trial: shoulder, elbow, wrist (N, 3) m in a trunk frame, the swivel reference ``up``."""

    name: str
    s: np.ndarray
    e: np.ndarray
    w: np.ndarray
    up: np.ndarray
    rate: float
    note: str


def trials() -> list[Trial]:
    """The recordings and the trials cut from them."""
    out = []
    b = M.read_bvh(DATA / "137_26.bvh", M.CMU_UNIT_M)
    s, e, w = (b.points[k][1:] for k in ("RightArm", "RightForeArm", "RightHand"))  # frame 0: the T-pose
    up = device_up("bvh")
    out.append(Trial(name="CMU 137_26, whole (walk, mug, drink)", s=s, e=e, w=w, up=up, rate=b.rate_hz,
                    note="the first fifth is walking: the arm swings, no reach"))
    h = w[:, 1] - s[:, 1]
    rest = np.median(h[: len(h) // 3])
    lifted = np.flatnonzero(h > rest + 0.10)  # the hand 10 cm above its height while walking
    lo, hi = max(0, lifted[0] - int(b.rate_hz)), min(len(h), lifted[-1] + int(b.rate_hz))
    out.append(Trial(name=f"CMU 137_26, mug and drink (frames {lo + 1}-{hi})", s=s[lo:hi], e=e[lo:hi], w=w[lo:hi],
                    up=up, rate=b.rate_hz, note="1 s before the hand first rises 10 cm to 1 s after it is back"))
    c = M.read_c3d(DATA / "markers_analogs.c3d")
    s, e, w = c.points["ACRO_tip"], M.midpoint(c, "EPICl", "EPICm"), M.midpoint(c, "STYLr", "STYLu")
    seen = np.all(np.isfinite(s) & np.isfinite(e) & np.isfinite(w), axis=1)
    out.append(Trial(name="pyomeca box lift (right arm)", s=s[seen], e=e[seen], w=w[seen], up=device_up("isb"),
                    rate=c.rate_hz, note="two hands on a box: not a reach to the mouth"))
    return out


def score(t: Trial) -> dict:
    """One trial: fit on the first fifth (of the frames with a bent elbow), score on the rest."""
    s, e, w, up = t.s, t.e, t.w, t.up
    bent = _flexion_deg(s, e, w) >= MIN_FLEXION_DEG
    s, e, w = s[bent], e[bent], w[bent]
    n = len(s)
    k = n // 5
    phi = S.measured(s, e, w, up)
    t0 = time.perf_counter()
    mouth = S.fit_mouth_point(s[:k], e[:k], w[:k], up)
    t_mouth = time.perf_counter() - t0
    t0 = time.perf_counter()
    pred = S.fit_predictor(s[:k], e[:k], w[:k], up, vertical=(0.0, 1.0, 0.0))  # both trunk frames: y up
    t_pred = time.perf_counter() - t0
    const = S.predictor.circular_mean(phi[:k])
    low = S.measured(s, s - np.array([0.0, 1.0, 0.0]), w, up)  # the elbow-low rule's swivel
    low_offset = S.predictor.circular_mean(S.wrap(phi[:k] - low[:k]))
    whole = S.fit_mouth_point(s, e, w, up)  # the hypothesis' best case: fitted on the frames it is scored on
    rows = {}
    for name, est in (("mouth rule", S.mouth_rule(s[k:], w[k:], mouth.point_m, up)),
                      ("constant", np.full(n - k, const)),
                      (f"per-patient ({pred.kind})", pred.predict(s[k:], w[k:], up)),
                      ("elbow low + offset", low[k:] + low_offset),
                      ("mouth rule fitted in-sample", S.mouth_rule(s[k:], w[k:], whole.point_m, up))):
        err = np.degrees(np.abs(S.wrap(phi[k:] - est)))
        err = err[np.isfinite(err)]
        rows[name] = {"mean_deg": round(float(np.mean(err)), 2), "max_deg": round(float(np.max(err)), 1),
                      "sd_deg": round(float(np.std(err)), 2)}
    d = mouth.point_m - np.mean(s[:k], axis=0)
    return {"trial": t.name, "note": t.note, "frames": n, "calibration_frames": k,
            "calibration_s": round(k / t.rate, 2), "swivel_range_deg": round(math.degrees(float(np.ptp(phi))), 1),
            "mouth_from_shoulder_m": [round(float(x), 3) for x in d],
            "mouth_fit_residual_deg": round(math.degrees(mouth.residual_rad), 2),
            "fit_seconds": {"mouth": round(t_mouth, 2), "predictor": round(t_pred, 2)},
            "predictor_cv_deg": round(math.degrees(pred.score_rad), 2), "held_out": rows}


def run() -> dict:
    return {"dissertation_mean_deg": DISSERTATION_MEAN_DEG, "min_flexion_deg": MIN_FLEXION_DEG,
            "trials": [score(t) for t in trials()]}


def table(result: dict) -> str:
    """The result as a Markdown table (docs/swivel.md)."""
    head = ("| trial | frames (calibration) | mouth rule | constant | per-patient | elbow low + offset | "
            "mouth rule in-sample |")
    lines = [head, "|---|---|---|---|---|---|---|"]
    for r in result["trials"]:
        cells = [f"{v['mean_deg']:.1f} / {v['max_deg']:.0f}" for v in r["held_out"].values()]
        kind = next(iter(k for k in r["held_out"] if k.startswith("per-patient")))
        lines.append(f"| {r['trial']} | {r['frames']} ({r['calibration_frames']}, {r['calibration_s']} s) | "
                     f"{cells[0]} | {cells[1]} | {cells[2]} ({kind[13:-1]}) | {cells[3]} | {cells[4]} |")
    lines.append(f"\nHeld-out absolute swivel error, mean / largest, degrees (fitted on the first fifth, scored on "
                 f"the rest; the last column fitted on all of it). The dissertation's table 5.1: "
                 f"{result['dissertation_mean_deg']} mean.")
    return "\n".join(lines)
