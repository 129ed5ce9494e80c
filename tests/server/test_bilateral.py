"""Mirror therapy on the two-arm mock (issue 18), in simulated time: the affected hand follows the
mirrored path, the strap force limit holds at the largest stiffness, a fault on either arm stops
both, and the arms never come closer than their limits."""

import numpy as np
import pytest

from controller.trial import Move
from protocols.mirror_metrics import tracking
from protocols.spec import load as load_protocol
from server.realtime.loop import LoopConfig, LoopCore, SetMode
from server.realtime.runners import SimRunner
from server.sim.bilateral import BilateralMock

HEIGHT_M = 0.86
PEG = load_protocol("peg-in-hole")


def _session(**params):
    dev = BilateralMock("p01_mild")
    core = LoopCore(dev.arms, LoopConfig(affected_side=dev.affected_side, shoulder_width_m=dev.shoulder_width_m))
    runner = SimRunner(core, dev, dev.clock)
    runner.send(SetMode("mirror", params))
    runner.run(0.5)
    runner.drain()
    return dev, core, runner


def _reach(dev, runner, target: str, after=None):
    end = dev.perform([Move(PEG.target(target).pose(HEIGHT_M, dev.unaffected_side), dwell_s=0.3), Move(None)])
    if after is not None:
        runner.run(after)
        return end
    runner.run(end - dev.clock.now() + 0.5)
    return end


def _reaches(targets, **params):
    """Each reach's figures (``protocols.mirror_metrics.tracking``: the error counts from the
    affected hand's catching up in that reach) and every event."""
    dev, core, runner = _session(**params)
    figures, events = [], []
    for t in targets:
        _reach(dev, runner, t)
        rows, _, ev = runner.drain()
        figures.append(tracking(rows, core.layout.slices, dev.affected_side, dev.unaffected_side))
        events += ev
    return figures, events


@pytest.fixture(scope="module")
def default_reaches():
    return _reaches(("1", "3"))


def test_the_affected_hand_follows_the_mirrored_path_at_the_default_stiffness(default_reaches):
    """The issue's 2 cm and 5 degrees, on chapter 4's targets 1 and 3 and back (measured: max 1.63
    and 1.68 cm, swivel 0.6 degrees; docs/mirror.md has all four targets, within 1.71 cm)."""
    figures, events = default_reaches
    assert not [e for e in events if e["kind"] == "fault"]
    for f in figures:
        assert f["tracking_s"] > 5.0  # the whole reach, both arms released
        assert f["approach_s"] < 0.5  # from where the affected arm rested, at the bounded speed
        assert f["error_cm"][2] < 2.0, f
        assert f["swivel_error_deg"][1] < 5.0, f


def test_the_strap_force_limit_holds_at_the_largest_stiffness():
    from controller.modes import get

    largest = next(p.upper for p in get("mirror").params if p.name == "stiffness")
    limit = 40.0
    figures, events = _reaches(("1", "2"), stiffness=largest, strap_force_limit=limit)
    assert not [e for e in events if e["kind"] == "fault"]
    for f in figures:
        assert f["strap_force_max_n"] < limit, f
        assert f["error_cm"][1] < 2.0, f  # and it still follows (p95)


def test_the_strap_force_limit_holds_against_a_passive_arm_at_the_largest_stiffness():
    """A passive affected arm (its muscles hold its rest posture; it does not try the move) resists
    the pull: the governor eases it and the force stays under the limit, with no fault (measured
    48.6 and 49.1 N at 50 N on targets 1 and 2; before the damping kept as the pull eases and the
    bounded easing, 50.2 N, and a wrist that sprang back past its velocity limit at a 47.5 N zero)."""
    from controller.modes import get

    largest = next(p.upper for p in get("mirror").params if p.name == "stiffness")
    dev = BilateralMock("p01_mild", affected_tries=False)
    core = LoopCore(dev.arms, LoopConfig(affected_side=dev.affected_side, shoulder_width_m=dev.shoulder_width_m))
    runner = SimRunner(core, dev, dev.clock)
    runner.send(SetMode("mirror", {"stiffness": largest, "strap_force_limit": 50.0}))
    runner.run(0.5)
    for t in ("1", "2"):
        _reach(dev, runner, t)
        rows, _, events = runner.drain()
        f = tracking(rows, core.layout.slices, dev.affected_side, dev.unaffected_side)
        assert not [e for e in events if e["kind"] == "fault"], events
        assert f["tracking_s"] > 3.0 and f["strap_force_max_n"] < 50.0, f


