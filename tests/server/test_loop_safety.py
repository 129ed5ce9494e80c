"""The loop's safety reactions and bumpless mode changes, on the mock device and simulated time."""

import numpy as np
import pytest

from controller import gravity as G
from controller.errors import InputError
from server.devices.clock import SimClock
from server.sim import MockDevice, Move
from server.sim.model_error import NO_LOAD
from server.realtime.loop import TICK_LAYOUT, EStop, LoopConfig, LoopCore, Reset, SetMode
from server.realtime.runners import SimRunner
from server.realtime.safety import FAULT_BIT

SL = TICK_LAYOUT.slices
# The brake-release tests' device: the mock's links and friction off the model by its default error,
# without the cuffs and the peg. Their 0.9 N m at the shoulder, unknown to table A.3, sags the hold
# 8 mrad by itself until the PID's integral takes it up: as much as the fall these tests catch
# (before the fade rule, a press 150 ms into the fade fell 8 mrad).
NO_CUFFS = NO_LOAD


def enabled_runner(patient=None, mode="gravity", start_q=None):
    clock = SimClock()
    dev = MockDevice(patient=patient, clock=clock, start_q=start_q)
    if patient is None:
        dev.enable_override = True
    runner = SimRunner(LoopCore(dev.arm, LoopConfig(initial_mode=mode)), dev, clock)
    runner.run(0.3)
    runner.drain()
    return runner, dev


def ticks_until_safe(runner, max_ticks=50):
    """Tick until the record shows the safe state (brakes on, zero motor torque)."""
    for k in range(1, max_ticks + 1):
        runner.step()
        row = runner.latest
        if row[SL["brakes"]] == 1.0 and not np.any(row[SL["tau_motor_nm"]]):
            return k
    return None


def test_running_state_is_not_safe_state():
    runner, dev = enabled_runner(start_q=np.radians([30, 10, 10, 40, 0, 0, 0]))
    row = runner.latest
    assert row[SL["brakes"]] == 0.0 and np.any(row[SL["tau_motor_nm"]])
    assert not dev.world.brakes


def test_releasing_the_enable_switch_brakes_within_one_tick():
    runner, dev = enabled_runner(start_q=np.radians([30, 10, 10, 40, 0, 0, 0]))
    dev.enable_override = False
    assert ticks_until_safe(runner) == 1
    assert dev.world.brakes
    dev.enable_override = True  # pressing again resumes, torque ramping from zero, the brakes on meanwhile
    rate = np.array(runner.core.config.limits.torque_rate_nm_per_s)
    for k in range(1, 3):
        runner.step()
        assert runner.latest[SL["brakes"]] == 1.0 and dev.world.brakes
        assert np.all(np.abs(runner.latest[SL["tau_joint_nm"]]) <= rate * k * runner.core.dt + 1e-12)


def test_the_brakes_release_only_once_the_motors_carry_the_device():
    """Leaving the safe state, the torque builds at the rate limit with the brakes on and they
    release when it is what the mode asks (measured before this rule, hold mode at this pose: the
    device fell 66 mrad in the 85 ms the torque took, then oscillated at the 25 N m limit)."""
    q0 = np.array([0.905, 1.187, -0.388, 1.559, -0.024, -0.301, 0.212])  # 12.8 N m on joint 1
    clock = SimClock()
    dev = MockDevice(patient=None, clock=clock, start_q=q0, model_error=NO_CUFFS)
    dev.enable_override = True
    runner = SimRunner(LoopCore(dev.arm, LoopConfig(initial_mode="hold")), dev, clock)
    runner.run(1.0)
    rows, _, events = runner.drain()
    braked = rows[:, SL["brakes"]] == 1.0
    released = int(np.argmin(braked))
    assert not braked[released:].any() and not [e for e in events if e["kind"] == "fault"]
    # the torque's build-up takes what the rate limit needs for joint 1's 12.8 N m (85 ticks), no longer
    assert 80 <= released <= 90, released
    tau = rows[:, SL["tau_joint_nm"]]
    # the brakes let go on the gravity torque the controller's model gives (the PID integral then
    # takes up the mock's model error, 0.2 N m here)
    table = G.GravityModel(dev.arm).torque(q0)
    assert np.all(np.abs(tau[released - 1, :4] - table[:4]) < 0.02), (tau[released - 1], table)
    assert np.max(np.abs(rows[:, SL["q_rad"]] - q0)) < 5e-3  # nothing fell (measured 1.4 mrad, the wrist's model error)


