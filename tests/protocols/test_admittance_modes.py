"""The admittance modes in the closed loop on the mock (simulated time): a peg trial per mode,
the strap force against manual mode's, no fault at any bound of the gains the UI accepts (with
straps 50 % stiffer than the shipped patients'), and a bumpless switch mid-reach."""

from dataclasses import replace

import numpy as np
import pytest

from controller import modes as M
from controller.admittance.modes import largest_task_gain
from controller.errors import InputError
from protocols import spec
from server.devices.clock import SimClock
from server.realtime.loop import LoopConfig, LoopCore, SetMode
from server.realtime.runners import SimRunner
from server.sim import MockDevice, Move
from server.sim import config as patient_config

ADMITTANCE = ("joint-admittance", "task-admittance", "task-admittance-vg", "handle-admittance")


def _trial(mode, params=None, patient="p01_mild", target=3, switch_to=None, data=None):
    """One peg trial (approach, insert, back out, home); returns the enabled rows' mean strap force
    per sensor (N), the fault events and the tool's closest approach to the inserted pose (m)."""
    clock = SimClock()
    dev = MockDevice(patient, clock=clock)
    cfg = dev.cfg
    core = LoopCore(dev.arm, LoopConfig())
    runner = SimRunner(core, dev, clock)
    pre = spec.peg_target(target, cfg.device_height_m, cfg.side, 0.04)
    deep = spec.peg_target(target, cfg.device_height_m, cfg.side, -0.02)
    runner.send(SetMode(mode, params or {}, data or {}))
    runner.run(0.5)
    assert core.mode.name == mode, runner.drain()[2]  # (a refused SetMode would leave manual mode running)
    end = dev.perform([Move(pre, dwell_s=0.2), Move(deep, duration_s=0.8, dwell_s=0.3), Move(pre, duration_s=0.6),
                       Move(None)])
    if switch_to:
        runner.run(1.8)  # mid-reach
        runner.send(SetMode(switch_to))
    runner.run(end - clock.now() + 0.5)
    rows, _, events = runner.drain()
    L = core.layout.slices
    enabled = rows[:, L["enable"]] > 0
    force = np.linalg.norm(rows[:, L["wrench"]].reshape(-1, 4, 6)[:, :, :3], axis=2)
    tool = rows[:, L["tool_m"]]
    return {"force": force[enabled].mean(axis=0), "faults": [e for e in events if e["kind"] == "fault"],
            "closest_m": float(np.min(np.linalg.norm(tool - deep[:3, 3], axis=1))), "enabled_s": enabled.sum() / 1e3}


@pytest.fixture(scope="module")
def manual():
    return _trial("manual")


@pytest.mark.parametrize("mode, most", [("joint-admittance", 0.70), ("task-admittance", 0.75)])
def test_four_sensor_admittance_takes_force_off_the_straps(manual, mode, most):
    """Measured on p01, target 3 (2026-12-21): manual 48.7 N in all, joint space 29.0 N (-40 %),
    task space 34.0 N (-30 %); the figures over six targets and three patients: docs/admittance.md."""
    r = _trial(mode)
    assert not r["faults"], r["faults"]
    assert r["force"].sum() < most * manual["force"].sum(), (r["force"], manual["force"])
    assert r["closest_m"] < 0.1 and r["enabled_s"] > 5.0  # it went to the plate and came back


def test_variable_gain_with_its_target_completes():
    cfg = patient_config.load("p01_mild")
    target = spec.peg_target(3, cfg.device_height_m, cfg.side, -0.02)[:3, 3]
    r = _trial("task-admittance-vg", data={"target_m": target})
    assert not r["faults"], r["faults"]
    assert r["closest_m"] < 0.1


