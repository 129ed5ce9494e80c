"""The server process's threads kept off the loop's CPU (docs/server.md, "The loop's CPU"): only this
process's own threads are moved, never another program's."""

from __future__ import annotations

import os


def keep_off_cpu(cpu) -> set | None:
    """Leave the loop's CPU to the loop: every thread of the server runs on the others.

    Linux keeps an affinity per thread and ``sched_setaffinity(0, ...)`` sets the caller's only:
    the threads that already exist (asyncio's executor worker, which writes the recording, is
    started before the loop's CPU is known) are moved one by one; threads started later inherit
    the main thread's. Returns the process's CPUs before, for ``restore_cpus``."""
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        return None
    before = os.sched_getaffinity(0)
    others = set(range(os.cpu_count() or 1)) - {cpu}
    if not others:
        return None
    set_every_thread(others)
    return before


def restore_cpus(before: set | None) -> None:
    """After the loop: the process's threads may use the CPUs they had before (a server embedded
    in a longer-lived process, a test run or a notebook, must not leave it on one CPU)."""
    if before:
        set_every_thread(before)


def set_every_thread(cpus: set) -> None:
    try:
        threads = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]
    for tid in threads:
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:  # a thread that ended meanwhile, or an OS that refuses
            pass


__all__ = ["keep_off_cpu", "restore_cpus"]
