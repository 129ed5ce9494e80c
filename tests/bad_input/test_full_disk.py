"""A full disk during a session (issue 17, item 3): the recording's write fails, the device is
stopped (e-stop, latched), the protocol is aborted instead of running on unrecorded, the session
is marked in the store, and what reached the disk is kept (a file cut short that
``exo-clinic recording recover`` rebuilds). The disk fills in a child process by its own file size
limit (RLIMIT_FSIZE, its SIGXFSZ ignored: the write fails with EFBIG as a full disk's with
ENOSPC), set once the session has started; nothing outside the child is touched."""

import json
import os
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = textwrap.dedent("""
    import asyncio, json, resource, signal, sys
    from pathlib import Path
    from protocols.runner import ProtocolRunner
    from protocols.spec import load
    from server.app.clinic import ClinicServer, ServerConfig
    from server.sim import config as PC

    async def main(data):
        cfg = PC.load("p01_mild")
        srv = ClinicServer(ServerConfig(realtime=False, data_dir=Path(data), device_options={"patient": cfg.source}))
        await srv.start()
        srv.add_patient(patient_id=cfg.id, side=cfg.side, height_m=cfg.height_m, mass_kg=cfg.mass_kg,
                        upper_arm_m=cfg.upper_arm_m, forearm_m=cfg.forearm_m, device_height_m=cfg.device_height_m)
        sid = srv.select_patient(cfg.id)
        await srv.run_for(2.0)
        path = srv.recorder.path
        srv.recorder.flush()
        limit = path.stat().st_size + 400_000  # about 2 s more of recording
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
        runner = ProtocolRunner(srv, load("peg-in-hole-short"), 0, cfg.device_height_m, cfg.side, auto_reset=True)
        result = await runner.run()
        await srv.run_for(0.5)
        snap = srv.snapshot()
        resource.setrlimit(resource.RLIMIT_FSIZE, (hard, hard))
        await srv.stop()
        print(json.dumps({"session": sid, "path": str(path), "limit": limit, "result": result,
                          "faults": snap.get("faults"), "brakes": snap.get("brakes"),
                          "tau": snap.get("tau_motor_nm"), "recording_error": snap.get("recording_error"),
                          "session_now": snap.get("session_id"),
                          "events": [e["kind"] for e in snap.get("events", [])]}))

    asyncio.run(main(sys.argv[1]))
""")


def _cli(*args, data):
    return subprocess.run([sys.executable, "-m", "clinic_ui.cli", "--data", str(data), *args], capture_output=True,
                          text=True, timeout=300, cwd=ROOT)


def test_a_full_disk_stops_the_device_aborts_the_protocol_and_keeps_what_was_recorded(tmp_path):
    data = tmp_path / "d"
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(data)], capture_output=True, text=True, cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Traceback" not in out.stderr, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    sid = r["session"]
    assert r["recording_error"].startswith(f"the recording of session {sid} failed (File too large): the device "
                                           "is stopped"), r["recording_error"]
    assert "estop" in r["faults"] and r["brakes"] == 1.0 and not any(r["tau"]), r
    assert r["result"]["status"] == "aborted" and r["result"]["trials"] < 4, r["result"]
    assert r["session_now"] is None and "recording_failed" in r["events"]
    db = sqlite3.connect(data / "clinic.db")
    (status,) = db.execute("SELECT status FROM sessions WHERE id = ?", (sid,)).fetchone()
    assert status == "recording_failed"
    path = Path(r["path"])
    assert 0 < path.stat().st_size <= r["limit"]
    info = _cli("recording", "info", str(path), "--json", data=data)
    assert info.returncode == 1, info.stdout + info.stderr  # cut short, as after a crash
    fixed = tmp_path / "fixed.mcap"
    rec = _cli("recording", "recover", str(path), str(fixed), data=data)
    assert rec.returncode == 0, rec.stderr
    info = _cli("recording", "info", str(fixed), "--json", data=data)
    assert info.returncode == 0, info.stdout + info.stderr
    summary = json.loads(info.stdout.strip().splitlines()[-1])
    assert summary["ticks"] >= 2000, summary  # the 2 s before the limit and some after it
