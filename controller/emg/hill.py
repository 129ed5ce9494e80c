"""Hill muscle model, section 6.1.3, in the reduced form of section 6.2.2.

Two branches (figure 6.5): the contractile element CE in series with the series element SE, and
the parallel element PE beside them. With L the muscle-tendon length:
  L = L_CE + L_SE (eq. 6.2, L_PE = L),  F_SE = F_CE (eq. 6.3),  F = F_CE + F_PE (eq. 6.4).

Curves, all lengths in metres and forces in newtons (the reduced parameters of eq. 6.13-6.14):
- CE force-length, eq. 6.13: f_l(L_CE) = C1 exp(-0.5 ((L_CE - C3) / C2)^2) (C1 is the CE's
  maximal force, C3 its optimal length, C2 the width: eq. 6.7's F_CEmax, L_CE0 (1 + phi_m) and
  L_CE0 phi_v combined);
- CE force-velocity, eq. 6.8: f_v(v) = 0.1433 / (0.1074 + exp(-1.3 sinh(2.8 v / V0 + 1.64))),
  v > 0 lengthening, V0 = 0.5 (a + 1) V_max (eq. 6.9). As printed, f_v(0) = 0.973, not 1, and
  f_v tends to 1.334 in fast lengthening and to 0 at v = -V0; kept as printed (it is the
  published curve; the 2.7 % at rest is absorbed by C1 in a fit);
- SE and PE, eq. 6.14 with its bracket put right: F = A1 (exp(A2 (L - A3)) - 1) for L > A3 (A3 the
  slack length), 0 when slack. As printed, eq. 6.14 reads A1 [exp(A2 (L - A3) - 1)], which is not
  zero at the slack length and does not match eq. 6.5 (whose reduction it is) nor eq. 6.18
  (its inverse, up to that equation's own sign slip: L_SE = A3 + ln(F / A1 + 1) / A2).

The CE's length is found each step (eq. 6.10: the velocity as the finite difference of L_CE) as
the root of g(L_CE) = F_SE(L - L_CE) - a f_l(L_CE) f_v((L_CE - L_CE[n-1]) / dt): g > 0 where the
tendon is stretched beyond what the CE can hold, g <= 0 at a slack tendon, so the bracket is
known, and ``BISECTIONS`` halvings of it give a stated precision (``length_tolerance``). The
search (``ce_step``) keeps that bracket and that precision but takes Newton's step inside it
where it can (a halving where it cannot), stopping at a bracket no wider than the halvings'
would be: the same answer to the stated precision in about a third of the evaluations
(docs/decisions.md; the fit's cost fell from 12.7 to 3.2 ms an evaluation).

``valid`` is section 6.2.2 step 6: the CE and SE curves cross once at every muscle length and
activation. Both fall with L_CE on the CE's descending limb, so they cross once for every slack
length A3 exactly when the tendon is stiffer than the descending limb at every force the CE can
give: A2 (F + A1) > F sqrt(2 ln(C1 / F)) / C2 for F in (0, C1) (the slopes of eq. 6.16 and 6.19
compared, in force per length; a = 1 is the worst case). The dissertation decides this by a
tangent iteration with Lambert's W (its printed threshold C1 e^-0.5 is a force where a slope is
meant: the limb's steepest slope is C1 e^-0.5 / C2); here the inequality's margin is minimised
over F directly, which is what that iteration approximates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from controller import jit
from controller.errors import InputError

FV_A, FV_B, FV_C, FV_D, FV_E = 0.1433, 0.1074, 1.3, 2.8, 1.64  # eq. 6.8's constants
FV_MAX = FV_A / FV_B  # the force-velocity curve's limit in fast lengthening (1.334)
FV_ARG_LIMIT = 6.5  # |2.8 v / V0 + 1.64| beyond this: f_v is 0 or FV_MAX to 1e-180 (and exp would overflow)
BISECTIONS = 40  # halvings of the bracket: precision (bracket width) / 2^40, below 1e-12 m here
PARAMS = ("c1_n", "c2_m", "c3_m", "se_a1_n", "se_a2_per_m", "se_a3_m", "pe_a1_n", "pe_a2_per_m", "pe_a3_m")
# a plausible box for an upper-limb muscle's reduced parameters (forces in N, lengths in m)
BOUNDS = {"c1_n": (10.0, 5000.0), "c2_m": (0.002, 0.2), "c3_m": (0.02, 0.6), "se_a1_n": (0.1, 2000.0),
          "se_a2_per_m": (5.0, 20000.0), "se_a3_m": (0.0, 0.6), "pe_a1_n": (0.01, 2000.0),
          "pe_a2_per_m": (1.0, 500.0), "pe_a3_m": (0.02, 1.0), "v_max_mps": (0.1, 10.0)}


@dataclass(frozen=True)
class HillParams:
    """One muscle's reduced parameters (eq. 6.13-6.14) and its maximal shortening speed."""

    c1_n: float
    c2_m: float
    c3_m: float
    se_a1_n: float
    se_a2_per_m: float
    se_a3_m: float
    pe_a1_n: float
    pe_a2_per_m: float
    pe_a3_m: float
    v_max_mps: float = 1.0

    def __post_init__(self):
        for name, (lo, hi) in BOUNDS.items():
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise InputError(name, f"is {v!r}", f"{lo:g} .. {hi:g}")

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in PARAMS + ("v_max_mps",)])


