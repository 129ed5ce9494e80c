"""The mock device in a process of its own, reached through shared memory.

In real time the hardware loop must not carry the patient simulation (about 0.3-0.6 ms of
physics per ms on this machine) on its own CPU: like the real device, the mock then runs beside
the loop, free-running on wall time in its own process, and the loop reads its latest sample and
writes torques through shared memory, as it would through a CAN driver.

The two-arm mock (``server.sim.bilateral``) runs the same way (``RemoteBilateralMock``): one
process, both arms stepped together, each arm's blocks below in turn in one region.

Shared memory holds, per arm, each under a seqlock (a counter that is odd while being written):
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

import importlib
import logging
import multiprocessing as mp
import os
import time
from multiprocessing import shared_memory

import numpy as np

from controller import model
from controller.errors import StartError
from server.devices.base import Sample
from server.devices.pair import SIDES, DevicePair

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


def _layout(arms: int = 1, arm: int = 0):
    """Byte offsets of one arm's blocks: its sample, its command, its EMG count and ring, and the
    size of the whole region (``arms`` arms, one after the other)."""
    stride = 8 * (N_SAMPLE + 1) + 8 * (N_COMMAND + 1) + 8 + 4 * EMG_CAPACITY * EMG_CHANNELS
    sample = arm * stride
    command = sample + 8 * (N_SAMPLE + 1)
    emg_count = command + 8 * (N_COMMAND + 1)
    emg = emg_count + 8
    return sample, command, emg_count, emg, arms * stride


class _ArmShm:
    """One arm's blocks in the shared region."""

    def __init__(self, shm: shared_memory.SharedMemory, arms: int, arm: int):
        s_off, c_off, n_off, e_off, _ = _layout(arms, arm)
        self.sample, self.command = _Block(shm, s_off, N_SAMPLE), _Block(shm, c_off, N_COMMAND)
        self.emg_count = np.ndarray((1,), dtype=np.int64, buffer=shm.buf, offset=n_off)
        self.emg_ring = np.ndarray((EMG_CAPACITY, EMG_CHANNELS), dtype=np.float32, buffer=shm.buf, offset=e_off)

    def publish(self, s: Sample) -> None:
        if len(s.emg_v):
            k = len(s.emg_v)
            start = int(self.emg_count[0])
            idx = (start + np.arange(k)) % EMG_CAPACITY
            self.emg_ring[idx] = s.emg_v[:, :EMG_CHANNELS]
            self.emg_count[0] = start + k
        self.sample.write(np.concatenate([[s.seq, s.t_s], s.angle_motor_rad, s.velocity_motor_radps,
                                          s.wrenches_in_sensor.ravel(), [float(s.enable), float(s.brakes_engaged)],
                                          s.drive_status.astype(float)]))


def _open_mock(options: dict, clock):
    """The simulated device of the process: one arm (``MockDevice``) or both (``bilateral``:
    ``server.sim.bilateral.BilateralMock``); returns it, its arms' devices and what the owner
    is told about it."""
    options = dict(options)
    if options.pop("bilateral", False):
        from server.devices.pair import SIDES
        from server.sim.bilateral import BilateralMock

        dev = BilateralMock(clock=clock, **options)
        info = {"sides": list(SIDES), "affected_side": dev.affected_side, "shoulder_width_m": dev.shoulder_width_m,
                "truth": dev.affected.patient.ground_truth()}
        return dev, [dev.devices[s] for s in SIDES], info
    from server.sim import MockDevice

    dev = MockDevice(clock=clock, **options)
    return dev, [dev], {"side": dev.side, "truth": dev.patient.ground_truth() if dev.patient else None}


