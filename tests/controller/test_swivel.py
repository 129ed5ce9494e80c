"""Chapter 5's swivel rule, its fit, the joint-limit intervals and the per-patient predictor,
each tested by what it means (docs/swivel.md)."""

import math

import numpy as np
import pytest

from controller import ik, model
from controller import kinematics as K
from controller.errors import InputError
from controller.swivel import (
    Predictor,
    fit_mouth_point,
    fit_predictor,
    measured,
    mouth_rule,
    wrap,
)
from controller.swivel import limits as L

GRID_RAD = np.radians(np.arange(-180.0, 180.0, 0.5))


def _arm_poses(a, n, seed):
    """Random device poses with a bent elbow (>= 10 deg): shoulder, elbow, wrist (N, 3) m."""
    qs = model.random_configurations(a, n, np.random.default_rng(seed))
    qs[:, 3] = np.maximum(qs[:, 3], np.radians(10))
    fk = [K.forward(a, q) for q in qs]
    return (np.broadcast_to(a.shoulder_m, (n, 3)), np.array([f.elbow for f in fk]), np.array([f.wrist for f in fk]))


@pytest.mark.parametrize("side", ["right", "left"])
def test_the_mouth_rule_puts_the_mouth_in_the_arms_plane_on_the_far_side_from_the_elbow(side):
    a = model.arm(side)
    rng = np.random.default_rng(3)
    s, _, w = _arm_poses(a, 10_000, 1)
    mouth = a.shoulder_m + rng.uniform([-0.3, -0.1, 0.0], [0.3, 0.3, 0.4], (10_000, 3))  # around a face
    phi = mouth_rule(s, w, mouth, a.axes[0])
    worst, defined = 0.0, 0
    for p_s, p_w, p_m, ph in zip(s, w, mouth, phi):
        if not math.isfinite(ph):
            continue
        defined += 1
        e = np.array(K.elbow_circle(a, p_w).elbow(ph))
        normal = np.cross(e - p_s, p_w - p_s)
        worst = max(worst, abs((p_m - p_s) @ normal) / np.linalg.norm(normal))
        n = (p_w - p_s) / np.linalg.norm(p_w - p_s)
        m_perp, e_perp = ((x - p_s) - ((x - p_s) @ n) * n for x in (p_m, e))
        assert m_perp @ e_perp < 0  # the elbow away from the mouth
    assert defined > 9_900 and worst < 1e-9


def test_the_mouth_rule_is_nan_where_undefined_and_names_bad_input():
    s, w = np.zeros(3), np.array([0.0, 0.3, -0.3])
    assert math.isnan(mouth_rule(s, w, w * 0.5, (0, 0, 1))[0])  # the mouth on the shoulder-wrist line
    with pytest.raises(InputError, match="mouth"):
        mouth_rule(s, w, [0.1, 0.2], (0, 0, 1))
    with pytest.raises(InputError, match="wrist"):
        mouth_rule(s, [[0.0, np.nan, 0.0]], w, (0, 0, 1))
    with pytest.raises(InputError, match="rows"):
        mouth_rule(np.zeros((3, 3)), np.ones((2, 3)), w, (0, 0, 1))


def test_the_fit_finds_the_mouth_an_arm_followed_and_its_rule_generalises():
    a = model.arm("right")
    mouth = a.shoulder_m + np.array([-0.16, 0.1, 0.18])
    s, _, w = _arm_poses(a, 600, 7)
    phi = mouth_rule(s, w, mouth, a.axes[0])
    e = np.array([K.elbow_circle(a, p).elbow(f) for p, f in zip(w, phi)])
    fit = fit_mouth_point(s[:120], e[:120], w[:120], a.axes[0])  # the first fifth, as eq. 5.30
    # the rule sees the mouth only through its direction from a fixed shoulder (docs/swivel.md)
    found, true = fit.point_m - a.shoulder_m, mouth - a.shoulder_m
    assert math.degrees(math.acos(found @ true / np.linalg.norm(found) / np.linalg.norm(true))) < 1.0
    assert math.degrees(fit.residual_rad) < 0.1
    held = np.abs(wrap(measured(s[120:], e[120:], w[120:], a.axes[0]) - mouth_rule(s[120:], w[120:], fit.point_m,
                                                                                     a.axes[0])))
    assert math.degrees(np.mean(held)) < 0.2
    with pytest.raises(InputError, match="bounds"):
        fit_mouth_point(s, e, w, a.axes[0], bounds=([0, 0, 0], [-1, 1, 1]))


def _brute(a, pose):
    """The oracle: the closed-form IK at every swivel of the grid, every joint within its limits."""
    solver, q, res, lim = K._ik(a), np.zeros(7), np.zeros(2), a.joint_limits_rad
    out = []
    for g in GRID_RAD:
        solver.solve(pose, g, q, res)
        out.append(res[0] == ik.OK and bool(np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])))
    return np.array(out)


def _agrees(a, pose) -> tuple[bool, list]:
    iv = L.valid_intervals(a, pose)
    truth = _brute(a, pose)
    pred = np.array([L.contains(iv, g) for g in GRID_RAD])
    edges = np.array([e for lo_hi in iv for e in lo_hi])
    near = np.zeros(len(GRID_RAD), bool) if not len(edges) else \
        np.min(np.abs(wrap(GRID_RAD[:, None] - edges[None, :])), axis=1) < 1e-6
    return bool(np.all((truth == pred) | near)), iv


