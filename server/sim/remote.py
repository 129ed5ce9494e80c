"""The mock device in a process of its own, reached through shared memory.

In real time the hardware loop must not carry the patient simulation (about 0.3-0.6 ms of
physics per ms on this machine) on its own CPU: like the real device, the mock then runs beside
the loop, free-running on wall time in its own process, and the loop reads its latest sample and
writes torques through shared memory, as it would through a CAN driver.

Shared memory holds, each under a seqlock (a counter that is odd while being written):
- the latest sample (seq, time, motor angles and velocities, wrenches, enable, brakes, drive
  status), written by the mock process;
- the command (motor torques, brakes), written by the loop;
- an EMG ring buffer (samples x channels, float32) with a running write count.
Device extras (``perform``, ``inject``) go to the mock process over a pipe.

A reader never waits on a writer: the writer may be preempted (or die) half-way through, so a
read that finds no consistent copy within ``READ_SPIN_S`` returns the last consistent one; the
loop then sees a repeated ``seq`` and its stale-feedback check takes over.

The mock's drives watch their command stream as CiA 402 drives watch their RPDOs (deadline
monitoring, reaction on communication loss): once commands have started to flow, no new
command for ``COMMAND_TIMEOUT_S`` of wall time (the loop hung or died) puts the device in its
safe state, zero torque and brakes on, and latches a fault on every drive, which the loop's
reset clears. If the loop's process is gone the mock publishes that state and exits.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time
from multiprocessing import shared_memory

import numpy as np

from controller import model
from controller.errors import StartError
from server.devices.base import Sample

log = logging.getLogger(__name__)
N_SAMPLE = 2 + 7 + 7 + 24 + 2 + 7  # seq, t, angles, velocities, wrenches, enable, brakes, status
N_COMMAND = 7 + 1
READ_SPIN_S = 50e-6  # longest a reader tries for a consistent copy (a write takes ~1 us)
COMMAND_TIMEOUT_S = 0.05  # 50 periods: far beyond the loop's longest measured hole (12 ms)
EMG_CAPACITY = 8192
EMG_CHANNELS = 7


class _Block:
    """A float64 array in shared memory, guarded by a seqlock counter at index 0."""

    def __init__(self, shm: shared_memory.SharedMemory, offset: int, size: int):
        self.arr = np.ndarray((size + 1,), dtype=np.float64, buffer=shm.buf, offset=offset)
        self.last = np.zeros(size)  # the last consistent copy read
        self.count = 0.0  # its seqlock counter: a new value means a new write

    def write(self, values: np.ndarray) -> None:
        self.arr[0] += 1.0  # odd: writing
        self.arr[1:] = values
        self.arr[0] += 1.0  # even: consistent

    def read(self) -> np.ndarray:
        """A consistent copy, or the last one if the writer is mid-write for ``READ_SPIN_S``."""
        give_up = None
        while True:
            c1 = self.arr[0]
            data = self.arr[1:].copy()
            if c1 == self.arr[0] and int(c1) % 2 == 0:
                self.last, self.count = data, c1
                return data
            now = time.perf_counter()
            if give_up is None:
                give_up = now + READ_SPIN_S
            elif now > give_up:
                return self.last.copy()


def _layout():
    sample = 0
    command = sample + 8 * (N_SAMPLE + 1)
    emg_count = command + 8 * (N_COMMAND + 1)
    emg = emg_count + 8
    total = emg + 4 * EMG_CAPACITY * EMG_CHANNELS
    return sample, command, emg_count, emg, total


def mock_process_main(shm_name: str, options: dict, calls, ready, stop, cpu) -> None:
    """The mock's process: integrate to wall time, publish samples, apply commands."""
    import signal

    from server.devices.clock import WallClock

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # stopped by its owner, not by Ctrl-C
    from server.sim import MockDevice

    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass
    shm = shared_memory.SharedMemory(name=shm_name)
    s_off, c_off, n_off, e_off, _ = _layout()
    sample_block, command_block = _Block(shm, s_off, N_SAMPLE), _Block(shm, c_off, N_COMMAND)
    emg_count = np.ndarray((1,), dtype=np.int64, buffer=shm.buf, offset=n_off)
    emg_ring = np.ndarray((EMG_CAPACITY, EMG_CHANNELS), dtype=np.float32, buffer=shm.buf, offset=e_off)
    import gc

    from server.sim.mock import DT_S

    from controller import jit

    jit.warm_up(("server.sim.mock",))  # compiled (or loaded) before the first sample
    clock = WallClock()
    dev = MockDevice(clock=clock, **options)
    ready.send({"side": dev.side, "truth": dev.patient.ground_truth() if dev.patient else None})
    gc.collect()
    gc.freeze()
    gc.disable()

    def publish(s):
        if len(s.emg_v):
            k = len(s.emg_v)
            start = int(emg_count[0])
            idx = (start + np.arange(k)) % EMG_CAPACITY
            emg_ring[idx] = s.emg_v[:, :EMG_CHANNELS]
            emg_count[0] = start + k
        sample_block.write(np.concatenate([[s.seq, s.t_s], s.angle_motor_rad, s.velocity_motor_radps,
                                           s.wrenches_in_sensor.ravel(), [float(s.enable), float(s.brakes_engaged)],
                                           s.drive_status.astype(float)]))

    publish(dev._sample())
    owner = os.getppid()
    command_block.read()
    seen, fresh_at = command_block.count, clock.now()
    watching = False  # armed by the first command after the initial one
    while not stop.is_set():
        try:
            if os.getppid() != owner:
                raise EOFError
            while calls.poll():
                method, args = calls.recv()
                try:
                    getattr(dev, method)(*args)
                    calls.send(("ok", method))
                except Exception as e:  # reported to the loop as a refused call
                    calls.send(("error", f"{type(e).__name__}: {e}"))
        except (EOFError, OSError):  # the loop's process is gone: safe state, published, and out
            dev.command_lost()
            publish(dev._sample())
            dev.close()
            shm.close()
            shm.unlink()  # the owner cannot any more; a reader still mapped keeps its copy
            return
        if dev.t + DT_S > clock.now():
            time.sleep(0.0002)
            continue
        cmd = command_block.read()
        if command_block.count != seen:
            seen, fresh_at, watching = command_block.count, clock.now(), True
        if watching and clock.now() - fresh_at > COMMAND_TIMEOUT_S and not dev.commands_lost:
            dev.command_lost()  # the drives' own reaction; commands that come back are refused until reset
        dev.write(cmd[:7])
        dev.set_brakes(bool(cmd[7]))
        dev._step()  # one millisecond, published at once: a sample every ms even while catching up
        publish(dev._sample())
    dev.close()
    shm.close()


