"""The compiled kernels against their oracles: Pinocchio (frames, Jacobians, gravity), the numpy
product of exponentials, today's numpy supervisor checks and PID, scipy's filters.

Each test also runs with ``NUMBA_DISABLE_JIT=1`` (the same source as plain Python), in a child
process with fewer configurations (``test_the_same_source_passes_as_plain_python``).
``EXO_KERNEL_CASES`` sets the number of random configurations (10,000 by default)."""

import math
import os
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest
from scipy import signal

from controller import frames as F, kinematics as K, model, swivel
from controller.emg import activation as emg_activation
from controller.errors import SingularConfiguration
from controller.gravity import GravityModel, gravity_torque
from controller.joint_control import FrictionModel, PidGains, PidState, gain_table, joint_torque_kernel, pid_step

CASES = int(os.environ.get("EXO_KERNEL_CASES", "10000"))
TOL = 1e-10
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.mark.parametrize("side", model.SIDES)
def test_frames_and_jacobians_agree_with_pinocchio_and_the_numpy_map(side):
    a = model.arm(side)
    fs = F.FrameSet(a)
    m, ids = K._pinocchio(a)
    d = m.createData()
    names = fs.c.names
    frame_ids = dict(zip(names, ids[7:]))
    worst = {"links": 0.0, "frames": 0.0, "jacobians": 0.0, "poe": 0.0}
    for q in model.random_configurations(a, CASES, np.random.default_rng(1)):
        fs.update(q)
        pin.forwardKinematics(m, d, q)
        pin.updateFramePlacements(m, d)
        pin.computeJointJacobians(m, d, q)
        for k in range(7):
            worst["links"] = max(worst["links"], np.abs(d.oMf[ids[k]].homogeneous - fs.links[k]).max())
        for i, name in enumerate(names):
            fid = frame_ids[name]
            worst["frames"] = max(worst["frames"], np.abs(d.oMf[fid].homogeneous - fs.frames[i]).max())
            jac = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            worst["jacobians"] = max(worst["jacobians"], np.abs(jac - fs.jac[i]).max())
        if CASES <= 1000 or np.random.default_rng(int(q[0] * 1e6) % 1000).random() < 0.05:
            poe = K.forward_poe(a, q)
            worst["poe"] = max(worst["poe"], np.abs(poe.links - fs.links).max())
    print(side, {k: f"{v:.1e}" for k, v in worst.items()})
    assert max(worst.values()) < TOL


def test_frames_batch_equals_one_at_a_time():
    a = model.arm("left")
    q = model.random_configurations(a, 50, np.random.default_rng(2))
    links, frames, axes, jac = F.batch(a, q)
    fs = F.FrameSet(a)
    for i in range(len(q)):
        fs.update(q[i])
        np.testing.assert_array_equal(links[i], fs.links)
        np.testing.assert_array_equal(jac[i], fs.jac)


@pytest.mark.parametrize("side", model.SIDES)
def test_gravity_kernel_agrees_with_pinocchios_regressor(side):
    a = model.arm(side)
    g = GravityModel(a)
    params = g.params * np.random.default_rng(3).uniform(0.5, 1.5, g.params.shape)  # not only table A.3's
    g2 = GravityModel(a, params)
    fs, out, grav = F.FrameSet(a), np.zeros(7), np.array([0.0, 0.0, -9.81])
    worst = 0.0
    for q in model.random_configurations(a, CASES, np.random.default_rng(4)):
        fs.update(q)
        gravity_torque(fs.links, fs.axes, g2.params, grav, out)
        worst = max(worst, np.abs(out - g2.torque_pinocchio(q)).max())
    print(f"gravity: worst {worst:.1e} N m")
    assert worst < TOL


def test_swivel_kernel_agrees_with_the_tuple_form_of_eq_1_10():
    a = model.arm("right")
    worst, singular = 0.0, 0
    qs = model.random_configurations(a, min(CASES, 5000), np.random.default_rng(5))
    qs[:5, 3] = 0.0  # straight elbows
    links, _, _, _ = F.batch(a, qs)
    got = swivel.measured(a.shoulder_m, links[:, 3, :3, 3], links[:, 4, :3, 3], a.axes[0])
    for q, phi in zip(qs, got):
        fk = K.forward(a, q)
        try:
            ref = K.swivel_from_points(a, fk.elbow, fk.wrist)
        except SingularConfiguration:
            assert math.isnan(phi)
            singular += 1
            continue
        worst = max(worst, abs(math.remainder(phi - ref, 2 * math.pi)))
    assert singular >= 5 and worst < 1e-9