def mock_process_main(shm_name: str, options: dict, calls, ready, stop, cpu, arms: int = 1) -> None:
    """The mock's process: integrate to wall time, publish samples, apply commands (per arm)."""
    import signal

    from server.devices.clock import WallClock

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # stopped by its owner, not by Ctrl-C
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass
    shm = shared_memory.SharedMemory(name=shm_name)
    blocks = [_ArmShm(shm, arms, i) for i in range(arms)]
    import gc

    from server.sim.mock import DT_S

    from controller import jit

    jit.warm_up(("server.sim.mock",))  # compiled (or loaded) before the first sample
    clock = WallClock()
    top, devs, info = _open_mock(options, clock)
    ready.send(info)
    gc.collect()
    gc.freeze()
    gc.disable()
    sync = getattr(top, "sync_enable", None)  # the two-arm mock's passive hand (bilateral.py)

    for b, d in zip(blocks, devs):
        b.publish(d._sample())
    owner = os.getppid()
    seen, watching = [], False  # armed by the first command after the initial one
    for b in blocks:
        b.command.read()
        seen.append(b.command.count)
    fresh_at = [clock.now()] * arms
    while not stop.is_set():
        try:
            if os.getppid() != owner:
                raise EOFError
            while calls.poll():
                method, args = calls.recv()
                try:
                    getattr(top, method)(*args)
                    calls.send(("ok", method))
                except Exception as e:  # reported to the loop as a refused call
                    calls.send(("error", f"{type(e).__name__}: {e}"))
        except (EOFError, OSError):  # the loop's process is gone: safe state, published, and out
            for b, d in zip(blocks, devs):
                d.command_lost()
                b.publish(d._sample())
                d.close()
            shm.close()
            shm.unlink()  # the owner cannot any more; a reader still mapped keeps its copy
            return
        if devs[0].t + DT_S > clock.now():
            time.sleep(0.0002)
            continue
        if sync is not None:
            sync()
        for i, (b, d) in enumerate(zip(blocks, devs)):
            cmd = b.command.read()
            if b.command.count != seen[i]:
                seen[i], fresh_at[i], watching = b.command.count, clock.now(), True
            if watching and clock.now() - fresh_at[i] > COMMAND_TIMEOUT_S and not d.commands_lost:
                d.command_lost()  # the drives' own reaction; commands that come back are refused until reset
            d.write(cmd[:7])
            d.set_brakes(bool(cmd[7]))
        for b, d in zip(blocks, devs):
            d._step()  # one millisecond, published at once: a sample every ms even while catching up
            b.publish(d._sample())
    for d in devs:
        d.close()
    shm.close()


class _MockProcess:
    """The mock's process and the shared region it publishes in, for ``arms`` arms."""

    def __init__(self, options: dict, cpu: int | None, arms: int):
        options.pop("clock", None)  # the mock process keeps its own wall clock
        total = _layout(arms)[-1]
        self.shm = shared_memory.SharedMemory(create=True, size=total)
        np.ndarray((total,), dtype=np.uint8, buffer=self.shm.buf)[:] = 0
        self.blocks = [_ArmShm(self.shm, arms, i) for i in range(arms)]
        for b in self.blocks:
            b.command.write(np.concatenate([np.zeros(7), [1.0]]))
        ctx = mp.get_context("spawn")
        self.calls, child_calls = ctx.Pipe()
        ready_recv, ready_send = ctx.Pipe(duplex=False)
        self.stop_event = ctx.Event()
        self.proc = ctx.Process(target=mock_process_main, name="exo-mock",
                                args=(self.shm.name, options, child_calls, ready_send, self.stop_event, cpu, arms),
                                daemon=True)
        self.proc.start()
        if not ready_recv.poll(300):  # a first start compiles the mock's kernels (~30 s here)
            raise StartError("the mock device process did not start within 300 s" + (
                f" (it exited with code {self.proc.exitcode})" if not self.proc.is_alive() else ""))
        self.info = ready_recv.recv()
        for b in self.blocks:
            while b.sample.read()[0] < 1:  # first sample
                time.sleep(0.001)

    def send(self, method: str, args) -> None:
        # the mock answers every call; drain the answers, or after some thousand calls the pipe
        # fills and the mock process blocks in its send; a refused call is logged
        while self.calls.poll():
            answer = self.calls.recv()
            if answer[0] == "error":
                log.warning("the mock device refused a call: %s", answer[1])
        self.calls.send((method, args))

    def close(self) -> None:
        self.stop_event.set()
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.terminate()
        self.shm.close()
        self.shm.unlink()


