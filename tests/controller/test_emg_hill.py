"""Section 6.1.3's Hill model in section 6.2.2's reduced form (controller/emg/hill.py): the
reduced curves are eq. 6.5 and 6.7 under the parameter map, f_v is eq. 6.8-6.9, the bisection
meets its stated precision against an independent root finder, and the validity check of step 6
agrees with counting the CE/SE crossings by brute force."""

import math

import numpy as np
import pytest
from scipy import optimize

from controller.emg import hill as H
from controller.errors import InputError

GOOD = H.HillParams(c1_n=800, c2_m=0.03, c3_m=0.12, se_a1_n=20, se_a2_per_m=120, se_a3_m=0.2,
                    pe_a1_n=2, pe_a2_per_m=30, pe_a3_m=0.33, v_max_mps=1.2)
# figure 6.7(b)'s kind: a compliant tendon (small A1, A2) beside a narrow, strong CE
BAD = H.HillParams(c1_n=800, c2_m=0.01, c3_m=0.12, se_a1_n=2, se_a2_per_m=8, se_a3_m=0.2,
                   pe_a1_n=2, pe_a2_per_m=30, pe_a3_m=0.33, v_max_mps=1.2)


def test_the_reduced_force_length_curve_is_eq_6_7_under_its_parameter_map():
    rng = np.random.default_rng(0)
    for _ in range(20):
        f_max, l0, phi_m, phi_v = rng.uniform(100, 2000), rng.uniform(0.05, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.1, 0.6)
        p = H.HillParams(c1_n=f_max, c2_m=l0 * phi_v, c3_m=l0 * (1 + phi_m), se_a1_n=10, se_a2_per_m=100,
                         se_a3_m=0.2, pe_a1_n=1, pe_a2_per_m=20, pe_a3_m=0.4)
        l_ce = np.linspace(0.3 * l0, 1.8 * l0, 50)
        eq_6_7 = f_max * np.exp(-0.5 * (((l_ce - l0) / l0 - phi_m) / phi_v) ** 2)  # dL_CE from the optimal length
        assert np.allclose(H.force_length(l_ce, p), eq_6_7, rtol=1e-12, atol=0)


def test_the_passive_elements_are_eq_6_5_and_the_tendon_length_inverts_them():
    f_max, s, dl_max, slack = 300.0, 4.0, 0.02, 0.25
    dl = np.linspace(0, dl_max, 30)
    eq_6_5 = f_max / math.expm1(s) * np.expm1(s * dl / dl_max)
    got = H.passive(slack + dl, f_max / math.expm1(s), s / dl_max, slack)
    assert np.allclose(got, eq_6_5, rtol=1e-12) and got[-1] == pytest.approx(f_max)
    assert H.passive(slack - 0.01, 1.0, 10.0, slack) == 0.0  # slack: no force
    f = np.linspace(0, 1000, 11)
    assert np.allclose(H.passive(H.se_length(f, GOOD), GOOD.se_a1_n, GOOD.se_a2_per_m, GOOD.se_a3_m), f, rtol=1e-12, atol=1e-9)


def test_force_velocity_is_eq_6_8_with_eq_6_9s_speed():
    v = np.linspace(-1.5, 3.0, 46)
    for a in (0.0, 0.4, 1.0):
        v0 = 0.5 * (a + 1) * 1.2
        printed = 0.1433 / (0.1074 + np.exp(-1.3 * np.sinh(2.8 * v / v0 + 1.64)))
        got = H.force_velocity(v, a, 1.2)
        inside = np.abs(2.8 * v / v0 + 1.64) <= H.FV_ARG_LIMIT
        assert np.allclose(got[inside], printed[inside], rtol=1e-12)
        assert np.all(np.diff(got) >= 0)  # faster lengthening, more force
    assert H.force_velocity(0.0, 1.0, 1.2) == pytest.approx(0.9737, abs=1e-4)  # as printed, not 1
    assert H.force_velocity(-1.2, 1.0, 1.2) < 0.025  # at -V0 the CE gives almost nothing
    assert H.force_velocity(50.0, 1.0, 1.2) == pytest.approx(H.FV_MAX)
    # eq. 6.9: a resting muscle's V0 is half the active one's
    assert H.force_velocity(-0.3, 0.0, 1.2) == pytest.approx(H.force_velocity(-0.6, 1.0, 1.2), rel=1e-12)


def _g(l_ce, l_mt, a, prev, dt, p):
    f_se = p.se_a1_n * math.expm1(p.se_a2_per_m * max(l_mt - l_ce - p.se_a3_m, 0.0))
    f_ce = a * float(H.force_length(l_ce, p)) * float(H.force_velocity((l_ce - prev) / dt, a, p.v_max_mps))
    return f_se - f_ce


def test_the_bisection_meets_its_stated_precision_against_an_independent_root_finder():
    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(200):
        l_mt, a, dt = rng.uniform(0.30, 0.36), rng.uniform(0.01, 1.0), 1e-3
        prev = float(H.static_ce_length(l_mt, a, GOOD)) + rng.uniform(-2e-4, 2e-4)
        got = H.ce_length(l_mt, a, prev, dt, GOOD)
        lo, hi = H._bracket(l_mt, GOOD)
        assert _g(lo, l_mt, a, prev, dt, GOOD) > 0 >= _g(hi, l_mt, a, prev, dt, GOOD)  # a true bracket
        ref = optimize.brentq(_g, lo, hi, args=(l_mt, a, prev, dt, GOOD), xtol=1e-15, rtol=4 * np.finfo(float).eps)
        tol = H.length_tolerance(l_mt, GOOD)
        assert abs(got - ref) <= tol + 1e-15
        worst = max(worst, abs(got - ref))
    assert tol < 1e-12 and worst < 1e-12