class RemoteMockDevice:
    """``Device`` protocol over shared memory to a ``MockDevice`` in its own process.

    Its samples come every millisecond on average but not on every tick: the simulation shares
    a CPU with the server and catches up after a slow step. ``max_feedback_gap_ticks`` tells the
    safety supervisor how long a gap is still normal (a CAN drive's is 3 ticks)."""

    max_feedback_gap_ticks = 25

    def __init__(self, cpu: int | None = None, **options):
        options.pop("clock", None)  # the mock process keeps its own wall clock
        s_off, c_off, n_off, e_off, total = _layout()
        self.shm = shared_memory.SharedMemory(create=True, size=total)
        np.ndarray((total,), dtype=np.uint8, buffer=self.shm.buf)[:] = 0
        self.sample_block, self.command_block = _Block(self.shm, s_off, N_SAMPLE), _Block(self.shm, c_off, N_COMMAND)
        self.emg_count = np.ndarray((1,), dtype=np.int64, buffer=self.shm.buf, offset=n_off)
        self.emg_ring = np.ndarray((EMG_CAPACITY, EMG_CHANNELS), dtype=np.float32, buffer=self.shm.buf, offset=e_off)
        self.command_block.write(np.concatenate([np.zeros(7), [1.0]]))
        ctx = mp.get_context("spawn")
        self.calls, child_calls = ctx.Pipe()
        ready_recv, ready_send = ctx.Pipe(duplex=False)
        self.stop_event = ctx.Event()
        self.proc = ctx.Process(target=mock_process_main, name="exo-mock",
                                args=(self.shm.name, options, child_calls, ready_send, self.stop_event, cpu), daemon=True)
        self.proc.start()
        if not ready_recv.poll(300):  # a first start compiles the mock's kernels (~30 s here)
            raise StartError("the mock device process did not start within 300 s" + (
                f" (it exited with code {self.proc.exitcode})" if not self.proc.is_alive() else ""))
        info = ready_recv.recv()
        self.side = info["side"]
        self.arm = model.arm(self.side)
        self.patient_truth = info["truth"]
        self.emg_read = 0
        self.brakes = True
        self.torque = np.zeros(7)
        while self.sample_block.read()[0] < 1:  # first sample
            time.sleep(0.001)

    @property
    def patient(self):
        return _Truth(self.patient_truth) if self.patient_truth else None

    def read(self) -> Sample:
        d = self.sample_block.read()
        n = int(self.emg_count[0])
        k = min(n - self.emg_read, EMG_CAPACITY)
        idx = (self.emg_read + np.arange(k)) % EMG_CAPACITY
        emg = self.emg_ring[idx].astype(float)
        self.emg_read = n
        return Sample(t_s=float(d[1]), seq=int(d[0]), angle_motor_rad=d[2:9], velocity_motor_radps=d[9:16],
                      wrenches_in_sensor=d[16:40].reshape(4, 6), emg_v=emg, emg_rate_hz=2000.0,
                      enable=bool(d[40]), brakes_engaged=bool(d[41]), drive_status=d[42:49].astype(np.uint16))

    def write(self, torque_motor_nm) -> None:
        self.torque = np.asarray(torque_motor_nm, dtype=float)
        self.command_block.write(np.concatenate([self.torque, [float(self.brakes)]]))

    def set_brakes(self, engaged: bool) -> None:
        self.brakes = bool(engaged)
        self.command_block.write(np.concatenate([self.torque, [float(self.brakes)]]))

    def reset(self) -> None:
        """The loop's reset: clears the drives' latch on lost commands (not injected faults)."""
        self._send("reset", ())

    def _send(self, method: str, args) -> None:
        # the mock answers every call; drain the answers, or after some thousand calls the pipe
        # fills and the mock process blocks in its send; a refused call is logged
        while self.calls.poll():
            answer = self.calls.recv()
            if answer[0] == "error":
                log.warning("the mock device refused a call: %s", answer[1])
        self.calls.send((method, args))

    def close(self) -> None:
        self.set_brakes(True)
        self.write(np.zeros(7))
        self.stop_event.set()
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.terminate()
        self.shm.close()
        self.shm.unlink()

    def __getattr__(self, method):
        """Device extras (``perform``, ``inject``...) are forwarded to the mock process."""
        if method.startswith("_") or method in ("shm", "calls", "proc"):
            raise AttributeError(method)

        def call(*args):
            self._send(method, args)
            return None

        return call


class _Truth:
    def __init__(self, truth):
        self.truth = truth

    def ground_truth(self):
        return self.truth
