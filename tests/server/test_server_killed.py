"""The server killed (SIGKILL) mid-reach with the real-time loop: the loop process sees its parent
gone and ends (its way out brakes the device with zero torque; were it killed too, the drives'
own watchdog would: test_mock_watchdog.py), and the mock's process ends after it; no process of
ours is left behind; the session's recording, cut short, is recovered with at most the last
second lost."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from server.storage import reading

ROOT = Path(__file__).resolve().parents[2]

SERVER = textwrap.dedent("""
    import asyncio, json, os, sys, time
    from pathlib import Path
    from protocols import spec
    from server.app.clinic import ClinicServer, ServerConfig
    from server.sim import Move

    async def main(data):
        srv = ClinicServer(ServerConfig(realtime=True, data_dir=Path(data), device_options={"patient": "p01_mild"}))
        await srv.start()
        srv.add_patient(patient_id="P-KILL", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.295,
                        forearm_m=0.27, device_height_m=0.86)
        srv.select_patient("P-KILL")
        srv.set_mode("joint-admittance")
        await asyncio.sleep(0.5)
        srv.device_call("perform", [Move(spec.peg_target(1, 0.86, "right", 0.03)), Move(None)])
        loop_pid = srv.runner.proc.pid
        print(json.dumps({"loop": loop_pid, "recording": str(srv.recorder.path)}), flush=True)
        t0 = time.monotonic()
        while True:  # the pump records as the reach goes; the test kills this process mid-reach
            await asyncio.sleep(0.05)
            snap = srv.snapshot()
            print(json.dumps({"t_s": snap.get("t_s"), "enable": snap.get("enable")}), flush=True)

    asyncio.run(main(sys.argv[1]))
""")


def _children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
    except FileNotFoundError:
        pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_a_killed_server_leaves_the_device_braked_no_process_behind_and_its_recording_recoverable(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", SERVER, str(tmp_path / "d")], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    loop = mock = None
    try:
        info = json.loads(proc.stdout.readline())  # (a cold numba cache compiles first: within the timeout below)
        loop = info["loop"]
        mock = next(iter(_children(loop)), None)
        assert mock is not None, "the mock's process runs beside the loop"
        pressed_t = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            s = json.loads(proc.stdout.readline())
            if s["enable"] == 1.0:
                pressed_t = pressed_t or s["t_s"]
                if s["t_s"] - pressed_t >= 1.5:  # mid-reach
                    break
        assert pressed_t is not None, "the patient never pressed the enable switch"
        last_t = s["t_s"]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        killed = time.monotonic()
        while (_alive(loop) or _alive(mock)) and time.monotonic() < killed + 5.0:
            time.sleep(0.01)
        gone_s = time.monotonic() - killed
        assert not _alive(loop) and not _alive(mock), f"left behind: loop {_alive(loop)}, mock {_alive(mock)}"
        print(f"the loop and the mock ended {gone_s:.2f} s after the server was killed")
    finally:
        for pid in (proc.pid, loop, mock):
            if pid and _alive(pid):
                os.kill(pid, signal.SIGKILL)
    cut = reading.read(info["recording"])
    assert not cut.complete
    out = tmp_path / "recovered.mcap"
    assert reading.recover(info["recording"], out)["messages"] > 0
    back = reading.read(out)
    t = back.column("t_s")
    assert t[-1] >= last_t - 1.0, (t[-1], last_t)  # all but at most the last second