def test_a_drifting_cuff_sensor_trips_the_strap_force_backstop_and_brakes_both_arms():
    """The backstop behind the governor: the affected arm's forearm sensor drifts (100 N/s, no jump
    the supervisor would see) mid-reach; past 1.25 x the limit for 20 ms the mode asks for the safe
    state (``strap_force``), both arms braked with zero torque, before the sensor saturates."""
    from controller.mirror_mode import STRAP_FAULT_FACTOR, STRAP_FAULT_S

    dev, core, runner = _session()
    _reach(dev, runner, "1", after=2.0)
    before = runner.drain()[0]
    cuff_n = np.linalg.norm(before[-1, core.layout.slices[f"{dev.affected_side}.wrench"]].reshape(4, 6)[1, :3])
    t_inject = dev.clock.now()
    dev.inject("drifting_wrench", 1, arm=dev.affected_side)
    runner.run(1.0)
    rows, _, events = runner.drain()
    faults = [e for e in events if e["kind"] == "fault"]
    assert faults and faults[0]["code"] == "strap_force" and faults[0]["arm"] == dev.affected_side, faults
    assert "allowed 50 N" in faults[0]["message"]
    sl = core.layout.slices
    at = int(np.searchsorted(rows[:, sl["t_s"]], faults[0]["t_s"]))
    for side in ("right", "left"):
        assert rows[at + 1, sl[f"{side}.brakes"]] == 1.0, side
        np.testing.assert_array_equal(rows[at + 1, sl[f"{side}.tau_motor_nm"]], 0.0)
    # at most the drift's time to 1.25 x 50 N from the cuff's force at the injection against it, and the 20 ms
    assert faults[0]["t_s"] - t_inject < (STRAP_FAULT_FACTOR * 50.0 + cuff_n) / 100.0 + STRAP_FAULT_S + 0.01
    assert "sensor_saturated" not in {e["code"] for e in faults}


@pytest.mark.parametrize("arm", ["right", "left"])
def test_a_fault_on_either_arm_puts_both_in_the_safe_state_within_two_ticks(arm):
    dev, core, runner = _session()
    _reach(dev, runner, "1", after=2.0)  # mid-reach
    sl = core.layout.slices
    assert runner.latest[sl["right.brakes"]] == 0 and runner.latest[sl["left.brakes"]] == 0
    t_inject = dev.clock.now()
    dev.inject("nan_wrench", 1, arm=arm)
    runner.run(0.005)
    rows, _, events = runner.drain()
    after = rows[rows[:, sl["t_s"]] > t_inject - 1e-9]
    for side in ("right", "left"):
        assert after[1, sl[f"{side}.brakes"]] == 1.0, side
        np.testing.assert_array_equal(after[1, sl[f"{side}.tau_motor_nm"]], 0.0)
    faults = [e for e in events if e["kind"] == "fault"]
    assert faults and faults[0]["code"] == "sensor_nan" and faults[0]["arm"] == arm


def test_a_cross_body_reach_is_refused_by_the_mirror_and_the_arms_never_meet():
    """Chapter 4's target 5 lies 0.325 m medial of the shoulder: past the midline of a 0.40 m
    trunk. The mirrored target stops at the mode's clearance; the leader's own hand crossing
    toward the other arm trips ``arms_too_close`` (both arms braked) at the safety limit. The
    reach goes 2 cm further medial than target 5: at target 5 itself the links come to 10.0 cm
    and whether they cross the limit depends on the mock's model error (with it, 10.01 cm, and
    the reach goes on; docs/mirror.md)."""
    dev, core, runner = _session()
    pose = PEG.target("5").pose(HEIGHT_M, dev.unaffected_side).copy()
    pose[0, 3] += (1.0 if dev.unaffected_side == "left" else -1.0) * 0.02  # toward the midline
    end = dev.perform([Move(pose, dwell_s=0.3), Move(None)])
    runner.run(end - dev.clock.now() + 0.5)
    rows, _, events = runner.drain()
    follower = core.channels[core.layout.sides.index(dev.affected_side)].current.state.follower
    assert follower.refused_ticks > 0
    d = rows[:, core.layout.slices["arm_distance_m"]]
    limit = core.config.limits.arm_distance_m
    assert np.nanmin(d) > limit - 0.005  # braked in the tick it was crossed
    codes = {e["code"] for e in events if e["kind"] == "fault"}
    assert codes <= {"arms_too_close"}


def test_a_one_arm_device_refuses_the_mirror_mode():
    from server.sim import MockDevice

    dev = MockDevice("p01_mild")
    core = LoopCore(dev.arm)
    runner = SimRunner(core, dev, dev.clock)
    runner.send(SetMode("mirror"))
    runner.run(0.01)
    _, _, events = runner.drain()
    refused = [e for e in events if e["kind"] == "refused"]
    assert refused and "needs both arms" in refused[0]["reason"]
    assert core.mode.name == "manual"
