"""The admittance laws (controller/admittance.py) checked by what they mean: eq. 4.1 puts the
cuff's force on the wrist's sphere, eq. 4.25-4.30 is the virtual work of the wrenches (against
finite differences of the forward kinematics, not the Jacobians the code uses), the swivel
torque of eq. 4.21-4.22 is the work done per radian of swivel (finite differences through the
IK), and the task step never jumps: an answer of the IK that would is refused and the last
valid target held."""

import math

import numpy as np
import pytest

from controller import admittance as A
from controller import kinematics as K
from controller.frames import FrameSet
from controller.ik import IkConsts
from controller.model import SENSOR_NAMES, arm, random_configurations

RNG = np.random.default_rng(4)


def _unit(v):
    return v / np.linalg.norm(v)


def test_eq_4_1_puts_the_cuff_force_on_the_wrist_sphere():
    shoulder = np.zeros(3)
    for _ in range(500):
        sensor, wrist, f = RNG.normal(size=3) * 0.3, RNG.normal(size=3) * 0.5, RNG.normal(size=3) * 20
        out = np.empty(3)
        A.upper_force_at_wrist(f, sensor, shoulder, wrist, out)
        u, w = _unit(sensor), _unit(wrist)
        tangential = f - (f @ u) * u
        assert abs(out @ w) < 1e-9 * np.linalg.norm(f)  # tangent to the wrist's sphere
        assert np.linalg.norm(out) == pytest.approx(np.linalg.norm(tangential), rel=1e-12)
        normal = _unit(np.cross(u, w))  # eq. 4.1's x: normal to the arm's plane, kept
        assert out @ normal == pytest.approx(tangential @ normal, abs=1e-9)
        radial = np.empty(3)
        A.upper_force_at_wrist(5.0 * u, sensor, shoulder, wrist, radial)  # the mechanism resists it
        assert np.linalg.norm(radial) < 1e-12
    same = np.empty(3)  # an arm straight along the cuff's radius: only the radial part goes
    A.upper_force_at_wrist(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, -0.2]), shoulder,
                           np.array([0.0, 0.0, -0.5]), same)
    assert np.allclose(same, [1.0, 2.0, 0.0])


def _weights(w=(1.0, 1.0, 1.0, 1.0)):
    p = np.zeros(A.N_JOINT_PARAMS)
    p[A.J_W0:A.J_W0 + 4] = w
    return p


def test_eq_4_25_to_4_30_is_the_virtual_work_of_the_four_wrenches():
    a = arm("right")
    fs = FrameSet(a)
    index = np.array([fs.c.index[n] for n in SENSOR_NAMES])
    h = 1e-6
    for q in random_configurations(a, 20, RNG):
        fs.update(q)
        wrench = RNG.normal(size=(4, 6)) * np.array([10, 10, 10, 0.5, 0.5, 0.5])
        weights = RNG.uniform(0.2, 2.0, 4)
        gamma = np.empty(7)
        A.joint_torque_kernel(wrench, fs.jac, index, _weights(weights), gamma)
        base = K.forward(a, q)
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            moved = K.forward(a, q + dq)
            work = 0.0
            for k, name in enumerate(SENSOR_NAMES):
                dp = (moved.frames[name][:3, 3] - base.frames[name][:3, 3]) / h
                dr = moved.frames[name][:3, :3] @ base.frames[name][:3, :3].T
                omega = np.array([dr[2, 1] - dr[1, 2], dr[0, 2] - dr[2, 0], dr[1, 0] - dr[0, 1]]) / (2 * h)
                work += weights[k] * (wrench[k, :3] @ dp + wrench[k, 3:] @ omega)
            assert gamma[j] == pytest.approx(work, abs=1e-5 * (1 + abs(work)))


def _task_params(**kw):
    p = np.zeros(A.N_TASK_PARAMS)
    p[A.P_W0:A.P_W0 + 4] = 1.0
    p[A.P_KI], p[A.P_MAXE], p[A.P_DECAY] = 0.02, 0.03, 0.5
    p[A.P_KO], p[A.P_MAXO], p[A.P_KS], p[A.P_MAXS] = 1.0, 0.3, 0.5, 0.3
    p[A.P_TABLE_Z] = -0.45
    for k, v in kw.items():
        p[getattr(A, k)] = v
    return p


def test_the_swivel_torque_is_the_work_per_radian_of_swivel():
    """Eq. 4.21-4.22 with the upper cuff alone (a rigid part of the arm's triangle, which a swivel
    turns about n): tau_n = dW/dphi, W the cuff's wrench's work along the IK's swivel motion."""
    a = arm("right")
    fs = FrameSet(a)
    index = np.array([fs.c.index[n] for n in SENSOR_NAMES])
    p = _task_params(P_W1=0.0, P_W2=0.0, P_W3=0.0)
    checked = 0
    for q in random_configurations(a, 40, RNG):
        if q[3] < 0.3:
            continue  # a nearly straight elbow: the swivel is ill-defined
        fs.update(q)
        phi = K.swivel_angle(a, q)
        tool = fs.pose("tool").copy()
        wrench = np.zeros((4, 6))
        wrench[0] = RNG.normal(size=6) * np.array([10, 10, 10, 0.5, 0.5, 0.5])
        f_e, tau_w = np.empty(3), np.empty(3)
        tau_n = A.task_inputs_kernel(wrench, fs.frames, index, fs.links[0, :3, 3], fs.links[4, :3, 3], tool[2, 3], p,
                                     f_e, tau_w)
        h = 1e-6
        q2 = K.inverse(a, tool, phi + h)
        jac = fs.jacobian("upper_sensor")
        work = wrench[0] @ (jac @ ((q2 - q) / h))
        assert tau_n == pytest.approx(work, abs=1e-4 * (1 + abs(work)))
        checked += 1
    assert checked >= 10