class _RemoteArm:
    """One arm's ``Device`` protocol over its blocks in the shared region."""

    max_feedback_gap_ticks = 25

    def __init__(self, block: _ArmShm, side: str):
        self.block = block
        self.side = side
        self.arm = model.arm(side)
        self.emg_read = 0
        self.brakes = True
        self.torque = np.zeros(7)

    def read(self) -> Sample:
        b = self.block
        d = b.sample.read()
        n = int(b.emg_count[0])
        k = min(n - self.emg_read, EMG_CAPACITY)
        idx = (self.emg_read + np.arange(k)) % EMG_CAPACITY
        emg = b.emg_ring[idx].astype(float)
        self.emg_read = n
        return Sample(t_s=float(d[1]), seq=int(d[0]), angle_motor_rad=d[2:9], velocity_motor_radps=d[9:16],
                      wrenches_in_sensor=d[16:40].reshape(4, 6), emg_v=emg, emg_rate_hz=2000.0,
                      enable=bool(d[40]), brakes_engaged=bool(d[41]), drive_status=d[42:49].astype(np.uint16))

    def write(self, torque_motor_nm) -> None:
        self.torque = np.asarray(torque_motor_nm, dtype=float)
        self.block.command.write(np.concatenate([self.torque, [float(self.brakes)]]))

    def set_brakes(self, engaged: bool) -> None:
        self.brakes = bool(engaged)
        self.block.command.write(np.concatenate([self.torque, [float(self.brakes)]]))


def _forward(process: _MockProcess, method: str, simulated: type):
    """A device extra (``perform``, ``inject``...: a method of the ``simulated`` class) forwarded
    to the mock process. Any other name is missing here, as on the device itself."""
    if method.startswith("_") or not callable(getattr(simulated, method, None)):
        raise AttributeError(method)

    def call(*args):
        process.send(method, args)
        return None

    return call


class _RemoteExtras:
    """What the remote mocks share: the patient's truth, the reset, the device extras forwarded
    (the methods of ``simulated``, the class the mock's process runs: module and name)."""

    simulated = ("server.sim.mock", "MockDevice")

    @property
    def patient(self):
        return _Truth(self.patient_truth) if self.patient_truth else None

    def reset(self) -> None:
        """The loop's reset: clears the drives' latch on lost commands (not injected faults)."""
        self.process.send("reset", ())

    def __getattr__(self, method):
        process = self.__dict__.get("process")
        if process is None:
            raise AttributeError(method)
        module, name = self.simulated
        return _forward(process, method, getattr(importlib.import_module(module), name))


class RemoteMockDevice(_RemoteExtras, _RemoteArm):
    """``Device`` protocol over shared memory to a ``MockDevice`` in its own process.

    Its samples come every millisecond on average but not on every tick: the simulation shares
    a CPU with the server and catches up after a slow step. ``max_feedback_gap_ticks`` tells the
    safety supervisor how long a gap is still normal (a CAN drive's is 3 ticks)."""

    def __init__(self, cpu: int | None = None, **options):
        self.process = _MockProcess(dict(options), cpu, 1)
        super().__init__(self.process.blocks[0], self.process.info["side"])
        self.patient_truth = self.process.info["truth"]

    def close(self) -> None:
        self.set_brakes(True)
        self.write(np.zeros(7))
        self.process.close()


class RemoteBilateralMock(_RemoteExtras, DevicePair):
    """Both arms of the two-arm mock (``server.sim.bilateral``) in a process of their own, as
    ``RemoteMockDevice`` is for one: each arm's sample and command in its own seqlock blocks, the
    drives' command watchdog per arm, one patient. ``patient`` and the mock's options as
    ``BilateralMock`` takes them."""

    max_feedback_gap_ticks = 25
    simulated = ("server.sim.bilateral", "BilateralMock")

    def __init__(self, cpu: int | None = None, **options):
        self.process = _MockProcess(dict(options, bilateral=True), cpu, len(SIDES))
        info = self.process.info
        super().__init__({s: _RemoteArm(b, s) for s, b in zip(SIDES, self.process.blocks)},
                         info["affected_side"], info["shoulder_width_m"])
        self.patient_truth = info["truth"]

    def close(self) -> None:
        self.set_brakes(True)
        self.write([np.zeros(7)] * 2)
        self.process.close()
        self.closed = True


class _Truth:
    def __init__(self, truth):
        self.truth = truth

    def ground_truth(self):
        return self.truth