@pytest.mark.parametrize("patient", ["p01_mild", "p04_constant_swivel"])
def test_swivel_support_completes_a_peg_trial_for_a_patient_of_either_habit(patient):
    """Swivel-supported admittance (eq. 5.45) on the mouth-rule patient and on the constant-swivel
    one, whose elbow must be able to hold its own swivel against the prediction: no fault, to the
    plate and back, the elbow's swivel never guided into a stop."""
    r = _trial("swivel-admittance", patient=patient)
    assert not r["faults"], r["faults"]
    assert r["closest_m"] < 0.1 and r["enabled_s"] > 5.0


def _stiff_patient():
    cfg = patient_config.load("p01_mild")
    return replace(cfg, strap_stiffness_n_per_m=1.5 * cfg.strap_stiffness_n_per_m,
                   strap_along_stiffness_n_per_m=1.5 * cfg.strap_along_stiffness_n_per_m,
                   grip_stiffness_n_per_m=1.5 * cfg.grip_stiffness_n_per_m)


def _bounds():
    """Each mode's gains, leads and compliances at their upper bounds, the decays at zero."""
    cases = []
    for name in ADMITTANCE:
        for p in M.get(name).params:
            if p.name.startswith(("gain", "max_lead", "compliance", "force_rate")):
                cases.append((name, {p.name: p.upper}))
            elif p.name in ("decay", "mass", "damping", "inertia", "damping_rotation"):
                cases.append((name, {p.name: p.lower}))
    # swivel support: only its own parameters (the task-space ones are above)
    bound = {p.name: (p.lower, p.upper) for p in M.get("swivel-admittance").params}
    cases += [("swivel-admittance", {"gain_swivel": bound["gain_swivel"][1]}),
              ("swivel-admittance", {"max_give_swivel": bound["max_give_swivel"][1]}),
              ("swivel-admittance", {"swivel_return": bound["swivel_return"][0]}),
              ("swivel-admittance", {"swivel_return": bound["swivel_return"][1]}),
              ("swivel-admittance", {"swivel_rate": bound["swivel_rate"][1]})]
    # the gain's bound across the reading (``largest_task_gain``): eq. 4.6's sum and half read through the
    # arm, each at its largest gain (read through the arm in full, the default, is the gain's upper bound
    # above; the variable-gain mode without a target is the fixed gain)
    cases += [("task-admittance", {"statics": s, "gain": largest_task_gain(s)}) for s in (0.0, 0.5)]
    return cases


@pytest.mark.parametrize("mode, params", _bounds(), ids=lambda v: v if isinstance(v, str) else ",".join(v))
def test_every_gain_the_ui_accepts_keeps_the_mock_stable(mode, params):
    if mode == "handle-admittance":
        # the baseline follows the hand only: the patient lifting with the upper arm saturates the
        # cuff's sensor (a fault by design of the comparison, docs/admittance.md); stability here
        # means no runaway: no velocity or acceleration fault
        r = _trial(mode, params, patient=_stiff_patient())
        codes = {f["code"] for f in r["faults"]}
        assert not codes & {"joint_velocity", "joint_acceleration", "joint_position"}, r["faults"]
        return
    r = _trial(mode, params, patient=_stiff_patient())
    assert not r["faults"], (params, r["faults"])


def test_a_gain_outside_its_range_is_refused_with_the_range():
    with pytest.raises(InputError, match=r"gain.*0\.002.*0\.07"):
        M.get("task-admittance").check_params({"gain": 0.5})


@pytest.mark.parametrize("mode", ("task-admittance", "task-admittance-vg", "swivel-admittance"))
def test_the_task_gains_bound_follows_how_the_force_is_read(mode):
    """Read as eq. 4.6's sum the task law takes k_i up to 0.017 m/(N s), read through the arm up to
    0.07, in proportion between; a larger gain is refused with the bound at that share."""
    m = M.get(mode)
    assert m.check_params({"statics": 1.0, "gain": 0.07})["gain"] == 0.07
    assert m.check_params({"statics": 0.0, "gain": 0.017})["gain"] == 0.017
    assert largest_task_gain(0.5) == pytest.approx(0.0435, abs=1e-12)
    with pytest.raises(InputError, match=r"Assistance level \(gain\): is 20 mm/s per N with 0 % .*2 \.\. 17 mm/s per N "
                                         r"at that share \(gain <= 0\.017 m/\(N s\)"):
        m.check_params({"statics": 0.0, "gain": 0.02})
    with pytest.raises(InputError, match=r"with 50 % .*2 \.\. 43\.5 mm/s per N"):
        m.check_params({"statics": 0.5, "gain": 0.05})


