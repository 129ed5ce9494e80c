"""Keep the benchmark's own processes off the loop's CPU (``--isolate-loop-cpu``).

The loop process pins itself to the last CPU; the server moves its own threads off it and the
mock pins itself to CPU 0. What a benchmark adds (a browser, a burner, threads started late)
is moved here: every thread of this process and of its descendants that may run on the loop's
CPU and on others is restricted to the others, re-checked every 0.2 s while the benchmark runs.
The loop's own threads (allowed on its CPU alone) stay. Nothing outside the benchmark's process
tree is touched: a dedicated CPU for the loop is the clinic computer's boot configuration
(``isolcpus``, ``irqaffinity``; docs/server.md), not something a program takes from others.
"""

from __future__ import annotations

import os
import threading


def _descendants(pid: int) -> set[int]:
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for tid in tasks:
            try:
                with open(f"/proc/{p}/task/{tid}/children") as f:
                    kids = [int(c) for c in f.read().split()]
            except OSError:
                continue
            for k in kids:
                if k not in out:
                    out.add(k)
                    todo.append(k)
    return out


class OwnThreadsOffLoopCpu:
    """A context manager: while it is open, this process tree's movable threads stay off the
    loop's CPU (the last). ``moved``: {process name} of what was moved at least once."""

    def __init__(self, period_s: float = 0.2):
        cpus = os.cpu_count() or 1
        if cpus < 2:
            raise SystemExit("--isolate-loop-cpu needs 2 or more CPUs")
        self.cpu = cpus - 1
        self.others = set(range(cpus)) - {self.cpu}
        self.period_s = period_s
        self.moved: set[str] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="isolate-loop-cpu", daemon=True)
        self._before = os.sched_getaffinity(0)

    def __enter__(self):
        self.apply()
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        for tid in os.listdir("/proc/self/task"):  # our own process: back as it was
            try:
                os.sched_setaffinity(int(tid), self._before)
            except OSError:
                pass

    def _watch(self) -> None:
        while not self._stop.wait(self.period_s):
            self.apply()

    def apply(self) -> None:
        for pid in {os.getpid()} | _descendants(os.getpid()):
            try:
                tids = os.listdir(f"/proc/{pid}/task")
                with open(f"/proc/{pid}/comm") as f:
                    name = f.read().strip()
            except OSError:
                continue
            for tid in tids:
                try:
                    allowed = os.sched_getaffinity(int(tid))
                    if self.cpu in allowed and allowed - {self.cpu}:
                        os.sched_setaffinity(int(tid), allowed - {self.cpu})
                        self.moved.add(name)
                except OSError:
                    continue  # ended meanwhile
