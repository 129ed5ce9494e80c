"""Statistics of the outcome measures, as the dissertation did with Matlab's anovan/multcompare.

- ``mean_ci``: mean with the half-width of its 95 % confidence interval (Student's t).
- ``anova``: n-way analysis of variance with main effects only (anovan's default linear model),
  each factor's sum of squares from the residual increase when it is dropped (type II for main
  effects); F and p from scipy.stats.
- ``tukey``: pairwise comparisons between the levels of one factor (scipy.stats.tukey_hsd).
- ``marginal_comparison``: multcompare on anovan's model: one factor's population marginal means
  (each level's prediction averaged over the other factors' levels with equal weights), their
  pairwise differences with the model's residual variance, Tukey-Kramer p and 95 % CIs
  (scipy.stats.studentized_range). With subject and target in the model a subject who did more
  of one mode's trials does not bias that mode's mean, as it does the raw means Tukey compares.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from controller.errors import InputError


def mean_ci(values, level: float = 0.95) -> dict:
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": None, "ci95": None, "max": None}
    if n == 1:
        return {"n": 1, "mean": float(x[0]), "ci95": None, "max": float(x[0])}
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return {"n": n, "mean": float(x.mean()), "ci95": half, "max": float(x.max())}


def _design(factors: dict, drop: str | None = None) -> np.ndarray:
    cols = [np.ones(len(next(iter(factors.values()))))]
    for name, labels in factors.items():
        if name == drop:
            continue
        levels = sorted(set(labels), key=str)
        for lv in levels[1:]:  # treatment coding
            cols.append(np.array([1.0 if x == lv else 0.0 for x in labels]))
    return np.column_stack(cols)


def _rss(x: np.ndarray, y: np.ndarray) -> tuple[float, int]:
    beta, _, rank, _ = np.linalg.lstsq(x, y, rcond=None)
    r = y - x @ beta
    return float(r @ r), int(rank)


def anova(values, factors: dict) -> dict:
    """Main-effects n-way ANOVA: ``values`` (n,), ``factors`` name -> labels (n,). Returns, per
    factor, sum of squares, degrees of freedom, F and p, and the residual's."""
    y = np.asarray(values, dtype=float)
    if not factors or any(len(v) != len(y) for v in factors.values()):
        raise InputError("factors", "do not match the values", "one label per value for each factor")
    keep = np.isfinite(y)
    y = y[keep]
    factors = {k: [lab for lab, ok in zip(v, keep) if ok] for k, v in factors.items()}
    full = _design(factors)
    rss_full, rank_full = _rss(full, y)
    df_res = len(y) - rank_full
    out = {"residual": {"ss": rss_full, "df": df_res}}
    for name in factors:
        rss_red, rank_red = _rss(_design(factors, drop=name), y)
        df = rank_full - rank_red
        ss = rss_red - rss_full
        if df <= 0 or df_res <= 0:
            out[name] = {"ss": ss, "df": df, "F": None, "p": None}
            continue
        f = (ss / df) / (rss_full / df_res) if rss_full > 0 else math.inf
        out[name] = {"ss": ss, "df": df, "F": float(f), "p": float(stats.f.sf(f, df, df_res))}
    return out


def tukey(groups: dict) -> dict:
    """Tukey's HSD between groups (name -> values): p-values and 95 % CIs of each difference."""
    names = [k for k, v in groups.items() if len([x for x in v if x is not None and math.isfinite(x)]) >= 2]
    if len(names) < 2:
        return {}
    data = [np.array([x for x in groups[k] if x is not None and math.isfinite(x)]) for k in names]
    res = stats.tukey_hsd(*data)
    ci = res.confidence_interval(0.95)
    out = {}
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if i < j:
                out[f"{a} vs {b}"] = {"difference": float(data[i].mean() - data[j].mean()),
                                      "p": float(res.pvalue[i, j]), "ci95": [float(ci.low[i, j]), float(ci.high[i, j])],
                                      "significant": bool(res.pvalue[i, j] < 0.05)}
    return out


def _levels(labels) -> list:
    return sorted(set(labels), key=str)


def marginal_comparison(values, factors: dict, factor: str) -> dict:
    """Population marginal means of ``factor``'s levels under the main-effects model of ``anova``
    and their pairwise Tukey-Kramer comparisons: {"means": level -> {mean, se}, "pairs": "a vs b"
    -> {difference, se, p, ci95, significant}, "df": residual df}."""
    y = np.asarray(values, dtype=float)
    if factor not in factors:
        raise InputError("factor", f"is {factor!r}", ", ".join(factors))
    keep = np.isfinite(y)
    y = y[keep]
    factors = {k: [lab for lab, ok in zip(v, keep) if ok] for k, v in factors.items()}
    x = _design(factors)
    beta, _, rank, _ = np.linalg.lstsq(x, y, rcond=None)
    df = len(y) - int(rank)
    if df <= 0:
        return {"means": {}, "pairs": {}, "df": df}
    resid = y - x @ beta
    cov = float(resid @ resid) / df * np.linalg.pinv(x.T @ x)
    coef = {}  # each level's contrast row: intercept, the level's own column, the others' averaged
    for lv in _levels(factors[factor]):
        c, col = np.zeros(x.shape[1]), 1
        c[0] = 1.0
        for name, labels in factors.items():
            levels = _levels(labels)
            for other in levels[1:]:
                c[col] = (1.0 if other == lv else 0.0) if name == factor else 1.0 / len(levels)
                col += 1
        coef[lv] = c
    means = {str(lv): {"mean": float(c @ beta), "se": float(math.sqrt(max(c @ cov @ c, 0.0)))} for lv, c in coef.items()}
    k = len(coef)
    pairs = {}
    names = list(coef)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d = coef[a] - coef[b]
            diff, se = float(d @ beta), float(math.sqrt(max(d @ cov @ d, 0.0)))
            q = abs(diff) / se * math.sqrt(2.0) if se > 0 else math.inf
            p = float(stats.studentized_range.sf(q, k, df)) if k >= 2 else 1.0
            half = float(stats.studentized_range.ppf(0.95, k, df)) / math.sqrt(2.0) * se
            pairs[f"{a} vs {b}"] = {"difference": diff, "se": se, "p": p, "ci95": [diff - half, diff + half],
                                    "significant": bool(p < 0.05)}
    return {"means": means, "pairs": pairs, "df": df}
