"""Both arms in the real-time loop (issue 18): the two-arm mock in a process of its own, the loop
process ticking both arms on wall time; a mirrored reach recorded, both arms braked when one
faults, and the mock's drives on both arms reacting to a lost command stream. Wall time: the loop
process and the mock process run on it by design."""

import asyncio
import time

import numpy as np
import pytest

from controller.trial import Move
from protocols.mirror_metrics import tracking
from protocols.spec import load as load_protocol
from server.app.clinic import ClinicServer, ServerConfig
from server.devices.base import DriveState
from server.sim.remote import COMMAND_TIMEOUT_S, RemoteBilateralMock
from server.storage import reading

HEIGHT_M = 0.86


async def _until(predicate, seconds: float, what: str):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if predicate():
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"not within {seconds} s: {what}")


def test_a_mirrored_reach_in_real_time_then_a_fault_on_the_leader_brakes_both(tmp_path):
    target = load_protocol("peg-in-hole").target("1")

    async def main():
        cfg = ServerConfig(realtime=True, device="mock-bilateral", data_dir=str(tmp_path),
                           device_options={"patient": "p01_mild"})
        async with ClinicServer(cfg) as srv:
            assert srv.layout.sides == ("right", "left") and srv.arm.side == "right"  # p01: the right arm affected
            assert [round(float(p[2][0]), 3) for p in srv.arm_placements()] == [0.2, -0.2]
            assert "mirror" in [m["name"] for m in srv.modes()]
            srv.add_patient(patient_id="P-RT2", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3,
                            forearm_m=0.27, device_height_m=HEIGHT_M)
            srv.select_patient("P-RT2")
            srv.set_mode("mirror")
            # on a loaded 2-core VM a stolen CPU can rightly fault the loop (overruns): reset, try again
            for attempt in range(4):
                srv.device_call("perform", [Move(target.pose(HEIGHT_M, "left"), dwell_s=0.3), Move(None)])
                await asyncio.sleep(6.0)
                if not srv.status.get("faults"):
                    break
                srv.reset()
                await asyncio.sleep(1.0)
            assert not srv.status.get("faults"), srv.events[-3:]
            srv.device_call("inject", "nan_wrench", 1, "left")  # the leader's forearm sensor lies
            await _until(lambda: any(f["code"] == "sensor_nan" for f in srv.status.get("faults", [])), 2.0,
                         "the fault latched")
            path = srv.recorder.path
        return path

    path = asyncio.run(main())
    d = reading.read(path)
    assert d.complete and d.arms == ("right", "left")
    sl = d.tick_layout.slices
    rows = d.ticks
    fault = next(e for e in d.events if e.get("kind") == "fault" and e["code"] == "sensor_nan")
    assert fault["arm"] == "left"
    at = int(np.searchsorted(rows[:, sl["t_s"]], fault["t_s"]))  # the fault's tick
    before = rows[:at]
    f = tracking(before, sl, "right", "left")
    lead_path_m = np.linalg.norm(np.diff(before[:, sl["left.tool_m"]], axis=0), axis=1).sum()
    assert lead_path_m > 0.2  # the leader reached out and back
    assert f["tracking_s"] > 4.0, f
    assert f["error_cm"][1] < 2.0, f  # p95, as in simulated time (docs/mirror.md)
    for side in ("right", "left"):  # the fault's tick and the next: both arms braked, zero torque
        assert rows[at + 1, sl[f"{side}.brakes"]] == 1.0, side
        np.testing.assert_array_equal(rows[at + 1, sl[f"{side}.tau_motor_nm"]], 0.0)


def _command_both(dev, brakes: bool, seconds: float) -> float:
    """Command both arms every millisecond, as the loop does; the longest gap between commands."""
    end = last = time.monotonic()
    end += seconds
    gap = 0.0
    while last < end:
        dev.set_brakes(brakes)
        dev.write([np.zeros(7), np.zeros(7)])
        time.sleep(0.001)
        now = time.monotonic()
        gap, last = max(gap, now - last), now
    return gap


def test_the_two_arm_mocks_drives_fault_on_both_arms_when_commands_stop_until_reset():
    dev = RemoteBilateralMock(patient="p01_mild")
    try:
        assert dev.affected_side == "right" and len(dev.arms) == 2
        for _ in range(5):  # a steady stream first (a loaded machine's stall trips it, rightly)
            if _command_both(dev, brakes=False, seconds=0.3) < 0.6 * COMMAND_TIMEOUT_S:
                break
            dev.reset()
        samples = dev.read()
        assert [s.brakes_engaged for s in samples] == [False, False]
        time.sleep(4 * COMMAND_TIMEOUT_S)  # the loop goes silent
        samples = dev.read()
        for s in samples:
            assert s.brakes_engaged
            assert all(DriveState.faulted(w) for w in s.drive_status)
        for _ in range(5):  # a reset, then a steady stream again (a stall here trips it again, rightly)
            dev.reset()
            if _command_both(dev, brakes=False, seconds=0.3) < 0.6 * COMMAND_TIMEOUT_S:
                break
        assert [s.brakes_engaged for s in dev.read()] == [False, False]
    finally:
        dev.close()


def test_the_two_arm_mock_forwards_only_its_own_extras():
    dev = RemoteBilateralMock(patient="p01_mild")
    try:
        assert callable(dev.perform) and callable(dev.inject)
        with pytest.raises(AttributeError):
            dev.no_such_extra
    finally:
        dev.close()
