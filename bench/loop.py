"""Hardware-loop benchmark: the clinic server in real time on the mock device, recording on and
the server's other tasks busy; tick statistics from the recording.

    python bench/loop.py --seconds 60 --json [--mode gravity] [--rate 1000] [--no-patient]
                         [--isolate-loop-cpu]

``--mode``: one of the registered treatment modes, or several separated by commas (each its own
session, in turn). With the patient, it reaches for a target and back every 10 s (the enable
switch held about 8 s of each 10), so a mode's active path is measured. Prints one JSON object per mode (under ``modes``): ticks, overruns (period >
1.5 ms), period error |period - 1/rate| p50/p99/max, tick compute p50/p99 (the controller's
pipeline), device I/O p50/p99, and what the loop process got from the OS (CPU, scheduling).
Targets on a 2-core machine (the tick issue): compute p50 <= 50 us and p99 <= 150 us.

A two-arm mode (``--mode mirror``) runs on the two-arm mock (``mock-bilateral``: both arms in
the mock's process, the loop ticking both): the patient's unaffected arm leads the reach, the
affected arm is moved along its mirror image; the compute figures are the whole two-arm tick.

``--isolate-loop-cpu`` keeps every thread of this benchmark's own process tree off the loop's
CPU (bench/isolation.py); other programs are left alone (a clinic computer dedicates the CPU at
boot: docs/server.md).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from isolation import OwnThreadsOffLoopCpu  # noqa: E402

from controller import modes as M  # noqa: E402
from server.app.clinic import ClinicServer, ServerConfig  # noqa: E402
from server.storage import reading  # noqa: E402


async def busy(stop: asyncio.Event) -> None:
    """The server's other work: snapshots to JSON at 30 Hz (a UI), and 2 ms of CPU every 20 ms."""
    while not stop.is_set():
        t = time.perf_counter()
        while time.perf_counter() - t < 0.002:
            sum(i * i for i in range(200))
        await asyncio.sleep(0.018)


async def run(seconds: float, rate: float, patient: bool, listeners: int, mode: str = "gravity") -> dict:
    data = tempfile.mkdtemp(prefix="exo-bench-")
    two = M.get(mode).bilateral
    if two and not patient:
        raise SystemExit(f"--no-patient: the two-arm mock ({mode}) needs its patient")
    cfg = ServerConfig(realtime=True, rate_hz=rate, data_dir=data, device="mock-bilateral" if two else "mock",
                       device_options={"patient": "p01_mild" if patient else None})
    server = ClinicServer(cfg)
    await server.start()
    server.add_patient(patient_id="BENCH", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3, forearm_m=0.27,
                       device_height_m=0.86)
    server.select_patient("BENCH")
    server.set_mode(mode, data=_bench_data(mode))
    sink = []
    for _ in range(listeners):
        server.listeners.append(lambda snap: sink.append(json.dumps(snap, default=str)[:10]))
    stop = asyncio.Event()
    burner = asyncio.create_task(busy(stop))
    lead = ("left" if server.arm.side == "right" else "right") if two else server.arm.side  # the arm whose moves are scripted
    reacher = asyncio.create_task(reaches(server, stop, lead)) if patient else None
    await asyncio.sleep(seconds)
    stop.set()
    await burner
    if reacher is not None:
        await reacher
    path = server.recorder.path
    setup = server.runner.info.get("setup", {})
    await server.stop()
    setup = dict(setup, loop_stats=server.runner.stats)
    return dict(tick_figures(path, rate), mode=mode, arms=2 if two else 1, seconds=seconds, expected_ticks=int(seconds * rate),
                patient=patient, ui_listeners=listeners, loop_process=setup)


def _bench_data(mode: str) -> dict | None:
    """A mode's required array parameters when the bench's patient has no fit: for emg-admittance
    the DAS4 model's own muscle parameters (a tick costs the same whatever their values)."""
    if mode != "emg-admittance":
        return None
    from controller.emg.mode import default_model

    return {"emg_model": default_model()}


async def reaches(server, stop: asyncio.Event, side: str = "right", period_s: float = 10.0) -> None:
    """The virtual patient reaches for chapter 4's target 3 and back every ``period_s`` with its
    ``side`` arm, so that a mode's active path (the enable switch held, the device moving) is what
    the ticks measure."""
    from controller.trial import Move
    from protocols import spec

    h = 0.86
    pre, deep = spec.peg_target(3, h, side, 0.04), spec.peg_target(3, h, side, -0.02)
    while not stop.is_set():
        server.device_call("perform", [Move(pre, dwell_s=0.2), Move(deep, duration_s=0.8, dwell_s=0.3),
                                       Move(pre, duration_s=0.6), Move(None)])
        try:
            await asyncio.wait_for(stop.wait(), period_s)
        except asyncio.TimeoutError:
            pass


def tick_figures(path, rate: float) -> dict:
    """The loop's figures from a session's recording."""
    d = reading.read(path)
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
    p.add_argument("--mode", default="gravity", help="treatment mode(s), comma-separated: " + ", ".join(M.REGISTRY))
    p.add_argument("--no-patient", action="store_true")
    p.add_argument("--ui-listeners", type=int, default=1)
    p.add_argument("--isolate-loop-cpu", action="store_true",
                   help="keep this benchmark's own threads (and its children's) off the loop's CPU")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    modes = [m.strip() for m in a.mode.split(",") if m.strip()]
    for m in modes:
        if m not in M.REGISTRY:
            raise SystemExit(f"--mode {m!r}: allowed: {', '.join(M.REGISTRY)}")
    guard = OwnThreadsOffLoopCpu() if a.isolate_loop_cpu else contextlib.nullcontext()
    out = {"modes": {}}
    with guard:
        for m in modes:
            out["modes"][m] = asyncio.run(run(a.seconds, a.rate, not a.no_patient, a.ui_listeners, m))
    out["own_threads_moved_off_loop_cpu"] = sorted(guard.moved) if a.isolate_loop_cpu else []
    print(json.dumps(out) if a.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
