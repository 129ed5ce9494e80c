"""The admittance laws (controller/admittance.py) checked by what they mean: eq. 4.1 puts the
cuff's force on the wrist's sphere, eq. 4.25-4.30 is the virtual work of the wrenches (against
finite differences of the forward kinematics, not the Jacobians the code uses), the swivel
torque of eq. 4.21-4.22 is the work done per radian of swivel (finite differences through the
IK), and the task step never jumps: an answer of the IK that would is refused and the last
valid target held."""

import math

import numpy as np
import pytest

from controller import kinematics as K
from controller.admittance import joint as J
from controller.admittance import task as T
from controller.frames import FrameSet
from controller.ik import IkConsts
from controller.model import SENSOR_NAMES, arm, random_configurations
from controller.modes import get

RNG = np.random.default_rng(4)
DEFAULT_KI = get("task-admittance").defaults()["gain"]  # m/(N s)


def _unit(v):
    return v / np.linalg.norm(v)


def test_eq_4_1_puts_the_cuff_force_on_the_wrist_sphere():
    shoulder = np.zeros(3)
    for _ in range(500):
        sensor, wrist, f = RNG.normal(size=3) * 0.3, RNG.normal(size=3) * 0.5, RNG.normal(size=3) * 20
        out = np.array(T.upper_force_at_wrist(f, sensor, shoulder, wrist))
        u, w = _unit(sensor), _unit(wrist)
        tangential = f - (f @ u) * u
        assert abs(out @ w) < 1e-9 * np.linalg.norm(f)  # tangent to the wrist's sphere
        assert np.linalg.norm(out) == pytest.approx(np.linalg.norm(tangential), rel=1e-12)
        normal = _unit(np.cross(u, w))  # eq. 4.1's x: normal to the arm's plane, kept
        assert out @ normal == pytest.approx(tangential @ normal, abs=1e-9)
        radial = T.upper_force_at_wrist(5.0 * u, sensor, shoulder, wrist)  # the mechanism resists it
        assert np.linalg.norm(radial) < 1e-12
    # an arm straight along the cuff's radius: only the radial part goes
    same = T.upper_force_at_wrist(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, -0.2]), shoulder,
                                  np.array([0.0, 0.0, -0.5]))
    assert np.allclose(same, [1.0, 2.0, 0.0])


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
        J.torque_kernel(wrench, fs.jac, index, weights, gamma)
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
    p = np.zeros(T.N_PARAMS)
    p[T.P_W0:T.P_W0 + 4] = 1.0
    p[T.P_KI], p[T.P_MAXE], p[T.P_DECAY] = 0.015, 0.03, 0.5
    p[T.P_KO], p[T.P_MAXO], p[T.P_KS], p[T.P_MAXS] = 1.0, 0.3, 0.5, 0.3
    p[T.P_TABLE_Z] = -0.45
    p[T.P_DAMP2] = T.statics_damping_m2(DEFAULT_KI)  # the default k_i's
    for k, v in kw.items():
        p[getattr(T, k)] = v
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
        _, _, tau_n = T.inputs(wrench, fs.frames, index, fs.links[0, :3, 3], fs.links[4, :3, 3], fs.axes[4], p)
        h = 1e-6
        q2 = K.inverse(a, tool, phi + h)
        jac = fs.jacobian("upper_sensor")
        work = wrench[0] @ (jac @ ((q2 - q) / h))
        assert tau_n == pytest.approx(work, abs=1e-4 * (1 + abs(work)))
        checked += 1
    assert checked >= 10