def _est(a, q):
    fs = FrameSet(a)
    fs.update(q)
    return fs, np.array([fs.c.index[n] for n in SENSOR_NAMES]), fs.c.index["tool"]


def _step(a, fs, index, tool_index, p, s, wrench, ik, q, target=None):
    lim = np.array(a.joint_limits_rad)
    q_des, qd_des = np.empty(7), np.empty(7)
    ok = A.task_step_kernel(p, 0.001, wrench, fs.frames, index, tool_index, fs.links, fs.axes, q, np.zeros(7),
                            K.swivel_angle(a, q), np.full(3, math.nan) if target is None else target, ik.w, ik.pts,
                            ik.tool0_inv, ik.branch, ik.lengths, np.ascontiguousarray(lim[:, 0]),
                            np.ascontiguousarray(lim[:, 1]), s, q_des, qd_des)
    return ok, q_des, qd_des


def test_with_no_force_the_task_target_is_the_current_pose():
    a = arm("right")
    q = np.radians([20.0, 30.0, 10.0, 60.0, 10.0, -10.0, 5.0])
    fs, index, tool_index = _est(a, q)
    s, ik = np.zeros(A.N_TASK_STATE), IkConsts(a)
    A.task_reset_kernel(s, fs.links, fs.frames[tool_index, :3, :3], K.swivel_angle(a, q), q)
    for _ in range(50):
        ok, q_des, qd_des = _step(a, fs, index, tool_index, _task_params(), s, np.zeros((4, 6)), ik, q)
        assert ok
    assert np.max(np.abs(q_des - q)) < 1e-9 and np.max(np.abs(qd_des)) < 1e-6


def test_a_push_moves_the_wrist_target_along_it_and_saturates():
    a = arm("right")
    q = np.radians([20.0, 30.0, 10.0, 60.0, 10.0, -10.0, 5.0])
    fs, index, tool_index = _est(a, q)
    s, ik = np.zeros(A.N_TASK_STATE), IkConsts(a)
    A.task_reset_kernel(s, fs.links, fs.frames[tool_index, :3, :3], K.swivel_angle(a, q), q)
    wrench = np.zeros((4, 6))
    wrench[1, :3] = (0.0, 10.0, 0.0)  # the forearm cuff pushed forward by 10 N, the device held still
    for _ in range(2000):
        ok, q_des, _ = _step(a, fs, index, tool_index, _task_params(), s, wrench, ik, q)
        assert ok
    lead = s[A.S_Z:A.S_Z + 3] - fs.links[4, :3, 3]
    assert np.linalg.norm(lead) == pytest.approx(0.03, rel=1e-9)  # saturated at max_lead
    assert _unit(lead) @ np.array([0.0, 1.0, 0.0]) > 0.999
    wrist_des = K.forward(a, q_des).wrist
    assert np.linalg.norm(wrist_des - s[A.S_Z:A.S_Z + 3]) < 1e-9  # the IK put the wrist on the target


def test_an_ik_answer_that_would_jump_is_refused_and_the_target_held():
    a = arm("right")
    q = np.radians([20.0, 30.0, 10.0, 60.0, 10.0, -10.0, 5.0])
    fs, index, tool_index = _est(a, q)
    s, ik = np.zeros(A.N_TASK_STATE), IkConsts(a)
    A.task_reset_kernel(s, fs.links, fs.frames[tool_index, :3, :3], K.swivel_angle(a, q), q)
    held = q + 0.2  # the last valid target, far from what the IK now answers (as after a branch change)
    s[A.S_QV:A.S_QV + 7] = held
    s[A.S_QP:A.S_QP + 7] = held
    wrench = np.zeros((4, 6))
    wrench[2, :3] = (0.0, 0.0, 30.0)
    for _ in range(100):
        ok, q_des, qd_des = _step(a, fs, index, tool_index, _task_params(), s, wrench, ik, q)
        assert not ok and np.array_equal(q_des, held) and np.all(np.isfinite(qd_des))
    assert np.allclose(s[A.S_Z:A.S_Z + 3], s[A.S_ZV:A.S_ZV + 3])  # no windup beyond the held target


def test_pushing_out_of_the_shell_keeps_the_elbow_flexed_and_never_jumps():
    a = arm("right")
    q = np.radians([10.0, 60.0, 0.0, 15.0, 0.0, 0.0, 0.0])  # nearly straight, reaching forward
    fs, index, tool_index = _est(a, q)
    s, ik = np.zeros(A.N_TASK_STATE), IkConsts(a)
    A.task_reset_kernel(s, fs.links, fs.frames[tool_index, :3, :3], K.swivel_angle(a, q), q)
    wrench = np.zeros((4, 6))
    wrench[2, :3] = 40.0 * _unit(fs.links[4, :3, 3] - fs.links[0, :3, 3])  # pull the hand straight out
    last = q.copy()
    for _ in range(3000):
        ok, q_des, _ = _step(a, fs, index, tool_index, _task_params(P_MAXE=0.08), s, wrench, ik, q)
        assert np.all(np.isfinite(q_des)) and np.max(np.abs(q_des - last)) <= A.MAX_IK_STEP_RAD + 1e-12
        last = q_des.copy()
        q = q_des.copy()  # a device that tracks perfectly
        fs.update(q)
    assert q[3] >= A.MIN_ELBOW_RAD - 1e-6  # the elbow stops short of straight
    lim = np.array(a.joint_limits_rad)
    assert np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])
