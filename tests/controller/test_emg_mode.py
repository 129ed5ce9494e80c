"""The emg-admittance mode (controller/emg/mode.py): its staged, per-tick muscle model equals the
fit's batch computation; without a fit it refuses by name; at zero EMG gain it is joint
admittance exactly; on the mock it runs a reach in the loop without a fault."""

import numpy as np
import pytest

from controller import model
from controller import modes as M
from controller.emg import fitting as FT
from controller.emg import hill, paths
from controller.emg.mode import INTENT_JOINTS, STAGES, pack, trust
from controller.emg.predictor import joint_torques
from controller.errors import InputError


def _model(seed=0):
    start, lo, hi = FT.parameter_box()
    rng = np.random.default_rng(seed)
    p = FT.full_params(FT.from_unit(np.clip(FT.to_unit(start, lo, hi) + rng.uniform(-0.1, 0.1, start.shape), 0, 1), lo, hi))
    mvc = rng.uniform(0.2, 0.8, 7)
    return p, mvc, np.array([0.75, 0.28]), np.array([0.3, -0.2, 0.0, 0.1])


class _Est:
    """The estimate's fields the mode reads, at a fixed posture and EMG."""

    def __init__(self, q, envelope):
        from controller.frames import FrameSet

        self.arm = model.arm("right")
        self.frames = FrameSet(self.arm)
        self.frames.update(np.ascontiguousarray(q))
        self.q, self.qd = np.array(q, dtype=float), np.zeros(7)
        self.dt_s = 0.001
        self.brakes, self.enable, self.pressed = False, True, False
        self.wrench_world = np.zeros((4, 6))
        self.sensor_index = np.array([self.frames.c.index[n] for n in model.SENSOR_NAMES], dtype=np.int64)
        self.emg = type("E", (), {"last": np.ascontiguousarray(envelope, dtype=float)})()


def test_the_staged_muscle_model_equals_the_batch_one():
    """After STAGES ticks at a posture the mode's intent is the fit's model there: the Hill
    model from its isometric start, eq. 6.11 through the paths' moment arms, less the limb's
    weight (the fit's regressor) and the offsets."""
    params, mvc, limb, offsets = _model()
    q = np.radians([35.0, 15.0, 20.0, 70.0, 10.0, 0.0, 0.0])
    envelope = np.array([0.1, 0.05, 0.2, 0.1, 0.3, 0.15, 0.25])
    mode = M.get("emg-admittance")
    p = mode.check_params({})
    data = mode.check_data({"emg_model": pack(params, mvc, 1.0, limb, offsets)})
    est = _Est(q, envelope)
    st = mode.init(est, p, data)
    for _ in range(STAGES):
        st = mode.step(st, est, p, data, M.ModeCommand())
    lengths, arms = paths.lengths_and_moment_arms(q[None])
    act = np.clip(envelope / mvc, 0, 1)[None]
    force, _ = hill.forces(params, lengths, act, STAGES * 0.001, 20)  # one step from the isometric start
    tau = joint_torques(force, arms[:, :, :4])[0]
    want = tau - FT.limb_gravity_regressor(est.arm, q[None])[0] @ limb - offsets
    assert np.allclose(st.intent[:4], want, atol=1e-6), (st.intent[:4], want)
    assert np.abs(want).max() > 0.5  # the muscles pulled
    g = p["emg_gain"]
    assert np.allclose(st.joint.extra[list(INTENT_JOINTS)], g * want[list(INTENT_JOINTS)]) and st.joint.extra[2] == 0.0
    # a joint gets the prediction in proportion to the fit's held-out R^2 against the sensors' torque
    weights = trust([-0.9, 0.25, -10.0, 0.7])
    assert weights.tolist() == [0.0, 0.25, 0.0, 0.7]
    data = mode.check_data({"emg_model": pack(params, mvc, 1.0, limb, offsets, weights)})
    st = mode.init(est, p, data)
    for _ in range(STAGES):
        st = mode.step(st, est, p, data, M.ModeCommand())
    assert np.allclose(st.joint.extra[:4], g * weights * np.where([1, 1, 0, 1], want, 0.0), atol=1e-6)


def test_without_an_accepted_fit_the_mode_is_refused_by_name():
    mode = M.get("emg-admittance")
    with pytest.raises(InputError, match="emg_model.*no accepted 'emg' fit"):
        mode.check_data({})
    with pytest.raises(InputError, match="emg_model"):
        mode.check_data({"emg_model": [1.0, 2.0]})


def test_at_zero_emg_gain_it_is_joint_admittance_tick_by_tick():
    from server.devices.clock import SimClock
    from server.realtime.loop import LoopConfig, LoopCore, SetMode
    from server.realtime.runners import SimRunner
    from server.sim import MockDevice, Move
    from protocols import spec

    params, mvc, limb, offsets = _model(1)
    runs = {}
    for mode, prm, data in (("joint-admittance", {}, {}),
                            ("emg-admittance", {"emg_gain": 0.0}, {"emg_model": pack(params, mvc, 1.0, limb, offsets)})):
        clock = SimClock()
        dev = MockDevice("p01_mild", clock=clock)
        core = LoopCore(dev.arm, LoopConfig())
        runner = SimRunner(core, dev, clock)
        runner.send(SetMode(mode, prm, data))
        runner.run(0.3)
        dev.perform([Move(spec.peg_target(1, dev.cfg.device_height_m, dev.cfg.side, 0.04)), Move(None)])
        runner.run(3.0)
        rows, _, events = runner.drain()
        assert not [e for e in events if e["kind"] == "fault"]
        runs[mode] = rows[:, core.layout.slices["q_des_rad"]]
    a, b = runs["joint-admittance"], runs["emg-admittance"]
    assert np.nanmax(np.abs(a - b)) < 1e-12 and np.nanmax(np.abs(np.diff(a, axis=0))) > 0  # it moved