def _with_beta_equal_alpha(a, pose):
    """The same hand pose turned about the shoulder until joint 1's axis lies on the upper arm's cone."""
    s = a.shoulder_m
    g = pose @ np.linalg.inv(a.tool0)
    wrist = g[:3, :3] @ a.wrist0_m + g[:3, 3]
    d = np.linalg.norm(wrist - s)
    alpha = math.acos((a.upper_length_m ** 2 + d * d - a.lower_length_m ** 2) / (2 * a.upper_length_m * d))
    n, w1 = (wrist - s) / d, a.axes[0] * np.sign(a.axes[0] @ (wrist - s))
    axis = np.cross(w1, n)
    axis /= np.linalg.norm(axis)
    turn = alpha - math.acos(np.clip(w1 @ n, -1, 1))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    r = np.eye(3) + math.sin(turn) * k + (1 - math.cos(turn)) * k @ k
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r @ pose[:3, :3], r @ (pose[:3, 3] - s) + s
    return out


@pytest.mark.parametrize("side", ["right", "left"])
def test_the_valid_intervals_agree_with_a_brute_force_scan_of_the_ik(side):
    """Every swivel of a 0.5 degree grid is valid by the IK exactly when it is in an interval
    (grid points within 1e-6 rad of an interval's end excepted), on 1,000 reachable hand poses
    and 40 more turned so that beta = alpha; the pose's own swivel is always in an interval."""
    a = model.arm(side)
    qs = model.random_configurations(a, 1000, np.random.default_rng(11))
    cases, wrong, spans = {}, 0, []
    for q in qs:
        pose = np.ascontiguousarray(K.forward(a, q).tool)
        ok, iv = _agrees(a, pose)
        wrong += not ok
        assert L.contains(iv, K.swivel_angle(a, q))
        cases[L.shoulder_case(a, pose)[0]] = cases.get(L.shoulder_case(a, pose)[0], 0) + 1
        spans.append(sum(hi - lo for lo, hi in iv))
    for q in qs[:40]:
        pose = np.ascontiguousarray(_with_beta_equal_alpha(a, K.forward(a, q).tool))
        case = L.shoulder_case(a, pose, tol_rad=1e-9)[0]
        cases[case] = cases.get(case, 0) + 1
        wrong += not _agrees(a, pose)[0]
    print(f"{side}: cases {cases}; median valid span {math.degrees(np.median(spans)):.1f} deg")
    assert wrong == 0
    assert cases.get("beta > alpha", 0) > 500 and cases.get("beta < alpha", 0) >= 20 and cases["beta = alpha"] == 40
    assert 0.1 < np.median(spans) < 2 * math.pi - 0.1  # the limits do cut the circle: the test is not vacuous


def test_an_unreachable_or_elbow_limited_pose_has_no_valid_swivel_and_clamping_stays_in_the_current_interval():
    a = model.arm("right")
    far = np.eye(4)
    far[:3, 3] = (0.0, 0.9, 0.0)
    assert L.valid_intervals(a, far) == []
    iv = [(-1.0, -0.5), (0.5, 1.0), (3.0, 3.6)]  # the last across the +-pi seam
    assert L.clamp(0.7, iv, current=0.6) == 0.7
    assert L.clamp(1.4, iv, current=0.6) == 1.0 and L.clamp(-0.2, iv, current=0.6) == 0.5
    assert L.clamp(-3.1, iv, current=3.1) == -3.1  # inside the seam interval
    assert math.isclose(L.clamp(-2.0, iv, current=-3.0), 3.6 - 2 * math.pi)
    assert L.clamp(0.2, iv, current=0.1) == 0.5  # at no interval: the nearest one's
    assert L.clamp(0.2, [], current=0.1) == 0.2


def _patient_reaches(a, habit, n, seed):
    """Reaches of a patient whose swivel follows ``habit`` (wrist -> rad), with 2 degrees of noise."""
    rng = np.random.default_rng(seed)
    s, _, w = _arm_poses(a, n, seed)
    order = np.argsort(w[:, 1])  # a calibration that does not cover the whole workspace evenly
    s, w = s[order], w[order]
    phi = habit(s, w) + np.radians(2) * rng.standard_normal(n)
    e = np.array([K.elbow_circle(a, p).elbow(f) for p, f in zip(w, phi)])
    return s, e, w


@pytest.mark.parametrize("habit_name", ["mouth", "constant"])
def test_the_per_patient_predictor_learns_the_habit_from_a_fifth_and_beats_the_wrong_model(habit_name):
    a = model.arm("right")
    mouth = a.shoulder_m + np.array([-0.17, 0.09, 0.16])
    habits = {"mouth": lambda s, w: mouth_rule(s, w, mouth, a.axes[0]), "constant": lambda s, w: np.full(len(s), -0.6)}
    s, e, w = _patient_reaches(a, habits[habit_name], 500, 4)
    p = fit_predictor(s[:100], e[:100], w[:100], a.axes[0])
    truth = measured(s[100:], e[100:], w[100:], a.axes[0])
    err = np.degrees(np.mean(np.abs(wrap(truth - p.predict(s[100:], w[100:], a.axes[0])))))
    const = np.degrees(np.mean(np.abs(wrap(truth - np.angle(np.mean(np.exp(1j * measured(
        s[:100], e[:100], w[:100], a.axes[0]))))))))
    rule = np.degrees(np.mean(np.abs(wrap(truth - mouth_rule(s[100:], w[100:], fit_mouth_point(
        s[:100], e[:100], w[:100], a.axes[0]).point_m, a.axes[0])))))
    assert err < 3.0  # the 2 degree noise, plus what a fifth cannot tell
    assert err <= min(const, rule) + 0.3
    assert Predictor.from_dict(p.to_dict()) == p
    with pytest.raises(InputError, match="kind"):
        Predictor.from_dict(dict(p.to_dict(), kind="magic"))