def test_the_search_meets_the_halvings_precision_across_the_fits_parameter_box():
    """The bracketed Newton search stops at a bracket no wider than ``bisections`` halvings', so it
    meets their precision (half that width, about the midpoint) wherever the fit searches: random
    valid sets of the fit's box, at rest, in slow and in clamped fast motion, and isometric
    (dt = inf); activation 0 and 1 included."""
    from controller.emg import fitting

    start, lo_box, hi_box = fitting.parameter_box()
    rng = np.random.default_rng(11)
    cases = 0
    for _ in range(30):
        u = np.clip(fitting.to_unit(start, lo_box, hi_box) + rng.normal(0.0, 0.2, start.shape), 0.0, 1.0)
        params = fitting.full_params(fitting.from_unit(u, lo_box, hi_box))
        for v in params:
            p = H.HillParams(*v)
            if not H.valid(p):
                continue
            for _ in range(12):
                l_mt = p.se_a3_m + p.c3_m * rng.uniform(0.5, 1.5)
                a = float(rng.choice([0.0, 1.0, rng.uniform(0.0, 1.0)]))
                dt = float(rng.choice([math.inf, 0.04, 1e-3]))
                prev = float(H.static_ce_length(l_mt, a, p)) + rng.normal(0.0, 0.004)
                bisections = int(rng.choice([14, 40]))
                lo, hi = H._bracket(l_mt, p)
                got = float(H.ce_step(l_mt, a, prev, dt, v, bisections))
                g = (lambda x: _g(x, l_mt, a, prev, dt, p)) if math.isfinite(dt) else \
                    (lambda x: _g(x, l_mt, a, x, 1.0, p))  # isometric: f_v at zero speed
                if not g(lo) > 0 >= g(hi):
                    continue
                ref = optimize.brentq(g, lo, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps)
                assert abs(got - ref) <= 0.5 * (hi - lo) / 2.0 ** bisections + 1e-15, (v, l_mt, a, dt, prev)
                cases += 1
    assert cases > 1000, cases


def _crossings(l_mt, a, p, n=20000):
    """Sign changes of the isometric F_SE - a f_v(0) f_l over the whole bracket: the CE/SE crossings."""
    lo, hi = H._bracket(l_mt, p)
    l_ce = np.linspace(lo, hi, n)
    g = H.passive(l_mt - l_ce, p.se_a1_n, p.se_a2_per_m, p.se_a3_m) - a * float(
        H.force_velocity(0.0, a, p.v_max_mps)) * H.force_length(l_ce, p)
    s = np.sign(g)
    s = s[s != 0]
    return int(np.sum(s[1:] != s[:-1]))


def test_step_6_accepts_a_set_that_crosses_once_everywhere_and_rejects_figure_6_7b():
    assert H.valid(GOOD) and not H.valid(BAD)
    lengths = np.linspace(0.22, 0.45, 47)
    for a in (0.05, 0.3, 1.0):
        assert all(_crossings(l_mt, a, GOOD) == 1 for l_mt in lengths)
    assert max(_crossings(l_mt, 1.0, BAD) for l_mt in lengths) >= 3  # several solutions: the force jumps
    # tight: bisect A2 to where the margin changes sign; 10 % less stiff a tendon already gives
    # several crossings, 3 % stiffer one crossing everywhere (the scan resolves 100,000 points)
    lo, hi = BAD.se_a2_per_m, H.BOUNDS["se_a2_per_m"][1]
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if H.valid(H.HillParams(**{**BAD.__dict__, "se_a2_per_m": mid})) else (mid, hi)
    just_bad = H.HillParams(**{**BAD.__dict__, "se_a2_per_m": lo * 0.9})
    just_good = H.HillParams(**{**BAD.__dict__, "se_a2_per_m": hi * 1.03})
    grid = [(l_mt, a) for l_mt in np.linspace(0.2, 0.5, 121) for a in (0.2, 1.0)]
    assert max(_crossings(l_mt, a, just_bad, 100000) for l_mt, a in grid) >= 3
    assert all(_crossings(l_mt, a, just_good, 100000) == 1 for l_mt, a in grid)


def test_the_muscle_force_is_tendon_plus_parallel_and_the_tendon_balances_the_ce():
    f, l_ce = H.muscle_force(0.34, 0.6, 0.12, 1e-3, GOOD)
    f_se = float(H.passive(0.34 - l_ce, GOOD.se_a1_n, GOOD.se_a2_per_m, GOOD.se_a3_m))
    f_pe = float(H.passive(0.34, GOOD.pe_a1_n, GOOD.pe_a2_per_m, GOOD.pe_a3_m))
    f_ce = 0.6 * float(H.force_length(l_ce, GOOD)) * float(H.force_velocity((l_ce - 0.12) / 1e-3, 0.6, GOOD.v_max_mps))
    assert f == pytest.approx(f_se + f_pe, rel=1e-12) and f_se == pytest.approx(f_ce, rel=1e-6)


@pytest.mark.parametrize("field, value", [("c1_n", -5.0), ("c2_m", 0.0), ("se_a2_per_m", float("nan")), ("v_max_mps", 50.0)])
def test_a_parameter_outside_its_box_is_refused_by_name(field, value):
    with pytest.raises(InputError) as e:
        H.HillParams(**{**GOOD.__dict__, field: value})
    assert e.value.field == field
