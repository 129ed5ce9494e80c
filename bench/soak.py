"""The soak (issue 17, item 5): the clinic on the mock in real time for a while, protocols looping,
recording on, a headless Chromium signed in and watching; then every recording checked.

    python bench/soak.py --minutes 30 [--protocol peg-in-hole-short] [--session-minutes 5] --json

A new session (a new recording) every ``--session-minutes``, as a clinic's day has several. Prints
one JSON object: the loop's whole-life overruns and its time accounting (where the time it did not
get went: server.realtime.cpu_accounting), the faults latched (from the recordings), the resident
memory of the server, the loop and the mock's processes every 15 s and its growth after the first
minute, each recording's size and whether it reads back complete, the trials' ends, and how long
the mock's process waited for a CPU (what its stale-feedback faults come from).
Target (issue 17): 0 faults the accounting does not explain, memory growth under 5 % after the
first minute, every recording valid.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from bench.ui_session import BROWSER, PASSWORD  # noqa: E402  (a browser signed in as "bench", watching)
from clinic_ui.app import ClinicUI  # noqa: E402
from protocols.runner import ProtocolRunner  # noqa: E402
from protocols.spec import load as load_protocol  # noqa: E402
from server.app.clinic import ClinicServer, ServerConfig  # noqa: E402
from tests.ui.pages import free_port  # noqa: E402

SAMPLE_S = 15.0


def rss_mb(pid: int | None) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            return next(int(ln.split()[1]) for ln in f if ln.startswith("VmRSS:")) / 1024.0
    except (FileNotFoundError, StopIteration, TypeError):
        return None


def schedstat_ms(pid: int | None) -> dict | None:
    """A process's main thread from the kernel's schedstat: time run and time waited for a CPU (ms)."""
    try:
        with open(f"/proc/{pid}/schedstat") as f:
            run_ns, delay_ns, _ = (int(x) for x in f.read().split())
        return {"run_ms": run_ns / 1e6, "run_delay_ms": delay_ns / 1e6}
    except (FileNotFoundError, TypeError, ValueError):
        return None


def children(pid: int) -> list[int]:
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/children") as f:
            out += [int(c) for c in f.read().split()]
    return out


def check(path: str) -> dict:
    """A recording read back: complete, its ticks, faults and trial ends."""
    from server.storage import reading

    info = reading.info(path)
    rec = reading.read(path)
    ends = [e.get("status") for e in rec.events if e.get("kind") == "trial_end"]
    return {"path": os.path.basename(path), "mb": round(os.path.getsize(path) / 1e6, 1),
            "complete": bool(info["complete"]), "ticks": int(len(rec.column("t_s"))),
            "faults": [e.get("code") for e in rec.events if e.get("kind") == "fault"],
            "trial_ends": {s: ends.count(s) for s in sorted(set(ends))}}


async def soak(minutes: float, protocol: str, session_minutes: float) -> dict:
    data = tempfile.mkdtemp(prefix="exo-bench-soak-")
    server = ClinicServer(ServerConfig(realtime=True, data_dir=data, device_options={"patient": "p01_mild"}))
    await server.start()
    await asyncio.to_thread(server.store.add_therapist, "bench", PASSWORD, "therapist")
    server.add_patient(patient_id="SOAK", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3, forearm_m=0.27,
                       device_height_m=0.86)
    port = free_port()
    ui = ClinicUI(server, port=port)
    await ui.start()
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        sys.exit("this benchmark needs Debian's chromium (apt-get install -y chromium)")
    loop_pid = server.runner.proc.pid
    mock_pid = next(iter(children(loop_pid)), None)
    browser = subprocess.Popen([sys.executable, "-c", BROWSER, f"http://127.0.0.1:{port}", exe, str(60 * minutes + 120)],
                               stdout=subprocess.PIPE, stderr=open(os.path.join(data, "browser.log"), "w"), text=True,
                               env=dict(os.environ, PYTHONPATH=ROOT))
    memory, recordings, runs, faults_seen = [], [], 0, 0
    mock_before = schedstat_ms(mock_pid)  # the simulated device shares the other CPU with the server and the browser
    p = load_protocol(protocol)
    t0 = time.monotonic()
    end_at = t0 + 60 * minutes

    async def sample():
        while True:
            memory.append({"t_s": round(time.monotonic() - t0, 1), "server_mb": rss_mb(os.getpid()),
                           "loop_mb": rss_mb(loop_pid), "mock_mb": rss_mb(mock_pid)})
            await asyncio.sleep(SAMPLE_S)

    sampler = asyncio.create_task(sample())
    try:
        line = await asyncio.to_thread(browser.stdout.readline)
        if "ready" not in line:
            raise RuntimeError("the browser did not sign in: " + open(os.path.join(data, "browser.log")).read()[-2000:])
        while time.monotonic() < end_at:
            server.select_patient("SOAK")
            recordings.append(str(server.recorder.path))
            session_end = min(end_at, time.monotonic() + 60 * session_minutes)
            while time.monotonic() < session_end:
                runner = ProtocolRunner(server, p, runs, 0.86, "right", auto_reset=True)
                await runner.run()
                runs += 1
                faults_seen += runner.faults_seen
            server.end_session()
    finally:
        mock_after = schedstat_ms(mock_pid)
        sampler.cancel()
        browser.kill()
        browser.wait()
        ui.stop()
        await server.stop()
    stats = server.runner.stats or {}
    after_first = [m for m in memory if m["t_s"] >= 60.0]

    def growth(key):
        vals = [m[key] for m in after_first if m[key] is not None]
        return round(100.0 * (vals[-1] - vals[0]) / vals[0], 2) if len(vals) >= 2 else None

    checked = [check(r) for r in recordings]
    shutil.rmtree(data, ignore_errors=True)
    return {"minutes": minutes, "protocol": protocol, "protocol_runs": runs, "sessions": len(recordings),
            "faults_during_trials": faults_seen, "faults": sorted({c for r in checked for c in r["faults"]}),
            "loop": {k: stats.get(k) for k in ("ticks", "wall_s", "overruns", "overrun_late_ms", "slow_publish",
                                               "dropped_batches")} | {"os": stats.get("os")},
            "mock_process": None if not (mock_before and mock_after) else
            {k: round(mock_after[k] - mock_before[k], 1) for k in mock_before},
            "memory_growth_after_1_min_pct": {k: growth(k) for k in ("server_mb", "loop_mb", "mock_mb")},
            "memory": memory, "recordings": checked,
            "every_recording_complete": all(r["complete"] for r in checked)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--protocol", default="peg-in-hole-short")
    ap.add_argument("--session-minutes", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = asyncio.run(soak(a.minutes, a.protocol, a.session_minutes))
    print(json.dumps(out) if a.json else json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
