"""The fault matrix for the two-arm device (issues 17 and 18): the one-arm matrix's faults, each
injected on either arm of the two-arm mock in the mirror mode mid-reach (and some at rest and
while switching into the mirror), put both arms in the safe state within the stated ticks, latch
on the arm they happened on, are reported with that arm, survive a reset while present, and
recover after a deliberate reset once gone. A cuff sensor drifting trips the mirror's own
strap-force backstop on the affected arm (62.5 N), the supervisor's strap force limit on the
leader (150 N). Simulated time."""

import numpy as np
import pytest

from protocols import spec
from server.realtime.loop import LoopConfig, LoopCore, Reset, SetMode
from server.realtime.runners import SimRunner
from server.realtime.safety import FAULT_BIT
from server.sim.bilateral import BilateralMock
from server.sim import Move

from .test_fault_matrix import FAULTS, Fault, _nothing

SIDES = ("right", "left")


def _runner(moment: str):
    dev = BilateralMock("p01_mild")
    for d in dev.devices.values():
        d.enable_override = True  # both enable buttons held: both arms under power
    core = LoopCore(dev.arms, LoopConfig(affected_side=dev.affected_side, shoulder_width_m=dev.shoulder_width_m,
                                         initial_mode="gravity" if moment == "mode-switch" else "mirror"))
    runner = SimRunner(core, dev, dev.clock)
    runner.run(0.3)
    if moment != "rest":  # the unaffected arm reaching for chapter 4's target 1, the affected arm mirroring
        dev.perform([Move(spec.peg_target(1, dev.cfg.device_height_m, dev.unaffected_side, 0.05)), Move(None)])
        runner.run(1.4)
    if moment == "mode-switch":
        runner.send(SetMode("mirror"))
    runner.drain()
    return runner, dev


def _safe(runner) -> bool:
    sl, row = runner.core.layout.slices, runner.latest
    return all(row[sl[f"{s}.brakes"]] == 1.0 and not np.any(row[sl[f"{s}.tau_motor_nm"]]) for s in SIDES)


def _latched(runner, side: str, code: str) -> bool:
    return bool(int(runner.latest[runner.core.layout.slices[f"{side}.faults"]]) & FAULT_BIT[code])


LOOP_FAULTS = ("estop", "loop_overrun", "server_watchdog")  # the loop's own: every arm at once


def _cause(fault: Fault, runner, dev, side: str):
    """A device fault on one arm's mock; the loop's own (the one-arm matrix's causes) on the pair."""
    fault.cause(runner, dev if fault.code in LOOP_FAULTS else dev.devices[side])


CASES = [(f, side, "mid-reach") for f in FAULTS for side in SIDES] + \
        [(f, side, moment) for f in FAULTS[:2] for side in SIDES for moment in ("rest", "mode-switch")]


@pytest.mark.parametrize("fault, side, moment", CASES, ids=[f"{f.name}|{s}|{m}" for f, s, m in CASES])
def test_each_fault_on_either_arm_makes_both_safe_latched_recorded_and_recovers(fault, side, moment):
    runner, dev = _runner(moment)
    assert not _safe(runner), "both arms under power before the fault"
    _cause(fault, runner, dev, side)
    # the fault's own arm for the device's faults; every arm for the loop's (e-stop, overruns)
    where = side if fault.code not in LOOP_FAULTS else SIDES[0]
    for _ in range(fault.ticks):
        if _safe(runner) and _latched(runner, where, fault.code):
            break
        runner.step()
    assert _safe(runner), f"not both arms safe within {fault.ticks} ticks"
    assert _latched(runner, where, fault.code)
    runner.run(0.05)
    assert _safe(runner)  # latched
    _, _, events = runner.drain()
    assert any(e["kind"] == "fault" and e["code"] == fault.code and e["arm"] == where and e["message"]
               for e in events), events
    device = dev.devices[side]
    if fault.clear is not _nothing:
        runner.send(Reset())
        runner.run(0.05)
        assert _safe(runner) and _latched(runner, where, fault.code)  # a reset with the cause present clears nothing
    fault.clear(runner, device)
    if fault.code == "joint_velocity":
        device.world.v[:] = 0.0
    runner.run(0.5 if fault.code == "joint_position" else 0.05)
    runner.send(Reset())
    runner.run(0.2)
    sl = runner.core.layout.slices
    assert all(int(runner.latest[sl[f"{s}.faults"]]) == 0 for s in SIDES), "a deliberate reset recovers"
    assert not _safe(runner)  # both arms under power again


def test_the_two_arm_matrix_covers_every_fault_on_both_arms():
    assert {f.name for f, _, _ in CASES} == {f.name for f in FAULTS}
    assert {s for _, s, _ in CASES} == set(SIDES)
