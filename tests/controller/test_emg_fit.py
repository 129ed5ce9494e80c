"""The dynamic module and the fit's pieces (controller/emg/predictor.py, fitting.py), each checked by
what it means: the batch Hill model is the scalar one step by step; the sensors' joint torques do
the sensors' work; the limb's gravity regressor is the gradient of its potential energy; the fit
recovers a model it generated; the quick validity check agrees with the exact one."""

import math

import numpy as np
import pytest

from controller import frames as F
from controller import model
from controller.emg import fitting as FT
from controller.emg import hill as H
from controller.emg import paths
from controller.emg.predictor import joint_torques, predict_torques
from controller.errors import InputError
from protocols import metrics

GOOD = H.HillParams(c1_n=800, c2_m=0.03, c3_m=0.12, se_a1_n=20, se_a2_per_m=120, se_a3_m=0.2,
                    pe_a1_n=2, pe_a2_per_m=30, pe_a3_m=0.33, v_max_mps=1.2)


def test_the_batch_muscle_is_the_scalar_one_step_by_step():
    rng = np.random.default_rng(0)
    n = 200
    l_mt = 0.32 + 0.02 * np.sin(np.linspace(0, 6, n))[:, None]
    act = np.clip(0.5 + 0.4 * np.sin(np.linspace(0, 9, n)) + 0.05 * rng.standard_normal(n), 0, 1)[:, None]
    restart = np.zeros(n, dtype=bool)
    restart[120] = True
    force, l_ce = H.forces(GOOD.vector()[None], l_mt, act, 0.01, H.BISECTIONS, restart)
    prev = None
    for i in range(n):
        if i == 0 or restart[i]:
            prev = H.static_ce_length(l_mt[i, 0], act[i, 0], GOOD)
        f, prev = H.muscle_force(l_mt[i, 0], act[i, 0], prev, 0.01, GOOD)
        assert force[i, 0] == pytest.approx(f, rel=1e-12, abs=1e-9) and l_ce[i, 0] == pytest.approx(prev, abs=1e-15)
    assert force.max() > 100  # the muscle pulled


def test_eq_6_11_sums_force_times_moment_arm():
    rng = np.random.default_rng(1)
    force, arms = rng.uniform(0, 500, (5, 7)), rng.uniform(-0.05, 0.05, (5, 7, 4))
    tau = joint_torques(force, arms)
    for i in range(5):
        for j in range(4):
            assert tau[i, j] == pytest.approx(sum(force[i, m] * arms[i, m, j] for m in range(7)), rel=1e-12)
    p = np.tile(GOOD.vector(), (7, 1))
    got = predict_torques(p, np.full((5, 7), 0.33), arms, np.full((5, 7), 0.5), 0.01)
    f, _ = H.forces(p, np.full((5, 7), 0.33), np.full((5, 7), 0.5), 0.01)
    assert np.allclose(got, joint_torques(f, arms), rtol=1e-12)


def test_the_sensors_joint_torques_do_the_sensors_work():
    """Gamma . qd (joint power) equals sum_k f_k . v_k + m_k . w_k (the interaction power)."""
    arm = model.arm("right")
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 201)
    q0, dq = model.random_configurations(arm, 1, rng)[0], rng.uniform(-0.5, 0.5, 7)
    q = q0 + np.outer(np.sin(t), dq)
    wrench = rng.uniform(-10, 10, (len(t), 4, 6))
    gamma = FT.interaction_torques(arm, q, wrench)
    qd = np.gradient(q, t, axis=0)
    pos, rot, _, _ = metrics.sensor_kinematics(arm, q)
    power = metrics.interaction_power(t, pos, rot, wrench).sum(axis=1)
    inner = slice(5, -5)  # central differences on both sides
    assert np.allclose(np.einsum("nj,nj->n", gamma, qd)[inner], power[inner], atol=1e-3 * np.abs(power).max())