@pytest.mark.parametrize("press_s", [0.01, 0.15, 0.29])
def test_a_press_during_the_fade_into_hold_releases_the_brakes_onto_a_carried_device(press_s):
    """Hold chosen from manual with the switch up, the switch taken within hold's 0.3 s cross-fade:
    the brakes release only once the motors carry the device (measured before the rule, press at
    10 ms: the fade still held the torque low, joint 1 fell into a velocity fault at 0.55 s)."""
    q0 = np.array([0.905, 1.187, -0.388, 1.559, -0.024, -0.301, 0.212])  # 12.8 N m on joint 1
    clock = SimClock()
    dev = MockDevice(patient=None, clock=clock, start_q=q0, model_error=NO_CUFFS)
    runner = SimRunner(LoopCore(dev.arm, LoopConfig(initial_mode="manual")), dev, clock)
    runner.run(0.1)
    runner.send(SetMode("hold"))
    runner.run(press_s)
    dev.enable_override = True
    runner.run(1.5)
    rows, _, events = runner.drain()
    assert not [e for e in events if e["kind"] == "fault"], events
    pressed = rows[:, SL["enable"]] == 1.0
    braked = rows[:, SL["brakes"]] == 1.0
    released = int(np.argmax(pressed & ~braked))
    assert not braked[released:].any()
    table = G.GravityModel(dev.arm).torque(q0)
    tau = rows[:, SL["tau_joint_nm"]]
    assert np.all(np.abs(tau[released - 1, :4] - table[:4]) < 0.02), (tau[released - 1], table)
    assert np.max(np.abs(rows[:, SL["q_rad"]] - q0)) < 5e-3  # nothing fell


def test_the_brakes_release_after_their_longest_preload_whatever_the_mode_asks():
    """The preload ends after ``PRELOAD_MAX_S`` even if the torque never settles (a mode asking
    more each tick than the rate limit allows): the brakes do not hold the device indefinitely."""
    from server.realtime.safety import PRELOAD_MAX_S, Supervisor
    from controller import model
    from controller.estimate import Estimate
    from controller.decoupling import Decoupler

    a = model.arm("right")
    clock = SimClock()
    dev = MockDevice(patient=None, clock=clock)
    dev.enable_override = True
    sup = Supervisor(np.array(a.joint_limits_rad))
    est = Estimate(a, G.table_parameters(a), Decoupler(a).position_inv)
    brakes = []
    for k in range(400):
        clock.advance(1e-3)
        s = dev.read()
        est.update(s, 1e-3)
        want = np.full(7, 0.5 * np.sin(0.3 * (k + 1)))  # jumps more than joint 7's 20 mN m per tick, for ever
        _, b = sup.check(s, est, want, k * 1e-3, 1e-3, 1e-3)
        brakes.append(b)
    first_free = brakes.index(False)
    assert first_free == int(round(PRELOAD_MAX_S / 1e-3)) and not any(brakes[first_free:])


@pytest.mark.parametrize("trigger, code", [
    (lambda r, d: r.send(EStop("test")), "estop"),
    (lambda r, d: d.inject("drive_fault", 3), "drive"),
    (lambda r, d: d.inject("nan_wrench", 1), "sensor_nan"),
    (lambda r, d: d.inject("saturated_wrench", 2), "sensor_saturated"),
])
def test_faults_reach_the_safe_state_within_two_ticks_and_latch(trigger, code):
    runner, dev = enabled_runner(start_q=np.radians([30, 10, 10, 40, 0, 0, 0]))
    trigger(runner, dev)
    assert ticks_until_safe(runner) <= 2
    assert int(runner.latest[SL["faults"]]) & FAULT_BIT[code]
    dev.inject("clear")
    runner.run(0.1)
    assert runner.latest[SL["brakes"]] == 1.0  # latched: clearing the cause is not enough
    runner.send(Reset())
    runner.run(0.1)
    assert runner.latest[SL["brakes"]] == 0.0 and int(runner.latest[SL["faults"]]) == 0
    _, _, events = runner.drain()
    assert any(e["kind"] == "fault" and e["code"] == code and e["message"] for e in events)


def test_stale_feedback_reaches_the_safe_state_within_two_ticks_of_three_missed_cycles():
    runner, dev = enabled_runner(start_q=np.radians([30, 10, 10, 40, 0, 0, 0]))
    stale_ticks = runner.core.config.limits.stale_ticks
    dev.inject("stale")
    assert ticks_until_safe(runner) <= stale_ticks + 2
    assert int(runner.latest[SL["faults"]]) & FAULT_BIT["stale_feedback"]
    runner.send(Reset())
    runner.run(0.05)
    assert int(runner.latest[SL["faults"]]) & FAULT_BIT["stale_feedback"]  # cause present: not cleared
    assert runner.latest[SL["brakes"]] == 1.0
    dev.inject("clear")
    runner.send(Reset())
    runner.run(0.05)
    assert int(runner.latest[SL["faults"]]) == 0