def test_the_forearm_cuff_turns_the_hand_by_the_work_per_radian_of_pronation():
    """The forearm cuff rides on link 5: its share of tau_w is about joint 5's axis only, and its size
    is the work its wrench does per radian of joint 5 (finite differences of the forward kinematics);
    the handle's and the tip's shares are eq. 4.10's."""
    a = arm("right")
    fs = FrameSet(a)
    index = np.array([fs.c.index[n] for n in SENSOR_NAMES])
    p = _task_params(P_W0=0.0, P_W2=0.0, P_W3=0.0)
    for q in random_configurations(a, 20, RNG):
        fs.update(q)
        axis = fs.axes[4].copy()
        wrench = np.zeros((4, 6))
        wrench[1] = RNG.normal(size=6) * np.array([10, 10, 10, 0.5, 0.5, 0.5])
        args = (fs.frames, index, fs.links[0, :3, 3].copy(), fs.links[4, :3, 3].copy(), axis, p)
        _, tau_w, _ = T.inputs(wrench, *args)
        tau_w = np.array(tau_w)
        assert np.linalg.norm(np.cross(tau_w, axis)) < 1e-9 * (1 + np.linalg.norm(tau_w))  # about the axis only
        h = 1e-6
        before = fs.pose("forearm_sensor").copy()
        fs.update(q + h * np.eye(7)[4])
        after = fs.pose("forearm_sensor").copy()
        # the (world-frame) wrench's work along the cuff's motion: f . dx + tau . dtheta
        dx = (after[:3, 3] - before[:3, 3]) / h
        dr = after[:3, :3] @ before[:3, :3].T
        dtheta = np.array([dr[2, 1] - dr[1, 2], dr[0, 2] - dr[2, 0], dr[1, 0] - dr[0, 1]]) / (2 * h)
        work = wrench[1, :3] @ dx + wrench[1, 3:] @ dtheta
        assert tau_w @ axis == pytest.approx(work, abs=1e-4 * (1 + abs(work)))
        _, no_turn, _ = T.inputs(wrench, *args[:-1], _task_params(P_W0=0.0, P_W1=0.0, P_W2=0.0, P_W3=0.0))
        assert np.linalg.norm(no_turn) == 0.0  # its weight 0: the cuff does not turn the hand


def test_the_statics_force_is_the_damped_least_squares_wrist_force_of_the_joint_torques():
    """f = argmin |J^T f - gamma[:4]|^2 + lambda^2 |f|^2, J the wrist's Jacobian of joints 1-4 taken
    from finite differences of the forward kinematics (not the axes the kernel crosses)."""
    a = arm("right")
    fs = FrameSet(a)
    lam, h = math.sqrt(T.statics_damping_m2(DEFAULT_KI)), 1e-7
    for q in random_configurations(a, 20, RNG):
        fs.update(q)
        gamma = RNG.normal(size=7) * 3.0
        f = np.array(T.statics_force_at_wrist(gamma, fs.links, fs.axes, fs.links[4, :3, 3].copy(), lam * lam))
        wrist = K.forward(a, q).links[4][:3, 3]
        jw = np.array([(K.forward(a, q + h * np.eye(7)[j]).links[4][:3, 3] - wrist) / h for j in range(4)]).T
        expected = np.linalg.lstsq(np.vstack([jw.T, lam * np.eye(3)]), np.concatenate([gamma[:4], np.zeros(3)]),
                                   rcond=None)[0]
        assert np.allclose(f, expected, atol=1e-5 * (1 + np.linalg.norm(expected)))


# reaching postures (degrees) and the straps of the cohort (3000 N/m, 5 N m/rad, docs/mock-device.md)
POSTURES = ([30, 40, 10, 70, 0, 0, 0], [60, 30, 30, 90, 0, 0, 0], [20, 60, -10, 50, 0, 0, 0])
STRAPS = np.diag([3000.0] * 3 + [5.0] * 3)


def _pushing(fs, joint):
    """The upper cuff's, the forearm cuff's and the handle's wrenches when the patient's arm (the
    device's kinematics, strapped in at those three) pushes with 1 N m at one joint and the device
    is held still: the arm gives by dq = H^-1 tau, H = sum_k J_k^T K J_k, each strap reads K J_k dq."""
    jac = [fs.jacobian(n).copy() for n in SENSOR_NAMES[:3]]
    tau = np.eye(7)[joint]
    dq = np.linalg.solve(sum(j.T @ STRAPS @ j for j in jac), tau)
    wrench = np.zeros((4, 6))
    for k in range(3):
        wrench[k] = STRAPS @ (jac[k] @ dq)
    return wrench


