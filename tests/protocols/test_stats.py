"""Statistics against hand computation and scipy's reference routines."""

import math

import numpy as np
import pytest
from scipy import stats as sps

from controller.errors import InputError
from protocols import stats


def test_mean_ci_by_hand():
    x = [2.0, 4.0, 4.0, 5.0, 7.0]  # mean 4.4, sd 1.8166
    r = stats.mean_ci(x)
    sd = math.sqrt(sum((v - 4.4) ** 2 for v in x) / 4)
    assert r["n"] == 5 and r["mean"] == pytest.approx(4.4) and r["max"] == 7.0
    assert r["ci95"] == pytest.approx(2.7764451 * sd / math.sqrt(5), rel=1e-6)  # t(0.975, 4)


def test_mean_ci_ignores_missing_values_and_reports_small_samples():
    assert stats.mean_ci([None, float("nan"), 3.0]) == {"n": 1, "mean": 3.0, "ci95": None, "max": 3.0}
    assert stats.mean_ci([]) == {"n": 0, "mean": None, "ci95": None, "max": None}


def test_one_way_anova_equals_scipy_f_oneway():
    rng = np.random.default_rng(1)
    groups = {"manual": rng.normal(10, 1, 12), "joint": rng.normal(9, 1, 12), "task": rng.normal(8.5, 1, 12)}
    values = np.concatenate(list(groups.values()))
    labels = [k for k, v in groups.items() for _ in v]
    r = stats.anova(values, {"mode": labels})
    ref = sps.f_oneway(*groups.values())
    assert r["mode"]["F"] == pytest.approx(ref.statistic, rel=1e-9)
    assert r["mode"]["p"] == pytest.approx(ref.pvalue, rel=1e-9)
    assert r["mode"]["df"] == 2 and r["residual"]["df"] == 33


def test_two_way_balanced_anova_by_hand():
    """A balanced 2 x 3 design: the main-effect sums of squares are the classical ones."""
    rng = np.random.default_rng(2)
    a_levels, b_levels, reps = ["m1", "m2"], ["t1", "t2", "t3"], 4
    rows = [(a, b, 1.0 * (a == "m2") + 0.5 * b_levels.index(b) + rng.normal(0, 0.3))
            for a in a_levels for b in b_levels for _ in range(reps)]
    y = np.array([r[2] for r in rows])
    A, B = [r[0] for r in rows], [r[1] for r in rows]
    grand = y.mean()
    ss_a = sum(reps * len(b_levels) * (y[[x == a for x in A]].mean() - grand) ** 2 for a in a_levels)
    ss_b = sum(reps * len(a_levels) * (y[[x == b for x in B]].mean() - grand) ** 2 for b in b_levels)
    ss_res = float(np.sum((y - grand) ** 2)) - ss_a - ss_b  # additive model
    df_res = len(y) - 1 - 1 - 2
    r = stats.anova(y, {"mode": A, "target": B})
    assert r["mode"]["ss"] == pytest.approx(ss_a, rel=1e-9)
    assert r["target"]["ss"] == pytest.approx(ss_b, rel=1e-9)
    assert r["residual"]["ss"] == pytest.approx(ss_res, rel=1e-9) and r["residual"]["df"] == df_res
    f_a = ss_a / (ss_res / df_res)
    assert r["mode"]["F"] == pytest.approx(f_a, rel=1e-9)
    assert r["mode"]["p"] == pytest.approx(sps.f.sf(f_a, 1, df_res), rel=1e-9)


def test_anova_rejects_mismatched_factors():
    with pytest.raises(InputError, match="factors"):
        stats.anova([1.0, 2.0, 3.0], {"mode": ["a", "b"]})


def test_tukey_finds_the_different_group():
    rng = np.random.default_rng(3)
    r = stats.tukey({"a": rng.normal(0, 1, 20), "b": rng.normal(0.1, 1, 20), "c": rng.normal(3, 1, 20)})
    assert set(r) == {"a vs b", "a vs c", "b vs c"}
    assert not r["a vs b"]["significant"] and r["a vs c"]["significant"] and r["b vs c"]["significant"]
    lo, hi = r["a vs c"]["ci95"]
    assert lo < r["a vs c"]["difference"] < hi < 0
    assert stats.tukey({"a": [1.0, 2.0]}) == {}  # one group: nothing to compare


def test_marginal_comparison_of_a_one_way_balanced_design_is_tukeys_hsd():
    rng = np.random.default_rng(3)
    groups = {m: rng.normal(mu, 2.0, 12) for m, mu in (("joint", 30.0), ("manual", 50.0), ("task", 31.0))}
    values = np.concatenate(list(groups.values()))
    labels = [m for m, v in groups.items() for _ in v]
    out = stats.marginal_comparison(values, {"mode": labels}, "mode")
    ref = stats.tukey(groups)
    for m, v in groups.items():
        assert out["means"][m]["mean"] == pytest.approx(v.mean(), abs=1e-9)
    for pair, r in ref.items():
        assert out["pairs"][pair]["difference"] == pytest.approx(r["difference"], abs=1e-9)
        assert out["pairs"][pair]["p"] == pytest.approx(r["p"], abs=1e-4)
        assert out["pairs"][pair]["ci95"] == pytest.approx(r["ci95"], abs=1e-4)
        assert out["pairs"][pair]["significant"] == r["significant"]


def test_marginal_means_are_not_biased_by_a_subject_who_did_more_of_one_mode():
    """Noise-free data: subject s1 is 10 N stronger-pushing and did mostly manual trials. The raw
    means exaggerate manual against task; the model's marginal means give the true 20 N."""
    subject, mode, values = [], [], []
    for s, offset, counts in (("s1", 10.0, {"manual": 9, "task": 1}), ("s2", 0.0, {"manual": 3, "task": 7})):
        for m, n in counts.items():
            for k in range(n):
                subject.append(s)
                mode.append(m)
                values.append(offset + (50.0 if m == "manual" else 30.0) + 0.01 * (k % 2))  # a little noise
    raw = np.mean([v for v, m in zip(values, mode) if m == "manual"]) - np.mean([v for v, m in zip(values, mode) if m == "task"])
    out = stats.marginal_comparison(values, {"subject": subject, "mode": mode}, "mode")
    assert raw > 24.0
    assert out["pairs"]["manual vs task"]["difference"] == pytest.approx(20.0, abs=0.01)
    assert out["pairs"]["manual vs task"]["significant"] and out["df"] == len(values) - 3
    with pytest.raises(InputError, match="factor: is 'target'"):
        stats.marginal_comparison(values, {"subject": subject, "mode": mode}, "target")