def test_the_limb_gravity_regressor_is_the_gradient_of_its_potential_energy():
    """Holding a unit first moment along a segment takes tau_j = dV/dq_j, V = g z (the moment's height)."""
    arm = model.arm("right")
    q = model.random_configurations(arm, 5, np.random.default_rng(3))
    reg = FT.limb_gravity_regressor(arm, q)

    def heights(qq):
        links, _, _, _ = F.batch(arm, qq)
        elbow, wrist = links[:, 3, :3, 3], links[:, 4, :3, 3]
        up = elbow[:, 2] / np.linalg.norm(elbow, axis=1)
        fore = (wrist - elbow)[:, 2] / np.linalg.norm(wrist - elbow, axis=1)
        return model.GRAVITY_MPS2 * np.column_stack([up, fore])

    h = 1e-6
    for j in range(4):
        dq = np.zeros(7)
        dq[j] = h
        grad = (heights(q + dq) - heights(q - dq)) / (2 * h)
        assert np.allclose(reg[:, j, :], grad, atol=1e-6)
    assert np.all(reg[:, 3, 0] == 0.0)  # the upper arm hangs from the shoulder: no elbow torque


def test_winters_limb_moments_match_the_mock_patients_arm_within_ten_percent():
    from server.sim import config as C
    from server.sim.patient import human_arm

    cfg = C.load("p01_mild")
    h = human_arm(cfg)
    m, com = np.array(h.link_mass_kg), np.array(h.link_com0_m)
    elbow = np.array(h.elbow0_m)
    true_upper = float(np.sum(m[2:] * 0) + m[2] * -(com[2, 2] - h.shoulder_m[2]) + m[3:].sum() * cfg.upper_arm_m)
    true_fore = float(np.sum(m[3:] * -(com[3:, 2] - elbow[2])))
    got = FT.limb_moments(cfg.mass_kg, cfg.upper_arm_m, cfg.forearm_m)
    assert got[0] == pytest.approx(true_upper, rel=0.10) and got[1] == pytest.approx(true_fore, rel=0.10)


def test_the_quick_validity_check_agrees_with_the_exact_one():
    rng = np.random.default_rng(4)
    start, lo, hi = FT.parameter_box()
    agree = 0
    for _ in range(60):
        p9 = FT.from_unit(rng.random(start.shape), lo, hi)
        quick = FT.validity_margins(p9) > 0
        exact = np.array([H.valid(H.HillParams(*row)) for row in FT.full_params(p9)])
        agree += int(np.sum(quick == exact))
    assert agree >= 0.99 * 60 * 7
    assert np.all(FT.validity_margins(start) > 0)


def _synthetic(seed: int, n_trials: int = 6, rate_hz: float = 25.0):
    """Training data generated by the fit's own model from known parameters: the device moving
    through smooth random postures, random smooth activations, no noise."""
    rng = np.random.default_rng(seed)
    arm = model.arm("right")
    start, lo, hi = FT.parameter_box()
    truth = FT.from_unit(np.clip(FT.to_unit(start, lo, hi) + rng.uniform(-0.15, 0.15, start.shape), 0, 1), lo, hi)
    per = int(4 * rate_hz)
    n = n_trials * per
    t = np.arange(n) / rate_hz
    q = np.zeros((n, 7))
    base = np.radians([30, 10, 20, 60, 0, 0, 0])
    for j, amp in enumerate(np.radians([25, 15, 20, 35, 20])):
        q[:, j] = base[j] + amp * np.sin(2 * math.pi * t / rng.uniform(3, 6) + rng.uniform(0, 6))
    act = np.clip(0.3 + 0.25 * np.sin(2 * math.pi * t[:, None] / rng.uniform(1.5, 4, 7) + rng.uniform(0, 6, 7)), 0, 1)
    lengths, arms = paths.lengths_and_moment_arms(q)
    restart = (np.arange(n) % per) == 0
    force, _ = H.forces(FT.full_params(truth), lengths, act, 1 / rate_hz, FT.FIT_BISECTIONS, restart)
    tau_muscles = joint_torques(force, arms[:, :, :4])
    gravity = FT.limb_gravity_regressor(arm, q)
    moments = np.array([0.75, 0.28])
    data = FT.TrainingData(t_s=t, q_rad=q, activation=act, envelope_v=act, tau_sensor_nm=tau_muscles - gravity @ moments,
                           gravity=gravity, lengths_m=lengths, moment_arms_m=arms[:, :, :4],
                           trial=np.arange(n) // per, repetition=(np.arange(n) // per) // 2, restart=restart,
                           dt_s=1 / rate_hz, mvc_v=np.ones(7), limb_moments_kg_m=moments)
    return data, truth