def test_a_push_at_any_arm_joint_is_read_toward_where_that_joint_moves_the_wrist():
    """The statics reading of the force error points within 60 degrees of the wrist's motion that the
    pushing joint makes, for every one of joints 1-4; eq. 4.6's sum of the cuffs' forces points
    against it for the humerus's rotation (joint 3): the upper cuff's reaction to the turn of the
    forearm outweighs the forearm's and the hand's push (docs/admittance.md)."""
    a = arm("right")
    fs = FrameSet(a)
    index = np.array([fs.c.index[n] for n in SENSOR_NAMES])
    p = _task_params()
    for posture in POSTURES:
        fs.update(np.radians(posture))
        shoulder, wrist = fs.links[0, :3, 3].copy(), fs.links[4, :3, 3].copy()
        for joint in range(4):
            wrench = _pushing(fs, joint)
            gamma = np.empty(7)
            J.torque_kernel(wrench, fs.jac, index, np.ones(4), gamma)
            assert np.allclose(gamma, np.eye(7)[joint], atol=1e-9)  # the straps carry the push whole
            moves = _unit(np.cross(fs.axes[joint], wrist - fs.links[joint, :3, 3]))
            statics = _unit(np.array(T.statics_force_at_wrist(gamma, fs.links, fs.axes, wrist,
                                                                      T.statics_damping_m2(DEFAULT_KI))))
            summed = _unit(np.array(T.inputs(wrench, fs.frames, index, shoulder, wrist, fs.axes[4], p)[0]))
            assert statics @ moves > 0.5, (posture, joint)
            if joint == 2:
                assert summed @ moves < -0.5, posture


def test_the_statics_damping_never_asks_the_elbow_for_more_than_the_joint_law_can():
    """At a straight elbow (the wrist Jacobian's radial singular value 0) an elbow torque moves joint 4
    at k_i / lambda^2 rad/s per N m; at every k_i the UI accepts, as the mode packs it, that is at most
    the joint law's largest arm gain, and lambda does not follow the soft start's ramp."""
    from controller.admittance.modes import _TASK_GAINS
    from controller.admittance.modes import _task_params as packed
    from controller.modes import get

    task, joint = get("task-admittance"), get("joint-admittance").params
    most_joint = next(x.upper for x in joint if x.name == "gain")
    gain = next(x for x in task.params if x.name == "gain")
    for k_i in (gain.lower, 0.01, gain.upper):
        p = packed(task.check_params({"gain": k_i}), False)
        assert p[T.P_KI] / p[T.P_DAMP2] <= most_joint * (1 + 1e-12)
        assert p[T.P_DAMP2] > 0.0
    assert T.P_DAMP2 not in _TASK_GAINS


def test_a_virtual_table_pushes_the_hand_up_only_below_its_top():
    p = _task_params(P_TABLE_Z=-0.45, P_TABLE_K=1000.0)
    assert T.table_force(p, -0.40) == (0.0, 0.0, 0.0)
    assert T.table_force(p, -0.47) == pytest.approx((0.0, 0.0, 20.0))  # 2 cm into it at 1000 N/m
    assert T.table_force(_task_params(P_TABLE_Z=-0.45, P_TABLE_K=0.0), -0.47) == (0.0, 0.0, 0.0)


