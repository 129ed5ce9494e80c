"""Hardware-loop benchmark: the clinic server in real time on the mock device, recording on and
the server's other tasks busy; tick statistics from the recording.

    python bench/loop.py --seconds 60 --json [--rate 1000] [--no-patient]
                         [--kernel-threads-off-loop-cpu | --isolate-loop-cpu]

Prints one JSON object: ticks, overruns (period > 1.5 ms), period error |period - 1/rate|
p50/p99/max, tick compute p50/p99 (the controller's pipeline), device I/O p50/p99, and what the
loop process got from the OS (CPU, scheduling). Targets on a 2-core machine: 0 overruns, period
error p99 <= 100 us, compute p99 <= 300 us.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import tempfile
import time

import numpy as np

from server.storage import recording
from server.app.clinic import ClinicServer, ServerConfig


def kernel_threads_off(user_tasks: bool = False) -> dict:
    """Move every movable kernel thread allowed on the loop's CPU (the last, ``server.realtime.process``)
    to the other CPUs, as a real-time deployment isolates that CPU (root only; per-CPU kernel
    threads refuse). ``user_tasks``: every other thread of the machine too, as ``isolcpus``
    does at boot (on this VM its own agent processes run there). Affinity is per thread, so
    each thread of each process is moved. Returns {tid: (name, old affinity)} for ``restore``."""
    cpus = os.cpu_count() or 1
    if cpus < 2:
        raise SystemExit("--kernel-threads-off-loop-cpu and --isolate-loop-cpu need 2 or more CPUs")
    cpu, moved = cpus - 1, {}
    others = set(range(cpus)) - {cpu}
    # a SIGTERM (a timeout, a kill) unwinds through the caller's ``finally: restore(moved)``
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                with open(f"/proc/{pid}/task/{tid}/stat") as f:
                    stat = f.read()
                flags = int(stat[stat.rfind(")") + 2:].split()[6])
                if not (flags & 0x00200000 or user_tasks):  # PF_KTHREAD
                    continue
                old = os.sched_getaffinity(int(tid))
                if cpu in old and others:
                    os.sched_setaffinity(int(tid), others & old or others)
                    moved[int(tid)] = (stat[stat.find("(") + 1:stat.rfind(")")], sorted(old))
            except (OSError, ValueError):
                continue  # gone, per-CPU, or not permitted
    return moved


def restore(moved: dict) -> None:
    for pid, (_, old) in moved.items():
        try:
            os.sched_setaffinity(pid, set(old))
        except OSError:
            pass


async def busy(stop: asyncio.Event) -> None:
    """The server's other work: snapshots to JSON at 30 Hz (a UI), and 2 ms of CPU every 20 ms."""
    while not stop.is_set():
        t = time.perf_counter()
        while time.perf_counter() - t < 0.002:
            sum(i * i for i in range(200))
        await asyncio.sleep(0.018)


async def run(seconds: float, rate: float, patient: bool, listeners: int) -> dict:
    data = tempfile.mkdtemp(prefix="exo-bench-")
    cfg = ServerConfig(realtime=True, rate_hz=rate, data_dir=data,
                       device_options={"patient": "p01_mild" if patient else None})
    server = ClinicServer(cfg)
    await server.start()
    server.add_patient(patient_id="BENCH", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3, forearm_m=0.27,
                       device_height_m=0.86)
    server.select_patient("BENCH")
    server.set_mode("gravity")
    sink = []
    for _ in range(listeners):
        server.listeners.append(lambda snap: sink.append(json.dumps(snap, default=str)[:10]))
    stop = asyncio.Event()
    burner = asyncio.create_task(busy(stop))
    await asyncio.sleep(seconds)
    stop.set()
    await burner
    path = server.recorder.path
    setup = server.runner.info.get("setup", {})
    await server.stop()
    setup = dict(setup, loop_stats=server.runner.stats)
    return dict(tick_figures(path, rate), seconds=seconds, expected_ticks=int(seconds * rate), patient=patient,
                ui_listeners=listeners, loop_process=setup)


def tick_figures(path, rate: float) -> dict:
    """The loop's figures from a session's recording."""
    d = recording.read(path)
    period = d.column("period_s")[1:]
    err = np.abs(period - 1.0 / rate)
    compute, io = d.column("compute_s"), d.column("io_s")
    return {
        "rate_hz": rate, "ticks": int(len(d.ticks)),
        "overruns": int(np.sum(period > 1.5e-3)),
        "period_error_p50_us": float(np.percentile(err, 50) * 1e6),
        "period_error_p99_us": float(np.percentile(err, 99) * 1e6),
        "period_error_max_us": float(err.max() * 1e6),
        "compute_p50_us": float(np.percentile(compute, 50) * 1e6),
        "compute_p99_us": float(np.percentile(compute, 99) * 1e6),
        "device_io_p50_us": float(np.percentile(io, 50) * 1e6),
        "device_io_p99_us": float(np.percentile(io, 99) * 1e6),
        "faults": [ev["code"] for ev in d.events if ev.get("kind") == "fault"],
        "recording_complete": d.complete,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--no-patient", action="store_true")
    p.add_argument("--ui-listeners", type=int, default=1)
    p.add_argument("--kernel-threads-off-loop-cpu", action="store_true",
                   help="(root) move movable kernel threads off the loop's CPU for the run, then back")
    p.add_argument("--isolate-loop-cpu", action="store_true",
                   help="(root) move every movable thread of the machine, kernel or user, off the loop's CPU for the run")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    moved = kernel_threads_off(a.isolate_loop_cpu) if a.kernel_threads_off_loop_cpu or a.isolate_loop_cpu else {}
    try:
        out = asyncio.run(run(a.seconds, a.rate, not a.no_patient, a.ui_listeners))
    finally:
        restore(moved)
    out["threads_moved_off_loop_cpu"] = sorted({name for name, _ in moved.values()})
    print(json.dumps(out) if a.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
