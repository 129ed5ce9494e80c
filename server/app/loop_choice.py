"""Which loop the clinic runs on this machine: the real-time loop process, or the mock on
simulated time paced to the wall clock.

The real-time loop holds its 1 ms period only with a CPU to itself; beside it the mock device
(its own process), the server, the UI and, on a demo machine, the browser need CPUs too. On a
2-core machine with a browser open the loop missed thousands of periods a minute and faulted
before anyone signed in (issue 13). So `serve --mock` decides at start: too few cores, or a
short measured warm-up that misses periods, and it runs on simulated time instead, which never
overruns (it may run slower than the wall clock). The real device never falls back: where it
cannot hold its rate it refuses to start, with the reason.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from controller.errors import ExoError

MOCK_REALTIME_MIN_CPUS = 3  # the loop alone on one; the mock's process; the server, the UI and a browser
DEVICE_MIN_CPUS = 2  # the loop alone on one; the server and the UI on the other
WARMUP_S = 3.0
WARMUP_MAX_OVERRUN_FRACTION = 0.001  # 3 late ticks in 3 s: a clinic's session would fault within minutes
WARMUP_MIN_RATE_FRACTION = 0.98  # ticks seen over ticks due


@dataclass(frozen=True)
class LoopChoice:
    realtime: bool
    sim_speed: float | None  # simulated time: the pace (1 = the wall clock), None for real time
    reason: str

    def describe(self) -> str:
        kind = "the real-time loop" if self.realtime else f"simulated time paced to x{self.sim_speed:g} of the wall clock"
        return f"{kind}: {self.reason}"


def usable_cpus() -> int:
    """CPUs this process may run on (a container or `taskset` may give fewer than the machine has)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def first_choice(mock: bool, realtime_forced: bool, sim_speed: float | None, cpus: int) -> LoopChoice | None:
    """The choice made before any warm-up; None when a warm-up of the real-time loop decides.
    Raises ``CannotHoldRate`` for the real device on a machine too small for it."""
    if sim_speed is not None:
        return LoopChoice(False, float(sim_speed), f"--sim-speed {sim_speed:g} was given")
    if realtime_forced:
        return LoopChoice(True, None, "--realtime was given")
    if not mock:
        if cpus < DEVICE_MIN_CPUS:
            raise CannotHoldRate(f"this machine gives the server {cpus} CPU; the device's loop needs one to itself "
                                 f"and the server another ({DEVICE_MIN_CPUS} or more)")
        return None
    if cpus < MOCK_REALTIME_MIN_CPUS:
        return LoopChoice(False, 1.0, f"this machine gives the server {cpus} CPUs; the real-time loop needs one to "
                                      f"itself, one for the simulated device and one for the server, the UI and a "
                                      f"browser ({MOCK_REALTIME_MIN_CPUS} or more). Force it with --realtime")
    return None


def judge_warmup(ticks: int, overruns: int, seconds: float, rate_hz: float) -> str | None:
    """None if a warm-up of ``seconds`` held the rate; else why not, in words."""
    due = seconds * rate_hz
    if ticks < WARMUP_MIN_RATE_FRACTION * due:
        return f"the loop ran {ticks / seconds:,.0f} ticks/s in a {seconds:g} s warm-up instead of {rate_hz:,.0f}"
    if overruns > WARMUP_MAX_OVERRUN_FRACTION * ticks:
        return (f"the loop missed {overruns:,} of {ticks:,} periods in a {seconds:g} s warm-up: "
                "this machine is too busy to hold it")
    return None


class CannotHoldRate(ExoError):
    """The real device's loop cannot hold its rate here: the server refuses to start."""