class _Arm:
    """One arm at q with a task-admittance state reset there, stepped as a device that does not
    move (or, with ``follow``, one that tracks its target perfectly)."""

    def __init__(self, q):
        self.a = arm("right")
        self.q = np.array(q, dtype=float)
        self.fs = FrameSet(self.a)
        self.fs.update(self.q)
        self.index = np.array([self.fs.c.index[n] for n in SENSOR_NAMES])
        self.tool = self.fs.c.index["tool"]
        self.ik = IkConsts(self.a)
        lim = np.array(self.a.joint_limits_rad)
        self.lo, self.hi = np.ascontiguousarray(lim[:, 0]), np.ascontiguousarray(lim[:, 1])
        self.s, self.work = np.zeros(T.N_STATE), np.zeros(T.N_WORK)
        T.reset_kernel(self.s, self.fs.links, self.fs.frames[self.tool], K.swivel_angle(self.a, self.q), self.q)

    def step(self, wrench, p=None, follow=False, phi_eq=math.nan):
        q_des, qd_des, ik = np.empty(7), np.empty(7), self.ik
        ok = T.step_kernel(_task_params() if p is None else p, 0.001, wrench, self.fs.jac, self.fs.frames, self.index, self.tool,
                           self.fs.links, self.fs.axes, self.q, np.zeros(7), K.swivel_angle(self.a, self.q),
                           np.full(3, math.nan), phi_eq, ik.w, ik.pts, ik.tool0_inv, ik.branch, ik.lengths, ik.wrist_in_tool,
                           self.lo, self.hi, self.s, self.work, q_des, qd_des)
        if follow:
            self.q = q_des.copy()
            self.fs.update(self.q)
        return ok, q_des, qd_des


Q = np.radians([20.0, 30.0, 10.0, 60.0, 10.0, -10.0, 5.0])


def test_with_no_force_the_task_target_is_the_current_pose():
    arm_ = _Arm(Q)
    for _ in range(50):
        ok, q_des, qd_des = arm_.step(np.zeros((4, 6)))
        assert ok
    assert np.max(np.abs(q_des - Q)) < 1e-9 and np.max(np.abs(qd_des)) < 1e-6


def test_the_task_step_reads_the_share_it_is_given_through_the_arm():
    """In the step: the filtered force error is (1 - share) eq. 4.6's sum + share the statics force,
    and the humerus's push (joint 3, 10 N m, the device held still) leads the wrist target along the
    joint's motion read through the arm, against it read as the sum."""
    q = np.radians(POSTURES[0])
    filtered, lead_along = {}, {}
    for share in (0.0, 0.5, 1.0):
        arm_ = _Arm(q)
        wrench = 10.0 * _pushing(arm_.fs, 2)
        for _ in range(100):
            ok, _, _ = arm_.step(wrench, _task_params(P_STATICS=share))
            assert ok
        wrist = arm_.fs.links[4, :3, 3]
        moves = _unit(np.cross(arm_.fs.axes[2], wrist - arm_.fs.links[2, :3, 3]))
        filtered[share] = arm_.s[T.S_F:T.S_F + 3].copy()
        lead_along[share] = (arm_.s[T.S_Z:T.S_Z + 3] - wrist) @ moves
    assert np.allclose(filtered[0.5], 0.5 * (filtered[0.0] + filtered[1.0]), atol=1e-9)
    assert lead_along[1.0] > 0.0 > lead_along[0.0], lead_along


def test_a_push_moves_the_wrist_target_along_it_and_saturates():
    arm_ = _Arm(Q)
    wrench = np.zeros((4, 6))
    wrench[1, :3] = (0.0, 10.0, 0.0)  # the forearm cuff pushed forward by 10 N, the device held still
    for _ in range(2000):
        ok, q_des, _ = arm_.step(wrench)
        assert ok
    lead = arm_.s[T.S_Z:T.S_Z + 3] - arm_.fs.links[4, :3, 3]
    assert np.linalg.norm(lead) <= 0.03 + 1e-12  # saturated at max_lead
    n = _unit(arm_.fs.links[4, :3, 3] - arm_.fs.links[0, :3, 3])
    tangential, push = lead - (lead @ n) * n, np.array([0.0, 1.0, 0.0]) - n[1] * n
    assert _unit(tangential) @ _unit(push) > 0.999 and lead @ n > 0  # along the push, outward
    ik_answer = arm_.s[T.S_QIK:T.S_QIK + 7]
    # its radial part is what turns the elbow by MAX_ELBOW_LEAD_RAD to first order (the 2.6 cm
    # tangential part adds its own second-order reach: measured 0.110 rad; unlimited, the 3 cm lead
    # would have asked for about 0.2)
    assert abs(ik_answer[3] - Q[3]) == pytest.approx(T.MAX_ELBOW_LEAD_RAD, rel=0.15)
    ik_answer = arm_.s[T.S_QIK:T.S_QIK + 7]  # the IK put the wrist on the target ...
    assert np.linalg.norm(K.forward(arm_.a, ik_answer).wrist - arm_.s[T.S_Z:T.S_Z + 3]) < 1e-9
    speed = np.array(T.TARGET_SPEED_RADPS) * 0.001  # ... and the joint target goes there at its speed limit
    assert np.all(np.abs(q_des - Q) <= 2000 * speed + 1e-12) and np.max(np.abs(q_des - ik_answer)) < 1e-12


