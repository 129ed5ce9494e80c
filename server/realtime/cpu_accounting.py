"""Where a real-time thread's missing time went, from the kernel's own counters (Linux).

The loop spins through its whole period on a CPU of its own, so wall time it did not get went
to one of: another task of the guest (the thread's involuntary context switches and its
``run_delay``), interrupts on its CPU (``irq``, ``softirq`` of /proc/stat), or the hypervisor,
which ran something else on the physical core (``steal``: time the guest's CPU was ready but not
running). ``snapshot`` reads them once (a few file reads: call it before and after a run, never
inside a tick) and ``delta`` gives what a run added, in milliseconds and counts.
"""

from __future__ import annotations

import os

_STAT_FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


def snapshot(cpu: int | None) -> dict:
    """Cumulative counters now: the calling thread's, and of ``cpu`` (None: the whole machine)."""
    out: dict = {}
    try:
        tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
        name = "cpu" if cpu is None else f"cpu{cpu}"
        with open("/proc/stat") as f:
            for line in f:
                parts = line.split()
                if parts and parts[0] == name:
                    for key, value in zip(_STAT_FIELDS, parts[1:]):
                        out[f"cpu_{key}_ms"] = int(value) * tick_s * 1e3
                    break
        with open("/proc/thread-self/schedstat") as f:
            run_ns, delay_ns, _ = (int(x) for x in f.read().split())
        out["thread_run_ms"], out["thread_run_delay_ms"] = run_ns * 1e-6, delay_ns * 1e-6
        with open("/proc/thread-self/status") as f:
            for line in f:
                if line.startswith(("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")):
                    key, value = line.split(":")
                    out["thread_" + key] = int(value)
    except (OSError, ValueError, AttributeError):
        pass  # not Linux, or /proc not mounted: report what was read
    return out


def delta(before: dict, after: dict) -> dict:
    """What happened between two snapshots (keys present in both)."""
    return {k: round(after[k] - before[k], 3) for k in before if k in after}
