"""Does a browser client slow the hardware loop? The clinic server in real time on the mock
device (patient p01, recording on, gravity mode) with its viser UI, run for the same time with
no browser and with a headless Chromium signed in and watching the live 3D arm (30 Hz updates).
The loop's figures come from each session's recording.

    python bench/ui.py --seconds 20 [--rounds 3] [--isolate-loop-cpu] --json

A third session, the control, replaces the browser by a busy Python loop on the same cores: the
cost any load beside the loop has on this machine, browser or not.

Prints one JSON object: every session's figures, the median of each kind over the rounds and
the medians' ratios to the session without a browser. Target:
with a browser, period error p99 and compute p99 within 10 % of without (issue 6). The browser
runs pinned off the loop's CPU, as the server pins itself (in a clinic it usually runs on
another computer, which costs the loop nothing but the websocket).

``--isolate-loop-cpu`` keeps every thread of the benchmark's own process tree (the sessions, the
browser, the burner) off the loop's CPU (bench/isolation.py). Other programs' threads and the
kernel's stay where they are: a clinic computer dedicates the loop's CPU at boot (docs/server.md).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import contextlib  # noqa: E402

from isolation import OwnThreadsOffLoopCpu  # noqa: E402
from loop import tick_figures  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def session(seconds: float, browser: bool, burner: bool = False) -> dict:
    """One session in its own process (bench/ui_session.py); the loop's figures from its recording."""
    cmd = [sys.executable, os.path.join(ROOT, "bench", "ui_session.py"), "--seconds", str(seconds)]
    cmd += (["--browser"] if browser else []) + (["--burner"] if burner else [])
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT),
                         check=True).stdout
    run = json.loads(out.strip().splitlines()[-1])
    return dict(tick_figures(run["recording"], 1000.0), ui_frames_per_s=run["ui_frames_per_s"], browser=browser,
                burner=burner, loop_cpu=run["loop_cpu"], **whole_life(run.get("loop_stats") or {}))


def whole_life(stats: dict) -> dict:
    """The loop process's whole life (start-up included, unlike the recording's figures): its
    overruns, the time they came late by, and where the CPU's time went meanwhile
    (server.realtime.cpu_accounting): the hypervisor's steal, interrupts, other tasks of the guest."""
    os_ = stats.get("os", {})
    return {"slow_publish": stats.get("slow_publish"), "life_s": stats.get("wall_s"),
            "life_overruns": stats.get("overruns"), "life_overrun_late_ms": stats.get("overrun_late_ms"),
            "loop_cpu_steal_ms": os_.get("cpu_steal_ms"),
            "loop_cpu_irq_ms": (os_.get("cpu_irq_ms") or 0.0) + (os_.get("cpu_softirq_ms") or 0.0),
            "loop_thread_preemptions": os_.get("thread_nonvoluntary_ctxt_switches"),
            "loop_thread_run_delay_ms": os_.get("thread_run_delay_ms")}


KEYS = ("period_error_p99_us", "compute_p99_us", "device_io_p99_us", "compute_p50_us", "overruns", "life_overrun_late_ms",
        "loop_cpu_steal_ms", "loop_cpu_irq_ms", "loop_thread_preemptions", "loop_thread_run_delay_ms")
KINDS = {"without_browser": (False, False), "with_browser": (True, False), "with_burner": (False, True)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--rounds", type=int, default=1, help="the three sessions alternated this many times; medians")
    p.add_argument("--isolate-loop-cpu", action="store_true",
                   help="keep this benchmark's own threads (and its children's) off the loop's CPU")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    if not 1 <= a.rounds <= 20:
        raise SystemExit(f"--rounds is {a.rounds}; allowed: 1 .. 20")
    runs = {k: [] for k in KINDS}
    guard = OwnThreadsOffLoopCpu() if a.isolate_loop_cpu else contextlib.nullcontext()
    with guard:
        for _ in range(a.rounds):  # alternated, so that a drift of the machine hits every kind alike
            for kind, (browser, burner) in KINDS.items():
                runs[kind].append(session(a.seconds, browser, burner))
    med = {kind: {k: float(statistics.median(r[k] for r in rs)) for k in KEYS} for kind, rs in runs.items()}
    base = med["without_browser"]

    def ratio(x):
        return {k: x[k] / base[k] if base[k] else None for k in KEYS[:4]}

    out = {"seconds": a.seconds, "rounds": a.rounds, "median": med, "runs": runs,
           "own_threads_moved_off_loop_cpu": sorted(guard.moved) if a.isolate_loop_cpu else [],
           "ratio_with_to_without": ratio(med["with_browser"]), "ratio_burner_to_without": ratio(med["with_burner"]),
           "target": "ratios <= 1.10 for period_error_p99_us and compute_p99_us",
           "control": "the burner is a busy Python loop on the browser's cores: what any load there costs the loop"}
    print(json.dumps(out) if a.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
