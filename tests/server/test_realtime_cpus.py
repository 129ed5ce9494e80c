"""In real time the loop has a CPU to itself: every thread of the server, including those that
existed before the loop's CPU was known, runs on the other CPUs (in a child process, so that
pytest itself is not pinned)."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SCRIPT = textwrap.dedent("""
    import asyncio, json, os, sys, threading
    from server.app import ClinicServer, ServerConfig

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
                          "loop": loop_main}))

    asyncio.run(main())
""")


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is a Linux facility")
def test_no_server_thread_shares_the_loops_cpu(tmp_path):
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True, text=True, cwd=ROOT,
                         env=dict(os.environ, PYTHONPATH=ROOT), timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if (os.cpu_count() or 1) < 2:
        assert r["cpu"] is None  # one CPU: nothing to keep apart
        return
    cpu = r["cpu"]
    assert r["loop"] == [cpu]
    assert str(r["early"]) in r["threads"]
    shared = {tid: cpus for tid, cpus in r["threads"].items() if cpu in cpus}
    assert not shared, f"server threads allowed on the loop's CPU {cpu}: {shared}"