def test_an_ik_answer_that_would_jump_is_refused_and_the_target_held():
    arm_ = _Arm(Q)
    held = Q + 0.2  # the IK's last valid answer, far from what it now answers (as after a branch change)
    arm_.s[T.S_QIK:T.S_QIK + 7] = held
    arm_.s[T.S_QV:T.S_QV + 7] = held
    arm_.s[T.S_QP:T.S_QP + 7] = held
    wrench = np.zeros((4, 6))
    wrench[2, :3] = (0.0, 0.0, 30.0)
    for _ in range(T.REANCHOR_AFTER - 1):
        ok, q_des, qd_des = arm_.step(wrench)
        assert not ok and np.array_equal(q_des, held) and np.all(np.isfinite(qd_des))
        assert np.allclose(arm_.s[T.S_Z:T.S_Z + 3], arm_.s[T.S_ZV:T.S_ZV + 3])  # no windup beyond the held target
    # then, never a lock: the task target starts again from the arm's pose and the joint target goes
    # there at its speed limit
    ok, q_des, _ = arm_.step(wrench)
    assert not ok and arm_.s[T.S_REFUSED] == T.REANCHOR_AFTER and arm_.s[T.S_RUN] == 0
    assert np.allclose(arm_.s[T.S_Z:T.S_Z + 3], arm_.fs.links[4, :3, 3])
    speed = np.array(T.TARGET_SPEED_RADPS) * 0.001
    assert np.allclose(held - q_des, speed)  # one step toward the arm (held = Q + 0.2 on every joint)
    ok, _, _ = arm_.step(wrench)
    assert ok  # the IK's answers near the arm's pose are valid again


def test_pushing_out_of_the_shell_keeps_the_elbow_flexed_and_never_jumps():
    arm_ = _Arm(np.radians([10.0, 60.0, 0.0, 15.0, 0.0, 0.0, 0.0]))  # nearly straight, reaching forward
    wrench = np.zeros((4, 6))
    wrench[2, :3] = 40.0 * _unit(arm_.fs.links[4, :3, 3] - arm_.fs.links[0, :3, 3])  # pull the hand straight out
    last = arm_.q.copy()
    speed = np.array(T.TARGET_SPEED_RADPS) * 0.001
    for _ in range(3000):
        ok, q_des, _ = arm_.step(wrench, _task_params(P_MAXE=0.08), follow=True)
        assert np.all(np.isfinite(q_des)) and np.all(np.abs(q_des - last) <= speed + 1e-12)
        last = q_des.copy()
    assert arm_.q[3] >= T.MIN_ELBOW_RAD - 1e-6  # the elbow stops short of straight
    assert arm_.q[3] < T.MIN_ELBOW_RAD + 0.02  # ... having been pulled to it
    lim = np.array(arm_.a.joint_limits_rad)
    assert np.all(arm_.q >= lim[:, 0]) and np.all(arm_.q <= lim[:, 1])