def force_length(l_ce_m, p: HillParams) -> np.ndarray:
    """Eq. 6.13: the CE's isometric force at full activation (N)."""
    return p.c1_n * np.exp(-0.5 * ((np.asarray(l_ce_m, dtype=float) - p.c3_m) / p.c2_m) ** 2)


def force_velocity(v_ce_mps, a, v_max_mps: float) -> np.ndarray:
    """Eq. 6.8 with eq. 6.9's V0 = 0.5 (a + 1) V_max; v > 0 lengthening."""
    v0 = 0.5 * (np.asarray(a, dtype=float) + 1.0) * v_max_mps
    x = np.clip(FV_D * np.asarray(v_ce_mps, dtype=float) / v0 + FV_E, -FV_ARG_LIMIT, FV_ARG_LIMIT)
    return FV_A / (FV_B + np.exp(-FV_C * np.sinh(x)))


def passive(l_m, a1_n: float, a2_per_m: float, a3_m: float) -> np.ndarray:
    """Eq. 6.14 (bracket corrected, module docstring): an exponential spring, slack below a3."""
    stretch = np.maximum(np.asarray(l_m, dtype=float) - a3_m, 0.0)
    return a1_n * np.expm1(a2_per_m * stretch)


def se_length(force_n, p: HillParams) -> np.ndarray:
    """The SE's length at a force (eq. 6.18's inverse of eq. 6.14, its sign put right)."""
    return p.se_a3_m + np.log1p(np.asarray(force_n, dtype=float) / p.se_a1_n) / p.se_a2_per_m


def length_tolerance(l_mt_m: float, p: HillParams) -> float:
    """The bisection's precision on L_CE (m) for a muscle-tendon length: its bracket / 2^BISECTIONS."""
    lo, hi = _bracket(l_mt_m, p)
    return (hi - lo) / 2.0 ** BISECTIONS


def _bracket(l_mt_m: float, p: HillParams) -> tuple[float, float]:
    """L_CE between a tendon pulling harder than the CE ever can (g > 0) and a slack one (g <= 0)."""
    hi = l_mt_m - p.se_a3_m
    lo = l_mt_m - float(se_length(1.01 * FV_MAX * p.c1_n, p))
    return lo, hi


def ce_length(l_mt_m: float, a: float, l_ce_prev_m: float, dt_s: float, p: HillParams) -> float:
    """Eq. 6.10: L_CE[n] with F_SE(L - L_CE) = F_CE(L_CE), by bisection to ``length_tolerance``."""
    return float(ce_step(l_mt_m, a, l_ce_prev_m, dt_s, p.vector(), BISECTIONS))