def test_streaming_envelope_equals_scipy_on_the_whole_signal():
    rng = np.random.default_rng(6)
    raw = rng.standard_normal((6000, 7)) * np.linspace(0.1, 1.0, 7)
    env = emg_activation.Envelope(2000.0, 7)
    got, i = [], 0
    while i < len(raw):  # blocks of the sizes a loop sees: 0 to 4 samples
        k = int(rng.integers(0, 5))
        env.push_last(raw[i:i + k])
        if k:
            got.append((i + k - 1, env.last.copy()))
        i += k
    pre, post = emg_activation.cascade(2000.0)
    ref = signal.sosfilt(post, np.abs(signal.sosfilt(pre, raw, axis=0)), axis=0)
    worst = max(np.abs(ref[j] - v).max() for j, v in got)
    assert worst < 1e-9


def _supervisor_oracle(q, qd, w, status, lo, hi, vmax, rng_, jump, last_w, strap_n):
    """Today's numpy statement of the per-tick checks (server/realtime/safety.py before the kernel)."""
    codes = set()
    if ((status & 0x6F) != 0x27).any():
        codes.add("drive")
    if ((q < lo) | (q > hi)).any():
        codes.add("joint_position")
    if (np.abs(qd) > vmax).any():
        codes.add("joint_velocity")
    if (np.abs(w) >= rng_).any():
        codes.add("sensor_saturated")
    if last_w is not None and (np.abs(w - last_w) > jump).any():
        codes.add("sensor_jump")
    if (np.linalg.norm(w[:3, :3], axis=1) > strap_n).any():  # the upper-arm cuff, forearm cuff and handle
        codes.add("strap_force")
    return codes


def test_the_supervisors_one_pass_finds_what_the_numpy_checks_find():
    from server.devices.base import DriveState
    from server.realtime.safety import FAULT_BIT, FAULTS, Supervisor, conditions_kernel

    a = model.arm("right")
    sup = Supervisor(np.array(a.joint_limits_rad))
    rng = np.random.default_rng(7)
    last_w = None
    flags, last_qd, accel, last_wrench = np.zeros(4, np.int64), np.zeros(7), np.zeros(7), np.zeros((4, 6))
    seen = set()
    for _ in range(min(CASES, 3000)):
        q = rng.uniform(sup.lo - 0.05, sup.hi + 0.05)
        qd = rng.uniform(-1.1, 1.1) * sup.v_max
        w = rng.uniform(-1.05, 1.05, (4, 6)) * sup.range
        if last_w is not None and rng.random() < 0.7:
            w = last_w + rng.uniform(-1.2, 1.2, (4, 6)) * sup.jump
        status = np.full(7, DriveState.ENABLED_WORD, np.uint16)
        if rng.random() < 0.05:
            status[rng.integers(7)] |= DriveState.FAULT
        bits = conditions_kernel(q, qd, w, status, True, True, sup.lo, sup.hi, sup.v_max, sup.a_max * 1e9, sup.range,
                                 sup.jump, sup._sensor[2], flags, last_qd, accel, last_wrench, 0.2, 0.001, DriveState.MASK,
                                 DriveState.ENABLED_WORD, 10 ** 9)
        got = {c for c in FAULTS if bits & FAULT_BIT[c]}
        want = _supervisor_oracle(q, qd, w, status, sup.lo, sup.hi, sup.v_max, sup.range, sup.jump, last_w, sup.strap_n)
        assert got == want
        seen |= got
        last_w = w
    assert seen == {"drive", "joint_position", "joint_velocity", "sensor_saturated", "sensor_jump", "strap_force"}


def test_joint_torque_kernel_equals_the_numpy_pid_and_friction():
    gains, friction = PidGains(), FrictionModel()
    table = gain_table(gains, friction)
    rng = np.random.default_rng(8)
    state, integral = PidState(), np.zeros(7)
    out = np.zeros(7)
    for _ in range(min(CASES, 2000)):
        q, qd, q_des, qd_des, tau_g, tau_ff = (rng.normal(0, 0.5, 7) for _ in range(6))
        gs, fc, scale = rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0.1, 1)
        ff, q_des_out = tau_ff.copy(), np.zeros(7)
        joint_torque_kernel(q_des, qd_des, ff, True, True, gs, fc, scale, q, qd, tau_g, table,
                            friction.eps_radps, integral, 0.001, True, out, q_des_out)
        assert not ff.any() and np.array_equal(q_des_out, q_des)  # feed-forward used up, desired pose recorded
        state, tau_pid = pid_step(state, q_des, qd_des, q, qd, gains, 0.001, scale)
        ref = tau_ff + gs * tau_g + fc * friction.torque(qd_des) + tau_pid
        np.testing.assert_allclose(out, ref, rtol=0, atol=TOL)
        np.testing.assert_allclose(integral, state.integral_nm, rtol=0, atol=TOL)


def test_the_same_source_passes_as_plain_python():
    if os.environ.get("NUMBA_DISABLE_JIT") == "1":
        pytest.skip("already running as plain Python")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", EXO_KERNEL_CASES="300", EXO_REFERENCE_TICKS="600", PYTHONPATH=ROOT)
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__,
                        os.path.join(ROOT, "tests", "controller", "test_admittance.py"),
                        os.path.join(ROOT, "tests", "server", "test_reference.py")],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