def test_a_burst_of_overruns_is_a_fault():
    runner, dev = enabled_runner(start_q=np.radians([30, 10, 10, 40, 0, 0, 0]))
    core = runner.core
    burst = core.config.limits.overrun_burst
    for k in range(1, burst + 3):
        runner.clock.advance(core.dt)
        tau, brakes, row = core.tick(dev.read(), period_s=0.002)  # each period 2 ms: an overrun
        if brakes:
            break
    assert k <= burst + 1 and brakes and not np.any(tau)
    assert int(row[SL["faults"]]) & FAULT_BIT["loop_overrun"]


def test_the_overrun_limit_follows_the_loops_rate():
    """1.5 nominal periods: at the CAN configuration's 500 Hz a 2 ms period is on time (with a
    fixed 1.5 ms every one was an overrun), 3.5 ms is late; at 1 kHz 1.5 ms as before."""
    assert LoopCore(MockDevice(patient=None).arm).config.limits.overrun_period_s == pytest.approx(1.5e-3)
    for period_s, faults in ((0.002, False), (0.0035, True)):
        dev = MockDevice(patient=None, clock=SimClock(), start_q=np.radians([30, 10, 10, 40, 0, 0, 0]))
        core = LoopCore(dev.arm, LoopConfig(rate_hz=500.0, initial_mode="gravity"))
        assert core.config.limits.overrun_period_s == pytest.approx(3e-3)
        dev.enable_override = True
        for _ in range(50):
            dev.clock.advance(core.dt)
            tau, brakes, row = core.tick(dev.read(), period_s=period_s)
            dev.set_brakes(brakes)
            dev.write(tau)
        assert bool(int(row[SL["faults"]]) & FAULT_BIT["loop_overrun"]) == faults, period_s


def test_joint_velocity_limit_trips():
    runner, dev = enabled_runner(start_q=np.radians([30, 10, 10, 40, 0, 0, 0]))
    dev.world.v[:7] = [0, 0, 0, 4.0, 0, 0, 0]  # a runaway elbow
    assert ticks_until_safe(runner) <= 2
    assert int(runner.latest[SL["faults"]]) & FAULT_BIT["joint_velocity"]


def test_mode_change_mid_motion_has_no_torque_step_above_the_rate_limit():
    runner, dev = enabled_runner(patient="p01_mild", mode="manual")
    from protocols import spec

    dev.perform([Move(spec.peg_target(3, dev.cfg.device_height_m, dev.cfg.side, 0.05)), Move(None)])
    runner.run(1.4)  # the patient is moving the device
    assert np.max(np.abs(dev.world.vd)) > 0.2
    runner.send(SetMode("gravity"))
    runner.run(0.6)
    runner.send(SetMode("hold"))
    runner.run(0.6)
    runner.send(SetMode("manual", {"gravity_support": 0.5}))
    runner.run(0.6)
    rows, _, events = runner.drain()
    tau = rows[:, SL["tau_joint_nm"]]
    on = rows[1:, SL["brakes"]] == 0.0
    step = np.abs(np.diff(tau, axis=0))[on]
    limit = np.array(runner.core.config.limits.torque_rate_nm_per_s) * runner.core.dt
    print("largest torque step per tick / rate limit:", np.round((step / limit).max(axis=0), 3))
    assert np.all(step <= limit + 1e-9)
    assert [e["mode"] for e in events if e["kind"] == "mode"] == ["gravity", "hold", "manual"]
    assert np.max(np.abs(tau[:, :2])) > 1.0  # the modes really commanded torque


def test_bad_commands_are_refused_not_raised():
    runner, dev = enabled_runner()
    runner.send(SetMode("levitate"))
    runner.send(SetMode("gravity", {"gravity_support": 3.0}))
    runner.run(0.01)
    _, _, events = runner.drain()
    refused = [e for e in events if e["kind"] == "refused"]
    assert len(refused) == 2
    assert "gravity_support" in refused[1]["reason"] and "0.5 .. 1" in refused[1]["reason"]
    with pytest.raises(InputError):
        LoopCore(dev.arm, LoopConfig(initial_mode="nope"))