def test_task_space_hands_over_to_joint_space_near_a_straight_elbow_with_hysteresis():
    from types import SimpleNamespace

    from controller import modes as M
    from controller.decoupling import Decoupler
    from controller.estimate import Estimate
    from controller.gravity import table_parameters

    a = arm("right")
    dec = Decoupler(a)
    est = Estimate(a, table_parameters(a), dec.position_inv)
    mode = M.get("task-admittance")
    p = mode.check_params({})

    def at(elbow_deg, ticks):
        q = np.radians([10.0, 20.0, 0.0, elbow_deg, 0.0, 0.0, 0.0])
        sample = SimpleNamespace(t_s=0.0, angle_motor_rad=dec.position @ q, velocity_motor_radps=np.zeros(7),
                                 enable=True, brakes_engaged=False, wrenches_in_sensor=np.zeros((4, 6)),
                                 emg_v=np.zeros((0, 7)))
        for _ in range(ticks):
            est.update(sample, 0.001)
            est.pressed = False
            mode.step(st, est, p, {}, M.ModeCommand())
        return st.share

    est.update(SimpleNamespace(t_s=0.0, angle_motor_rad=dec.position @ np.radians([10, 20, 0, 40, 0, 0, 0]),
                               velocity_motor_radps=np.zeros(7), enable=True, brakes_engaged=False,
                               wrenches_in_sensor=np.zeros((4, 6)), emg_v=np.zeros((0, 7))), 0.001)
    st = mode.init(est, p, {})
    assert at(40.0, 10) == 1.0
    assert at(8.0, 100) == pytest.approx(0.5, abs=0.01)  # fading out over 0.2 s
    assert at(8.0, 110) == 0.0
    assert at(15.0, 300) == 0.0  # inside the band: stays with the joint-space law
    assert at(20.0, 100) == pytest.approx(0.5, abs=0.01) and at(15.0, 100) == 1.0  # back, and stays


def test_the_joint_law_takes_over_as_a_freshly_pressed_joint_space_mode_would():
    """At a handover to joint space the cuffs may be pushing hard (the task law lagged the arm on a
    fast return): the joint law's gains ramp up from the fade's start as after a press, so its target
    0.2 s into the fade is the joint-space mode's 0.2 s after a press with the same push (without
    the ramp it led by up to five times as much, to the lead's saturation, and whipped joint 7 on the
    cohort's subject 2)."""
    from types import SimpleNamespace

    from controller import modes as M
    from controller.decoupling import Decoupler
    from controller.estimate import Estimate
    from controller.gravity import table_parameters

    a = arm("right")
    dec = Decoupler(a)
    push = np.zeros((4, 6))
    push[1, :3] = (3.0, 8.0, -2.0)  # the forearm cuff, in its frame

    def sample(elbow_deg):
        return SimpleNamespace(t_s=0.0, angle_motor_rad=dec.position @ np.radians([10.0, 20.0, 0.0, elbow_deg, 0.0, 0.0, 0.0]),
                               velocity_motor_radps=np.zeros(7), enable=True, brakes_engaged=False,
                               wrenches_in_sensor=push, emg_v=np.zeros((0, 7)))

    def run(name, elbows):
        est = Estimate(a, table_parameters(a), dec.position_inv)
        est.update(sample(elbows[0]), 0.001)
        mode = M.get(name)
        p = mode.check_params({})
        st = mode.init(est, p, {})
        for e in elbows:
            est.update(sample(e), 0.001)
            est.pressed = False
            cmd = M.ModeCommand()
            mode.step(st, est, p, {}, cmd)
        return st, cmd.q_des.copy(), est.q.copy()

    # 0.6 s in task space at 15 degrees of elbow (inside the handover's band), then the fade below 12;
    # the joint-space mode pressed at 15 degrees, then the same 0.2 s below 12
    st, _, q = run("task-admittance", [15.0] * 600 + [11.9] * 200)
    assert st.share == 0.0
    _, fresh, _ = run("joint-admittance", [15.0] + [11.9] * 200)
    lead, lead_fresh = st.joint.q_des - q, fresh - q
    assert np.linalg.norm(lead_fresh) > 1e-3  # the push moves the joint-space target
    assert np.allclose(lead, lead_fresh, rtol=0.03, atol=1e-6), (lead, lead_fresh)


