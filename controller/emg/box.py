"""Where the EMG fit searches (section 6.2.2 steps 2-3): each muscle's nine reduced Hill
parameters (eq. 6.13-6.14, ``hill.PARAMS``) in a box around the DAS4 model's own values, mapped to
the unit box (log scale for the scale-like ones), and the quick validity check of step 6 that
the fit applies before an evaluation (``fitting.Problem``)."""

from __future__ import annotations

import math

import numpy as np

from controller.emg import hill, paths

V_MAX_PER_S = 10.0  # the CE's maximal speed, optimal lengths per second (not fitted)
_LOG = np.array([True, False, False, True, True, False, True, True, False])  # per PARAMS entry


def das4_values() -> dict:
    """Per muscle: the DAS4 group's summed maximal force and its force-weighted optimal fibre and
    tendon slack lengths (the published model's own values)."""
    geo = paths.geometry()
    raw = geo.raw["elements"]
    out = {}
    for i, g in enumerate(paths.MUSCLES):
        els = geo.groups[g]
        w = geo.weights[i, [geo.elements.index(e) for e in els]]
        out[g] = {"f_max_n": float(sum(raw[e]["max_isometric_force_n"] for e in els)),
                  "l_opt_m": float(sum(wi * raw[e]["optimal_fiber_length_m"] for e, wi in zip(els, w))),
                  "l_slack_m": float(sum(wi * raw[e]["tendon_slack_length_m"] for e, wi in zip(els, w)))}
    return out


def parameter_box() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start, lower, upper), each (M, 9) in ``hill.PARAMS`` order: the start from DAS4's values
    (C1 a quarter of the maximal force: a patient, a Gaussian width of 0.35 optimal lengths, the tendon 3 % longer at
    the maximal force, the PE engaging at the optimal length, Thelen's k_PE = 5 at 60 % strain),
    the box around it wide enough for any patient."""
    start, lo, hi = [], [], []
    values = das4_values()
    for g in paths.MUSCLES:
        v = values[g]
        f, lo_m, ls = v["f_max_n"], v["l_opt_m"], v["l_slack_m"]
        se_a1 = f / math.expm1(3.0)
        pe_a1 = f / math.expm1(5.0)
        s = [0.25 * f, 0.35 * lo_m, lo_m, se_a1, 3.0 / (0.03 * ls), ls, pe_a1, 5.0 / (0.6 * lo_m), ls + lo_m]
        lower = [0.05 * f, 0.15 * lo_m, 0.6 * lo_m, se_a1 / 10, s[4] / 4, ls - 0.4 * lo_m, pe_a1 / 100, s[7] / 4,
                 ls + 0.7 * lo_m]
        upper = [3.0 * f, 1.0 * lo_m, 1.6 * lo_m, se_a1 * 10, s[4] * 4, ls + 0.4 * lo_m, pe_a1 * 10, s[7] * 4,
                 ls + 1.6 * lo_m]
        for k, name in enumerate(hill.PARAMS):  # inside hill's plausible bounds
            b_lo, b_hi = hill.BOUNDS[name]
            lower[k], upper[k] = max(lower[k], b_lo), min(upper[k], b_hi)
            s[k] = min(max(s[k], lower[k]), upper[k])
        start.append(s), lo.append(lower), hi.append(upper)
    return np.array(start), np.array(lo), np.array(hi)


def to_unit(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    logs = np.broadcast_to(_LOG, p.shape)
    with np.errstate(divide="ignore", invalid="ignore"):  # np.where evaluates both branches
        return np.where(logs, np.log(p / lo) / np.log(hi / lo), (p - lo) / (hi - lo))


def from_unit(u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    logs = np.broadcast_to(_LOG, lo.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(logs, lo * np.power(hi / lo, u), lo + u * (hi - lo))


def full_params(p9: np.ndarray) -> np.ndarray:
    """(M, 9) -> (M, 10): v_max appended (``V_MAX_PER_S`` optimal lengths per second)."""
    v_max = V_MAX_PER_S * p9[:, 2]
    return np.column_stack([p9, np.clip(v_max, *hill.BOUNDS["v_max_mps"])])


def validity_margins(p9: np.ndarray) -> np.ndarray:
    """``hill.validity_margin`` per muscle on a fixed grid of forces (the fit's quick check; the
    result is checked with ``hill.valid`` itself)."""
    x = np.concatenate([np.geomspace(1e-6, 0.5, 60), np.linspace(0.5, 1.0 - 1e-9, 60)])[None, :]
    c1, c2, a1, a2 = p9[:, 0:1], p9[:, 1:2], p9[:, 3:4], p9[:, 4:5]
    f = x * c1
    margin = (a2 * (f + a1) - f * np.sqrt(2.0 * np.log(1.0 / x)) / c2) / (a2 * a1)
    return margin.min(axis=1)
