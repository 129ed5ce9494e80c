"""In real time the loop has a CPU to itself: every thread of the server, including those that
existed before the loop's CPU was known, runs on the other CPUs (in a child process, so that
pytest itself is not pinned). And the loop accounts for its wall time: spinning through its
periods, it ran, waited for its CPU, or lost the CPU to the hypervisor or to interrupts
(server.realtime.cpu_accounting), so that a benchmark can say where an overrun's time went."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SCRIPT = textwrap.dedent("""
    import asyncio, json, os, sys, threading
    from server.app.clinic import ClinicServer, ServerConfig

    def affinity(tid):
        return sorted(os.sched_getaffinity(tid))

    async def main():
        early = threading.Thread(target=threading.Event().wait, args=(30,), daemon=True)
        early.start()  # a thread started before the server knows the loop's CPU
        await asyncio.to_thread(lambda: None)  # and asyncio's executor worker
        async with ClinicServer(ServerConfig(realtime=True, data_dir=sys.argv[1],
                                             device_options={"patient": None})) as srv:
            await asyncio.sleep(0.5)
            info = srv.runner.info
            threads = {int(t): affinity(int(t)) for t in os.listdir("/proc/self/task")}
            loop_main = affinity(info["pid"])
        print(json.dumps({"cpu": info["setup"].get("cpu"), "threads": threads, "early": early.native_id,
                          "loop": loop_main, "stats": srv.runner.stats}))

    asyncio.run(main())
""")


@pytest.fixture(scope="module")
def realtime_server(tmp_path_factory) -> dict:
    """What a real-time server in a child process saw of its threads, and its loop's statistics."""
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path_factory.mktemp("rt"))], capture_output=True,
                         text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT), timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is a Linux facility")
def test_no_server_thread_shares_the_loops_cpu(realtime_server):
    r = realtime_server
    if (os.cpu_count() or 1) < 2:
        assert r["cpu"] is None  # one CPU: nothing to keep apart
        return
    cpu = r["cpu"]
    assert r["loop"] == [cpu]
    assert str(r["early"]) in r["threads"]
    shared = {tid: cpus for tid, cpus in r["threads"].items() if cpu in cpus}
    assert not shared, f"server threads allowed on the loop's CPU {cpu}: {shared}"


@pytest.mark.skipif(not os.path.exists("/proc/thread-self/schedstat"), reason="the kernel's schedstat is Linux's")
def test_the_loops_wall_time_is_accounted_for(realtime_server):
    r = realtime_server
    stats = r["stats"]
    assert stats["ticks"] >= 0.9 * stats["wall_s"] * 1000  # 1 kHz
    # an overrun is a period over 1.5 ms: each came more than 0.5 ms late
    assert stats["overrun_late_ms"] >= 0.5 * stats["overruns"]
    assert (stats["overrun_late_ms"] == 0.0) == (stats["overruns"] == 0)
    os_ = stats["os"]
    if r["cpu"] is None:  # one CPU: the loop sleeps between ticks, so its time does not add up
        return
    wall_ms = stats["wall_s"] * 1e3
    accounted = (os_["thread_run_ms"] + os_["thread_run_delay_ms"] + os_["cpu_steal_ms"] + os_["cpu_irq_ms"]
                 + os_["cpu_softirq_ms"])
    # /proc/stat counts in 10 ms ticks (three of its fields are summed); the two snapshots
    # bracket run_realtime within a few file reads
    assert abs(accounted - wall_ms) <= 35.0 + 0.02 * wall_ms, (wall_ms, os_)
    # it spins and shares no lock with the server: it never gave up its CPU
    assert os_["thread_voluntary_ctxt_switches"] == 0, os_