def test_eq_5_45_the_swivel_target_is_the_prediction_plus_the_elbows_give():
    """With swivel support the swivel target is phi_eq, the elbow's torque about the shoulder-wrist
    axis adds a lead that integrates it (k_s) up to the give, and the lead returns to phi_eq at
    the return rate once the torque stops: at steady state phi - phi_eq = (k_s / r) tau (eq. 5.45)."""
    arm_ = _Arm(Q)
    phi0 = K.swivel_angle(arm_.a, Q)
    p = _task_params(P_KPS=2.0, P_MAXS=1.0)  # r = 2 /s, give 1 rad, k_s = 0.5 rad/(N m s)
    for _ in range(5000):  # the target starts at the arm's swivel: its 0.01 rad lead returns at r
        arm_.step(np.zeros((4, 6)), p, phi_eq=phi0 + 0.01)
    assert arm_.s[T.S_PHI] == pytest.approx(phi0 + 0.01, abs=0.01 * math.exp(-2.0 * 5.0) * 1.01)  # the prediction
    n = (arm_.fs.links[4, :3, 3] - arm_.fs.links[0, :3, 3])
    wrench = np.zeros((4, 6))
    wrench[0, 3:] = 0.4 * n / np.linalg.norm(n)  # 0.4 N m about the swivel axis at the upper cuff
    for _ in range(8000):  # 8 s: four time constants of the return and the filter long settled
        arm_.step(wrench, p, phi_eq=phi0 + 0.01)
    assert arm_.s[T.S_PHI] - (phi0 + 0.01) == pytest.approx(0.5 / 2.0 * 0.4, rel=0.03)  # (k_s / r) tau
    strong = wrench * 40.0  # (k_s / r) 16 N m = 4 rad: beyond the give
    for _ in range(8000):
        arm_.step(strong, p, phi_eq=phi0 + 0.01)
    assert arm_.s[T.S_PHI] - (phi0 + 0.01) == pytest.approx(1.0, abs=1e-9)  # saturated at the give
    for _ in range(3000):  # let go: back toward the prediction at r
        arm_.step(np.zeros((4, 6)), p, phi_eq=phi0 + 0.01)
    assert abs(arm_.s[T.S_PHI] - (phi0 + 0.01)) < 1.0 * math.exp(-2.0 * 3.0) * 1.2


def test_the_guide_follows_the_mouth_rule_inside_its_interval_at_its_rate():
    from controller.admittance import modes as AM
    from controller.admittance import swivel as SW
    from controller.swivel import mouth_rule

    arm_ = _Arm(Q)
    links, axes = arm_.fs.links, arm_.fs.axes
    mouth_point = arm_.a.shoulder_m + np.array([-0.17, 0.09, 0.16])
    mouth = AM._mouth_model(mouth_point)  # the mouth rule, packed as the mode packs it
    rule = float(mouth_rule(links[0, :3, 3], links[4, :3, 3], mouth_point, axes[0])[0])
    phi = rule - 0.5
    steps = 0
    while abs(phi - rule) > 1e-12:
        nxt = SW.guide_kernel(links, axes, mouth, math.nan, math.nan, 0.001, phi)
        assert abs(nxt - phi) <= 0.001 + 1e-15  # never faster than the rate
        phi, steps = nxt, steps + 1
        assert steps < 600
    assert steps == 500  # 0.5 rad at 1 mrad a tick
    lo, hi = rule - 0.3, rule - 0.1  # the rule outside the interval: the nearer end
    for _ in range(1000):
        phi = SW.guide_kernel(links, axes, mouth, lo, hi, 0.001, phi)
    assert phi == pytest.approx(hi, abs=1e-12)
