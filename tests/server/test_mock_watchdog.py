"""The real-time mock's drives react to a lost command stream as CiA 402 drives do (zero torque,
brakes on, every drive faulted until a reset), and a killed loop process leaves the device in
that state and no mock process behind. Wall time: the mock process runs on it by design."""

import asyncio
import os
import signal
import time
from multiprocessing import shared_memory

import numpy as np
import pytest

from protocols import spec
from server.app.clinic import LOOP_SILENT_S, ClinicServer, ServerConfig
from server.devices.base import DriveState
from server.sim import Move, remote
from server.sim.remote import COMMAND_TIMEOUT_S, N_SAMPLE, RemoteMockDevice


def _command(dev, brakes: bool, seconds: float) -> tuple[float, float]:
    """Command every millisecond, as the loop does; returns the longest gap between commands
    and the time of the last one."""
    end = last = time.monotonic()
    end += seconds
    gap = written = 0.0
    while last < end:
        dev.set_brakes(brakes)
        dev.write(np.zeros(7))
        written = time.monotonic()
        time.sleep(0.001)
        now = time.monotonic()
        gap, last = max(gap, now - last), now
    return gap, written


def _command_steadily(dev, seconds: float):
    """Brakes released for ``seconds`` with no gap near the deadline: a test process on a loaded
    2-core machine can stall for that long, and the mock rightly trips on it (then reset, again)."""
    for _ in range(5):
        gap, written = _command(dev, brakes=False, seconds=seconds)
        if gap < 0.6 * COMMAND_TIMEOUT_S:
            return dev.read(), written
        dev.reset()
    raise AssertionError("this machine never let the test command steadily for %.1f s" % seconds)


def _wait(predicate, seconds: float, what: str):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.001)
    raise AssertionError(f"not within {seconds} s: {what}")


def test_the_mock_brakes_and_faults_when_commands_stop_until_reset():
    dev = RemoteMockDevice(patient=None)
    try:
        s, stopped = _command_steadily(dev, 0.3)  # then the loop "hangs": no more commands
        assert not s.brakes_engaged and all(DriveState.enabled(w) for w in s.drive_status)
        s = _wait(lambda: (lambda x: x if x.brakes_engaged else None)(dev.read()), 2.0, "brakes on")
        waited = time.monotonic() - stopped
        assert waited >= COMMAND_TIMEOUT_S - 0.002, waited  # not before the deadline
        assert all(DriveState.faulted(w) for w in s.drive_status)
        _command(dev, brakes=False, seconds=0.15)  # commands come back: still refused (latched)
        s = dev.read()
        assert s.brakes_engaged and all(DriveState.faulted(w) for w in s.drive_status)
        dev.reset()
        s, _ = _command_steadily(dev, 0.15)
        assert not s.brakes_engaged and all(DriveState.enabled(w) for w in s.drive_status)
    finally:
        dev.close()


def _children(pid: int) -> list[int]:
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/children") as f:
            out += [int(c) for c in f.read().split()]
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("sig, code", [(signal.SIGKILL, "loop_dead"), (signal.SIGSTOP, "loop_stalled")],
                         ids=["killed", "hung"])
def test_a_killed_or_hung_loop_leaves_the_device_braked_and_no_mock_behind(tmp_path, sig, code):
    """SIGKILL: the loop dies. SIGSTOP: it hangs, alive; the server ends it after 0.5 s of silence
    (it must not wake up and command the device again). Either way the server reports it, and the
    mock, seeing its commands stop and then its owner go, is braked and gone."""
    cpus_before = os.sched_getaffinity(0)

    async def main():
        async with ClinicServer(ServerConfig(realtime=True, data_dir=str(tmp_path),
                                             device_options={"patient": "p01_mild"})) as srv:
            srv.add_patient(patient_id="P-KILL", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3,
                            forearm_m=0.27, device_height_m=0.86)
            srv.select_patient("P-KILL")
            srv.set_mode("gravity")
            srv.device_call("perform", [Move(spec.peg_target(1, 0.86, "right", 0.03)), Move(None)])
            loop_pid = srv.runner.info["pid"]
            mock_pid = next(c for c in _children(loop_pid)
                            if open(f"/proc/{c}/cmdline").read().find("multiprocessing") >= 0
                            and any("/dev/shm/psm_" in line for line in open(f"/proc/{c}/maps")))
            shm_path = next(line.split()[-1] for line in open(f"/proc/{mock_pid}/maps") if "/dev/shm/psm_" in line)
            shm = shared_memory.SharedMemory(name=os.path.basename(shm_path))
            sample = remote._Block(shm, remote._layout()[0], N_SAMPLE)
            try:
                # the device is live: the patient reaches holding the enable switch, the brakes are off.
                # On a loaded 2-core VM the hypervisor can steal the loop's CPU for long enough that it
                # rightly faults (overruns) first: then reset and ask the patient again
                for attempt in range(6):
                    try:
                        await asyncio.to_thread(_wait, lambda: sample.read()[41] == 0.0, 4.0, "brakes released")
                        break
                    except AssertionError:
                        if attempt == 5:
                            raise AssertionError(f"the loop never ran cleanly for long: {srv.events[-3:]}")
                        srv.reset()
                        await asyncio.sleep(0.5)  # the patient lets go of the switch, the faults clear
                        srv.device_call("perform", [Move(spec.peg_target(1, 0.86, "right", 0.03)), Move(None)])
                os.kill(loop_pid, sig)
                killed = time.monotonic()
                if sig == signal.SIGSTOP:  # the mock's own watchdog acts first, long before the server
                    await asyncio.to_thread(_wait, lambda: sample.read()[41] == 1.0, 0.8 * LOOP_SILENT_S,
                                            "brakes on by the mock's watchdog")
                await asyncio.to_thread(_wait, lambda: not _alive(mock_pid), 5.0, "the mock process gone")
                gone = time.monotonic() - killed
                d = sample.read()
                assert d[41] == 1.0, "brakes not on after the loop died"
                assert all(DriveState.faulted(int(w)) for w in d[42:49])
                print(f"mock gone {gone * 1e3:.0f} ms after the loop's {sig.name}")
                assert gone < 2.0 + (LOOP_SILENT_S if sig == signal.SIGSTOP else 0.0)
                while srv.loop_error is None and time.monotonic() - killed < 5.0:
                    await asyncio.sleep(0.05)
                assert [e["code"] for e in srv.events if e.get("kind") == "fault"][-1:] == [code], srv.events[-3:]
                assert not srv.runner.alive
                assert not os.path.exists(shm_path), "the shared memory outlived both its users"
            finally:
                shm.close()
    asyncio.run(main())
    # the server left the loop's CPU to the loop while it ran, and gives it back when it stops
    assert all(os.sched_getaffinity(int(t)) == cpus_before for t in os.listdir("/proc/self/task"))