@pytest.mark.parametrize("start, then", [("manual", "task-admittance"), ("task-admittance", "joint-admittance"),
                                         ("joint-admittance", "manual")])
def test_switching_mode_mid_reach_is_bumpless(start, then):
    r = _trial(start, switch_to=then)
    assert not r["faults"], r["faults"]


def test_each_press_tares_the_sensors_from_the_still_device():
    """The tare at the press is the braked device's mean reading: the mock's sensor bias (its
    strap forces at rest are a few tenths of a newton), recorded as an event."""
    clock = SimClock()
    dev = MockDevice("p01_mild", clock=clock)
    runner = SimRunner(LoopCore(dev.arm, LoopConfig()), dev, clock)
    runner.run(0.5)
    end = dev.perform([Move(None)])
    runner.run(end - clock.now() + 0.2)
    _, _, events = runner.drain()
    tares = [e for e in events if e["kind"] == "tare"]
    assert len(tares) == 1 and tares[0]["reason"] == "enable pressed"
    offset = np.array(tares[0]["offset"])
    assert np.max(np.abs(offset[:, :3] - dev.sensor_bias[:, :3])) < 0.5
    assert np.max(np.abs(offset[:, 3:] - dev.sensor_bias[:, 3:])) < 0.05
    assert np.max(np.abs(dev.sensor_bias[:, :3])) > 0.3  # so the test could tell a missing tare


def test_task_space_through_the_six_targets_in_a_row_never_faults():
    """The six peg targets one after the other on p01, from and back to the rest posture (4-10 deg
    of elbow flexion, where the task-space law hands over to the joint-space one and back). With
    the wrist's gain at 1 rad/(N m s), 2 of these 6 trials faulted on joint 7's speed (4 of 6 on
    joint 5's with the handover): the default is 3 (2026-12-21)."""
    clock = SimClock()
    dev = MockDevice("p01_mild", clock=clock)
    cfg = dev.cfg
    core = LoopCore(dev.arm, LoopConfig())
    runner = SimRunner(core, dev, clock)
    runner.send(SetMode("task-admittance"))
    runner.run(0.5)
    assert core.mode.name == "task-admittance"
    for target in (3, 1, 5, 2, 4, 6):
        pre = spec.peg_target(target, cfg.device_height_m, cfg.side, 0.04)
        deep = spec.peg_target(target, cfg.device_height_m, cfg.side, -0.02)
        end = dev.perform([Move(pre, dwell_s=0.2), Move(deep, duration_s=0.8, dwell_s=0.3),
                           Move(pre, duration_s=0.6), Move(None)])
        runner.run(end - clock.now() + 1.0)
        _, _, events = runner.drain()
        assert not [e for e in events if e["kind"] == "fault"], (target, events)


def test_the_runner_gives_a_scheduled_mode_its_trial_target():
    """The variable-gain mode schedules on the distance to the active target: the runner sends the
    trial's goal (the hole's bottom) with the mode at each trial start."""
    from protocols.runner import ProtocolRunner

    p = spec.load("peg-in-hole")
    runner = ProtocolRunner(server=None, protocol=p, seed=0, device_height_m=0.86, side="right")
    point = np.array(runner.target_point("3"))
    assert np.allclose(point, spec.peg_target(3, 0.86, "right", -p.insert_depth_m)[:3, 3])
