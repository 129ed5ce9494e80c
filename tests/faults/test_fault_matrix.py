"""The fault matrix (issue 17, item 2) on the mock device and simulated time: each fault, in every
therapy mode, at rest, mid-reach and during a mode switch, reaches the safe state (zero motor
torque, brakes on) within its stated number of ticks, is latched and reported as a fault event
(what the recorder writes into the session's MCAP file), is not cleared by a reset while its cause
is present, and recovers after a deliberate reset once it is gone. The CAN path's faults (drive
EMCY, feedback stopping, bad frames, a silent master) are in tests/server/test_can.py, the dead or
hung loop process in tests/server/test_mock_watchdog.py; docs/safety.md lists them all."""

import re

import numpy as np
import pytest

from controller import modes as M
from protocols import spec
from server.devices.clock import SimClock
from server.realtime.loop import TICK_LAYOUT, EStop, LoopConfig, LoopCore, Reset, SetMode
from server.realtime.runners import SimRunner
from server.realtime.safety import FAULT_BIT, SafetyLimits
from server.sim import MockDevice, Move
from server.sim.mock import DRIFT_N_PER_S

SL = TICK_LAYOUT.slices
MODES = tuple(m for m in M.REGISTRY if not M.get(m).bilateral)  # one arm; mirror's: tests/server/test_bilateral.py


def _data(mode: str) -> dict:
    """A mode's required array parameters: the EMG mode's a plausible muscle model (DAS4's own)."""
    if mode != "emg-admittance":
        return {}
    from controller.emg.mode import default_model

    return {"emg_model": default_model()}
MOMENTS = ("rest", "mid-reach", "mode-switch")


class Fault:
    """One fault: how it is caused, how its cause is removed, its code, its reaction time (ticks)."""

    def __init__(self, name, code, cause, clear, ticks=2, not_in=(), row=""):
        self.name, self.code, self.cause, self.clear, self.ticks = name, code, cause, clear, ticks
        self.row = row  # its hazard in docs/safety.md's table
        self.not_in = not_in  # modes where another fault comes first (said where the fault is listed)

    def __repr__(self):
        return self.name


def _injected(what, *args):
    return lambda r, d: d.inject(what, *args)


def _clear(r, d):
    d.inject("clear")


def _velocity(r, d):
    d.world.v[3] = 4.0  # a runaway elbow


def _nothing(r, d):
    pass


def _past_limit(j: int):
    """Joint j (0-based) and the patient's with it put past the joint's upper limit and its margin
    (a slipped encoder, a collision); ``clear`` puts them back where they were."""
    saved = {}

    def cause(r, d):
        saved["q"] = d.world.q[[j, 7 + j]].copy()
        d.world.q[j] = d.world.q[7 + j] = d.arm.joint_limits_rad[j][1] + SafetyLimits().position_margin_rad + 0.02

    def clear(r, d):
        d.world.q[j], d.world.q[7 + j] = saved["q"]
        d.world.v[:] = 0.0

    return cause, clear


def _overruns(r, d):
    core = r.core
    for _ in range(core.config.limits.overrun_burst + 1):
        r.clock.advance(core.dt)
        core.tick(d.read(), period_s=0.002)


def _server_silent(r, d):
    """The server's heartbeat a second old in one tick (the server hung; the loop's own watchdog)."""
    r.clock.advance(r.core.dt)
    r.core.tick(d.read(), period_s=r.core.dt, server_age_s=1.0)


FAULTS = [
    Fault("e-stop", "estop", lambda r, d: r.send(EStop("matrix")), _nothing, row="the E-STOP not seen"),
    Fault("drive 1 faults", "drive", _injected("drive_fault", 0), _clear, row="loss of a drive"),
    Fault("drive 4 faults", "drive", _injected("drive_fault", 3), _clear, row="loss of a drive"),
    Fault("drive 7 faults", "drive", _injected("drive_fault", 6), _clear, row="loss of a drive"),
    Fault("upper-arm sensor NaN", "sensor_nan", _injected("nan_wrench", 0), _clear, row="a sensor lying"),
    Fault("forearm sensor NaN", "sensor_nan", _injected("nan_wrench", 1), _clear, row="a sensor lying"),
    Fault("handle sensor NaN", "sensor_nan", _injected("nan_wrench", 2), _clear, row="a sensor lying"),
    Fault("tip sensor NaN", "sensor_nan", _injected("nan_wrench", 3), _clear, row="a sensor lying"),
    Fault("upper-arm sensor saturated", "sensor_saturated", _injected("saturated_wrench", 0), _clear,
          row="a sensor lying"),
    Fault("forearm sensor saturated", "sensor_saturated", _injected("saturated_wrench", 1), _clear,
          row="a sensor lying"),
    Fault("handle sensor saturated", "sensor_saturated", _injected("saturated_wrench", 2), _clear,
          row="a sensor lying"),
    Fault("tip sensor saturated", "sensor_saturated", _injected("saturated_wrench", 3), _clear,
          row="a sensor lying"),
    Fault("feedback stale", "stale_feedback", _injected("stale"), _clear, ticks=3 + 2, row="loss of feedback"),
    Fault("elbow runaway", "joint_velocity", _velocity, _nothing, row="excessive speed"),
    Fault("elbow past its limit", "joint_position", *_past_limit(3), row="joint-limit violation"),
    Fault("wrist past its limit", "joint_position", *_past_limit(6), row="joint-limit violation"),
    Fault("burst of overruns", "loop_overrun", _overruns, _nothing, ticks=1, row="loss of the loop's timing"),
    Fault("server heartbeat lost", "server_watchdog", _server_silent, _nothing, ticks=1,
          row="loss of the server"),
    Fault("force sensors stuck", "sensor_stuck", _injected("stuck_wrench"), _clear, ticks=100 + 3,
          row="a sensor lying"),
    Fault("forearm sensor spiking", "sensor_jump", _injected("spiking_wrench", 1), _clear, row="a sensor lying"),
    Fault("elbow encoder NaN", "angle_nan", _injected("nan_angle", 3), _clear, row="a sensor lying"),
    # a sensor lying slowly (no jump, no saturation) at 100 N/s: the strap force limit (150 N) after
    # 1.6 s in manual and gravity; the admittance modes move with the phantom force and null part of
    # it (the patient then feels up to 62 N), 0.35 s later; the mirror's own backstop trips at 62.5 N.
    # In hold, pose and handle-admittance the patient's own reach against the mode saturates the
    # upper-arm sensor first (80 N, 0.8-1.0 s: measured, docs/safety.md)
    Fault("forearm cuff sensor drifting", "strap_force", _injected("drifting_wrench", 1), _clear,
          ticks=int((SafetyLimits.strap_force_n + 60.0) / DRIFT_N_PER_S * 1000), not_in=("hold", "pose", "handle-admittance"),
          row="a sensor drifting in an admittance mode"),
]


