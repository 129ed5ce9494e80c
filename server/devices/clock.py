"""Clocks for the hardware loop: wall time for hardware, simulated time for the mock in tests.

Both give a monotonic time in seconds and a way to wait until an absolute deadline, so the same
loop code paces itself on either (docs/decisions.md, "Clocks").
"""

from __future__ import annotations

import time


class WallClock:
    """time.monotonic(), with sleep-then-spin waits to an absolute deadline.

    ``spin_s``: the last part of each wait is a busy spin (timers overshoot by 50-500 us; see
    DESIGN.md's measured facts). ``sleep_until`` returns the lateness in seconds (>= 0).
    """

    simulated = False

    def __init__(self, spin_s: float = 200e-6):
        self.spin_s = spin_s

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> float:
        remaining = deadline_s - time.monotonic()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while True:
            now = time.monotonic()
            if now >= deadline_s:
                return now - deadline_s


class SimClock:
    """Simulated time: ``sleep_until`` jumps to the deadline at once, so a 10-minute session
    runs as fast as the computation allows. ``now`` never goes backwards."""

    simulated = True

    def __init__(self, start_s: float = 0.0):
        self._now = float(start_s)

    def now(self) -> float:
        return self._now

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError("dt_s: a clock cannot go backwards; allowed: >= 0")
        self._now += dt_s

    def sleep_until(self, deadline_s: float) -> float:
        if deadline_s > self._now:
            self._now = deadline_s
            return 0.0
        return self._now - deadline_s