@jit.inline
def _g_and_slope(m, l_mt, a, l_ce_prev, k, c1, c2, c3, a1, a2, a3):
    """g(L_CE) = F_SE(L - L_CE) - a f_l(L_CE) f_v and dg/dL_CE; ``k`` = d(f_v's argument)/dL_CE."""
    e_se = math.exp(a2 * max(l_mt - m - a3, 0.0))
    u = (m - c3) / c2
    gauss = math.exp(-0.5 * u * u)
    x = k * (m - l_ce_prev) + FV_E
    dx = k
    if x > FV_ARG_LIMIT or x < -FV_ARG_LIMIT:
        x, dx = min(max(x, -FV_ARG_LIMIT), FV_ARG_LIMIT), 0.0
    ex = math.exp(x)
    w = math.exp(-FV_C * 0.5 * (ex - 1.0 / ex))
    fv = FV_A / (FV_B + w)
    dfv = FV_A * FV_C * 0.5 * (ex + 1.0 / ex) * w / ((FV_B + w) * (FV_B + w))
    g = a1 * (e_se - 1.0) - a * c1 * gauss * fv
    slope = -a1 * a2 * e_se - a * c1 * gauss * (-u / c2 * fv + dfv * dx)
    return g, slope


@jit.inline
def ce_step(l_mt, a, l_ce_prev, dt, v, bisections):
    """``ce_length`` on the parameter vector ``v`` (``PARAMS`` order, then v_max) to the precision
    of ``bisections`` halvings of the bracket: the one implementation the scalar and the batch
    paths run. A bracketed Newton search: each step is Newton's where it stays inside the bracket,
    a halving where it does not, and the bracket shrinks at every evaluation; once Newton's step is
    below the precision a probe just past it closes the bracket. It stops at a bracket no wider
    than the halvings' own, so the answer (its midpoint) has bisection's stated precision, in
    about 4-6 evaluations instead of ``bisections``."""
    c1, c2, c3, a1, a2, a3, v_max = v[0], v[1], v[2], v[3], v[4], v[5], v[9]
    hi = l_mt - a3
    lo = l_mt - (a3 + math.log1p(1.01 * FV_MAX * c1 / a1) / a2)
    tol = (hi - lo) / 2.0 ** bisections
    k = FV_D / (dt * 0.5 * (a + 1.0) * v_max)
    m = l_ce_prev if lo < l_ce_prev < hi else 0.5 * (lo + hi)
    for _ in range(2 * bisections + 2):
        g, slope = _g_and_slope(m, l_mt, a, l_ce_prev, k, c1, c2, c3, a1, a2, a3)
        if g > 0.0:
            lo = m
        else:
            hi = m
        if hi - lo <= tol:
            break
        step = -g / slope if slope < 0.0 else 0.0
        nxt = m + step
        if slope >= 0.0 or not (lo < nxt < hi):
            m = 0.5 * (lo + hi)
        elif abs(step) < 0.5 * tol:  # Newton has converged: probe just past it to close the bracket
            m = min(max(nxt + (0.5 * tol if step > 0.0 else -0.5 * tol), lo + 0.25 * tol), hi - 0.25 * tol)
        else:
            m = nxt
    while hi - lo > tol:  # a slow case: the halvings finish it
        m = 0.5 * (lo + hi)
        if _g_and_slope(m, l_mt, a, l_ce_prev, k, c1, c2, c3, a1, a2, a3)[0] > 0.0:
            lo = m
        else:
            hi = m
    return 0.5 * (lo + hi)