def _runner(mode: str, moment: str):
    clock = SimClock()
    dev = MockDevice(patient="p01_mild", clock=clock)  # (its arm at rest where the patient's is: straps slack)
    dev.enable_override = True  # the enable button held: the device under power
    runner = SimRunner(LoopCore(dev.arm, LoopConfig(initial_mode=mode, initial_data=_data(mode))), dev, clock)
    runner.run(0.3)
    if moment != "rest":  # the patient reaching for chapter 4's target 3
        dev.perform([Move(spec.peg_target(3, dev.cfg.device_height_m, dev.cfg.side, 0.05)), Move(None)])
        runner.run(1.4)
    if moment == "mode-switch":
        following = _following(mode)
        runner.send(SetMode(following, {}, _data(following)))
    runner.drain()
    return runner, dev


def _safe(row) -> bool:
    return row[SL["brakes"]] == 1.0 and not np.any(row[SL["tau_motor_nm"]])


def _following(mode: str) -> str:
    return MODES[(MODES.index(mode) + 1) % len(MODES)]


CASES = [(f, m, "mid-reach") for f in FAULTS for m in MODES if m not in f.not_in] + \
        [(f, "gravity", moment) for f in FAULTS for moment in ("rest", "mode-switch")
         if not ({"gravity"} | ({_following("gravity")} if moment == "mode-switch" else set())) & set(f.not_in)] + \
        [(f, m, "mode-switch") for f in FAULTS[:2] for m in MODES]


@pytest.mark.parametrize("fault, mode, moment", CASES, ids=[f"{f.name}|{m}|{w}" for f, m, w in CASES])
def test_each_fault_in_each_mode_and_moment_is_safe_latched_recorded_and_recovers(fault, mode, moment):
    runner, dev = _runner(mode, moment)
    assert not _safe(runner.latest), "the device was not under power before the fault"
    fault.cause(runner, dev)
    for k in range(1, fault.ticks + 1):
        if _safe(runner.latest) and int(runner.latest[SL["faults"]]) & FAULT_BIT[fault.code]:
            break
        runner.step()
    row = runner.latest
    assert _safe(row), f"not safe within {fault.ticks} ticks"
    assert int(row[SL["faults"]]) & FAULT_BIT[fault.code]
    runner.run(0.05)
    assert _safe(runner.latest)  # latched
    _, _, events = runner.drain()
    assert any(e["kind"] == "fault" and e["code"] == fault.code and e["message"] for e in events)
    if fault.clear is not _nothing:  # a reset while the cause is present clears nothing
        runner.send(Reset())
        runner.run(0.05)
        assert _safe(runner.latest) and int(runner.latest[SL["faults"]]) & FAULT_BIT[fault.code]
    fault.clear(runner, dev)
    if fault.code == "joint_velocity":
        dev.world.v[:] = 0.0
    # a joint put back by a jump leaves the velocity estimate high while its filter settles
    runner.run(0.5 if fault.code == "joint_position" else 0.05)
    runner.send(Reset())
    runner.run(0.2)
    assert int(runner.latest[SL["faults"]]) == 0, "a deliberate reset after the cause is gone recovers"
    assert not _safe(runner.latest)  # under power again (the enable button held)


def _hazards() -> list[tuple[str, str]]:
    """docs/safety.md's hazard table: (hazard, test) per row."""
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "safety.md").read_text()
    table = text[text.index("| hazard | cause |"):].split("\n\n")[0].splitlines()[2:]
    return [(cells[1].strip(), cells[4].strip()) for cells in (re.split(r"(?<!\\)\|", row) for row in table)]


def test_every_fault_names_its_hazard_row_and_every_row_names_its_test():
    hazards = _hazards()
    assert len(hazards) >= 20  # the table was read (its rows, not its end)
    names = {h for h, _ in hazards}
    for f in FAULTS:
        assert f.row in names, f"{f.name}: no hazard row {f.row!r} in docs/safety.md"
    for h, test in hazards:
        assert "test" in test or "bench/" in test, f"the hazard row {h!r} names no test"


def test_the_matrix_covers_every_mode_and_every_moment():
    assert len({f.name for f in FAULTS}) >= 20  # the bar
    assert {m for _, m, _ in CASES} == set(MODES) and {w for _, _, w in CASES} == set(MOMENTS)
