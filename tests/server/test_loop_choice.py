"""Which loop `serve` runs (server/app/loop_choice.py): the demo on a machine too small for the
real-time loop runs on simulated time and says why; --realtime and --sim-speed force either; the
real device never falls back, it refuses to start with the reason (exit 1, no traceback)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from server.app import loop_choice as LC

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_the_first_choice_by_cores_and_flags():
    c = LC.first_choice(mock=True, realtime_forced=False, sim_speed=None, cpus=2)
    assert not c.realtime and c.sim_speed == 1.0 and "2 CPUs" in c.reason and "--realtime" in c.reason
    assert LC.first_choice(True, False, None, cpus=4) is None  # a warm-up decides
    assert LC.first_choice(True, True, None, cpus=2).realtime
    c = LC.first_choice(True, False, 0.0, cpus=8)
    assert not c.realtime and c.sim_speed == 0.0 and "--sim-speed" in c.reason
    assert LC.first_choice(False, False, None, cpus=2) is None  # the device: a warm-up decides
    with pytest.raises(LC.CannotHoldRate, match="1 CPU"):
        LC.first_choice(False, False, None, cpus=1)


def test_the_warmup_verdict():
    assert LC.judge_warmup(3000, 0, 3.0, 1000.0) is None
    assert LC.judge_warmup(3000, 3, 3.0, 1000.0) is None  # 0.1 %: at the limit
    assert "missed 4 of 3,000 periods" in LC.judge_warmup(3000, 4, 3.0, 1000.0)
    assert "800 ticks/s in a 3 s warm-up instead of 1,000" in LC.judge_warmup(2400, 0, 3.0, 1000.0)


def _serve(args, tmp_path, cpus=None, wait_for="(Ctrl-C to stop)", timeout_s=240):
    env = dict(os.environ, PYTHONPATH=ROOT)
    log = tmp_path / "serve.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "server.app.cli", "--data", str(tmp_path), "serve", *args],
                                stdout=out, stderr=subprocess.STDOUT, cwd=ROOT, env=env,
                                preexec_fn=(lambda: os.sched_setaffinity(0, cpus)) if cpus else None)
        deadline = time.monotonic() + timeout_s
        try:
            while wait_for not in log.read_text() and proc.poll() is None:
                assert time.monotonic() < deadline, log.read_text()
                time.sleep(0.2)
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=60)
    return proc.returncode, log.read_text()


@pytest.mark.skipif(len(os.sched_getaffinity(0)) >= LC.MOCK_REALTIME_MIN_CPUS, reason="a machine with 3 or more CPUs")
def test_the_demo_on_this_small_machine_chooses_simulated_time_and_says_why(tmp_path):
    code, log = _serve(["--mock", "--no-ui"], tmp_path)
    assert code == 0, log
    assert "loop: simulated time paced to x1 of the wall clock: this machine gives the server" in log
    assert "Force it with --realtime" in log


def test_the_real_device_refuses_a_machine_too_small_for_its_loop(tmp_path):
    """One CPU for the server (``taskset`` or a container): the CAN device is not started."""
    code, log = _serve(["--no-ui"], tmp_path, cpus={0}, timeout_s=60)
    assert code == 1, log
    assert "error: this machine gives the server 1 CPU; the device's loop needs one to itself" in log
    assert "Traceback" not in log