def test_the_fit_recovers_the_torques_of_a_model_it_generated():
    data, truth = _synthetic(5)
    result = FT.fit(data, "cma", seed=0, max_evaluations=2500)
    assert result.valid
    held = np.array(result.r2_held_out)[[0, 1, 3]]
    zero = FT.Problem(data, FT.split(data)[0]).zero_cost
    print("synthetic fit: held-out R2", result.r2_held_out, "cost / zero-model cost", result.cost / zero)
    assert np.all(held > 0.95), result.r2_held_out
    assert result.cost < 0.05 * zero
    assert [c for _, c in result.history] == sorted((c for _, c in result.history), reverse=True)


def test_the_one_muscle_probes_give_the_whole_models_finite_differences():
    """``value_and_gradient`` recomputes only the probed parameter's muscle; its slopes equal the
    forward differences of the whole cost (every muscle recomputed) at the same step."""
    data, _ = _synthetic(8)
    prob = FT.Problem(data, FT.split(data)[0])
    rng = np.random.default_rng(2)
    u = np.clip(prob.u0 + rng.normal(0.0, 0.05, prob.dim), 0.0, 1.0)
    cost, grad = prob.value_and_gradient(u)
    assert cost == pytest.approx(prob(u), rel=1e-12)
    for k in rng.choice(prob.dim, 12, replace=False):
        du = FT.FD_STEP if u[k] + FT.FD_STEP <= 1.0 else -FT.FD_STEP
        uk = u.copy()
        uk[k] += du
        assert grad[k] == pytest.approx((prob(uk) - cost) / du, rel=1e-6, abs=1e-6 * abs(cost)), k


def test_the_default_gradient_fit_recovers_a_model_it_generated():
    data, truth = _synthetic(5)
    result = FT.fit(data, seed=0, max_evaluations=1500)
    assert result.method == "lbfgs" and result.valid
    held = np.array(result.r2_held_out)[[0, 1, 3]]
    zero = FT.Problem(data, FT.split(data)[0]).zero_cost
    assert np.all(held > 0.95), result.r2_held_out
    assert result.cost < 0.05 * zero and result.evaluations <= 1500 + 1 + 63 / 7


def test_the_factored_linear_solve_is_the_least_squares_one():
    """Each evaluation solves the linear terms through the design's pseudo-inverse, factored once;
    its cost is ``_fit_linear``'s (numpy's lstsq) for any model torque."""
    data, _ = _synthetic(7)
    prob = FT.Problem(data, FT.split(data)[0])
    rng = np.random.default_rng(0)
    for scale in (0.0, 1.0, 30.0):
        tau = scale * rng.normal(size=prob._tau.shape)
        ref, _ = FT._fit_linear(tau, prob._tau, prob._design)
        assert prob.linear_cost(tau) == pytest.approx(ref, rel=1e-9)


def test_the_methods_and_their_bounds_are_checked_by_name():
    data, _ = _synthetic(6, n_trials=4)
    with pytest.raises(InputError, match="method"):
        FT.fit(data, "newton")
    with pytest.raises(InputError, match="max_evaluations"):
        FT.fit(data, "cma", max_evaluations=1)
    one_rep = FT.TrainingData(**{**data.__dict__, "repetition": np.zeros_like(data.repetition)})
    with pytest.raises(InputError, match="repetition"):
        FT.fit(one_rep, "cma", max_evaluations=20)