@jit.kernel
def forces_kernel(params, l_mt, act, restart, dt, bisections, force, l_ce) -> None:
    """Muscle forces along a trajectory: ``params`` (M, 10), muscle-tendon lengths and activations
    (N, M), the step dt (s). Each muscle starts from its isometric solution at every sample where
    ``restart`` (N,) is set (the first one always: a new stretch of recording), then steps eq.
    6.10; force (N, M) = F_SE + F_PE (eq. 6.4), l_ce (N, M) its CE length."""
    n, m = l_mt.shape
    for j in range(m):
        v = params[j]
        prev = 0.0
        for i in range(n):
            if i == 0 or restart[i]:
                prev = ce_step(l_mt[i, j], act[i, j], 0.0, math.inf, v, bisections)
            prev = ce_step(l_mt[i, j], act[i, j], prev, dt, v, bisections)
            l_ce[i, j] = prev
            f_se = v[3] * math.expm1(v[4] * max(l_mt[i, j] - prev - v[5], 0.0))
            force[i, j] = f_se + v[6] * math.expm1(v[7] * max(l_mt[i, j] - v[8], 0.0))


def forces(params: np.ndarray, l_mt_m: np.ndarray, activation: np.ndarray, dt_s: float,
           bisections: int = BISECTIONS, restart=None) -> tuple[np.ndarray, np.ndarray]:
    """Batch ``muscle_force`` over a trajectory: (force (N, M) in N, L_CE (N, M) in m);
    ``restart`` (N,) marks the first sample of each stretch (``forces_kernel``)."""
    l_mt = np.ascontiguousarray(l_mt_m, dtype=np.float64)
    f, l_ce = np.empty_like(l_mt), np.empty_like(l_mt)
    starts = np.zeros(len(l_mt), dtype=np.bool_) if restart is None else np.ascontiguousarray(restart, dtype=np.bool_)
    forces_kernel(np.ascontiguousarray(params, dtype=np.float64), l_mt,
                  np.ascontiguousarray(activation, dtype=np.float64), starts, float(dt_s), int(bisections), f, l_ce)
    return f, l_ce


def muscle_force(l_mt_m: float, a: float, l_ce_prev_m: float, dt_s: float, p: HillParams) -> tuple[float, float]:
    """One step of the muscle: (total force F_SE + F_PE in N, the new L_CE in m); eq. 6.4."""
    l_ce = ce_length(l_mt_m, a, l_ce_prev_m, dt_s, p)
    f_se = float(passive(l_mt_m - l_ce, p.se_a1_n, p.se_a2_per_m, p.se_a3_m))
    return f_se + float(passive(l_mt_m, p.pe_a1_n, p.pe_a2_per_m, p.pe_a3_m)), l_ce


def static_ce_length(l_mt_m: float, a: float, p: HillParams) -> float:
    """The isometric solution (no velocity: f_v(0)): the CE's length of a muscle held at a length
    (``ce_length`` with an infinite step: the finite-difference velocity is 0)."""
    return ce_length(l_mt_m, a, 0.0, math.inf, p)


def validity_margin(p: HillParams) -> float:
    """min over F in (0, C1) of [A2 (F + A1) - F sqrt(2 ln(C1 / F)) / C2] / (A2 A1): the tendon's
    stiffness over the descending limb's at equal force, less one, at its worst (> 0: valid)."""
    c1, c2, a1, a2 = p.c1_n, p.c2_m, p.se_a1_n, p.se_a2_per_m

    def margin(x):  # x = F / C1 in (0, 1)
        f = x * c1
        return (a2 * (f + a1) - f * math.sqrt(2.0 * math.log(1.0 / x)) / c2) / (a2 * a1)

    xs = np.concatenate([np.geomspace(1e-9, 0.5, 400), np.linspace(0.5, 1.0 - 1e-12, 400)])
    vals = np.array([margin(x) for x in xs])
    k = int(np.argmin(vals))
    lo, hi = xs[max(k - 1, 0)], xs[min(k + 1, len(xs) - 1)]
    res = optimize.minimize_scalar(margin, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    return float(min(vals[k], res.fun))


def valid(p: HillParams) -> bool:
    """Section 6.2.2 step 6: one crossing of the CE and SE curves at every length and activation."""
    return validity_margin(p) > 0.0


@jit.warms
def _warm() -> None:
    v = np.array([[800, 0.03, 0.12, 20, 120, 0.2, 2, 30, 0.33, 1.2]], dtype=float)
    forces(v, np.full((2, 1), 0.33), np.full((2, 1), 0.5), 0.01, 4)
