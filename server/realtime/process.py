"""The hardware loop in a process of its own (DESIGN.md, "Real time": a busy server thread's GIL
breaks a 1 kHz thread), and its handle in the server.

The loop process opens the device itself (the mock runs inside it on wall time), asks for
SCHED_FIFO, 1 ns timer slack and the last CPU, and ticks ``LoopCore`` with absolute deadlines.
Commands arrive on a queue and are applied at tick boundaries; every 10 ticks it publishes the
tick rows, EMG blocks, events and (when something changed) the status on another queue. The
server writes a heartbeat into shared memory; the loop faults (safe state) when it is older than
0.5 s. When the process ends, for any reason, the device is left with zero torque and brakes on
(and on real hardware the drives' own watchdog does the same if the process dies outright).
"""

from __future__ import annotations

import array
import collections
import fcntl
import multiprocessing as mp
import os
import pickle
import termios
import time
import traceback

import numpy as np

from controller.errors import StartError
from controller.records import TickLayout
from server.realtime.loop import LoopConfig, LoopCore, Stop
from server.realtime.runners import realtime_setup, run_realtime


class _PipeOut:
    """``put`` on a one-way Pipe, pickled and written in the caller's thread (a Queue would
    start a feeder thread in the loop process, and its GIL switches cost milliseconds), and
    never blocking the loop: a message is written only when the pipe has room for all of it
    (Linux: capacity from F_GETPIPE_SZ, raised to 1 MiB, minus the unread bytes from FIONREAD);
    otherwise it waits in a backlog for a later tick. A server that stops reading therefore
    cannot stall the loop (the loop's server watchdog sees it instead). The backlog keeps
    ``BACKLOG_MESSAGES`` batches; beyond that the oldest are dropped and counted, which the
    recording shows as gaps in the sequence numbers."""

    BACKLOG_MESSAGES = 1000  # 10 s of 10-tick batches at 1 kHz

    def __init__(self, conn):
        self.conn = conn
        self.backlog = collections.deque()
        self.dropped = 0
        self.capacity = None
        self._unread = array.array("i", [0])
        try:
            fd = conn.fileno()
            try:
                fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
            except OSError:
                pass
            self.capacity = fcntl.fcntl(fd, getattr(fcntl, "F_GETPIPE_SZ", 1032))
        except (OSError, AttributeError, ValueError):
            self.capacity = None  # not Linux: plain blocking sends

    def _room(self) -> int:
        if self.capacity is None:
            return 1 << 62
        fcntl.ioctl(self.conn.fileno(), termios.FIONREAD, self._unread, True)
        return self.capacity - self._unread[0]

    def put(self, msg) -> None:
        self.backlog.append(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))
        while len(self.backlog) > self.BACKLOG_MESSAGES:
            self.backlog.popleft()
            self.dropped += 1
        self.flush()

    def flush(self, block: bool = False) -> None:
        while self.backlog:
            data = self.backlog[0]
            if not block and self._room() < len(data) + 16:  # + the length header
                return
            self.conn.send_bytes(data)
            self.backlog.popleft()


class _StopWhen:
    """The loop's ``should_stop``: the server asked (its shared byte), or the server is gone (a
    SIGKILL: no one will ask). Its heartbeat stopped, so the device is already in its safe state
    (the server watchdog, 0.5 s); the parent is looked at every ``PARENT_EVERY`` ticks (a syscall)."""

    PARENT_EVERY = 100

    def __init__(self, stop_flag):
        self.stop_flag, self.parent, self.n = stop_flag, os.getppid(), 0

    def __call__(self) -> bool:
        if self.stop_flag.value != 0:
            return True
        self.n += 1
        return self.n % self.PARENT_EVERY == 0 and os.getppid() != self.parent


def loop_main(spec: dict, cmd_conn, out_conn, heartbeat, stop_flag) -> None:
    """Entry point of the loop process."""
    import signal

    # Ctrl-C reaches the whole process group: the server decides when the loop stops (after
    # putting the device in its safe state), not the keyboard.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    out_q = _PipeOut(out_conn)
    device = None
    try:
        from controller import model
        from server.devices.clock import WallClock
        from server.devices import open_device

        import gc

        cpus = os.cpu_count() or 1
        setup = realtime_setup(cpu=cpus - 1 if cpus > 1 else None)
        # With a CPU of its own the loop spins through its whole period: waking from sleep costs
        # this machine ~150 us of compute per tick (cold caches), and SCHED_FIFO spinning is
        # throttled by the kernel's RT limit, so FIFO is dropped when spinning (docs/decisions.md).
        dedicated = cpus > 1
        if dedicated and setup.get("sched_fifo"):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            setup["sched_fifo"] = False
        clock = WallClock(spin_s=2.0 / spec.get("rate_hz", 1000.0) if dedicated else 200e-6)
        setup["spin"] = "full period" if dedicated else "last 200 us"
        options = dict(spec.get("options", {}))
        if spec["device"] in ("mock", "mock-bilateral"):
            # the patient simulation runs beside the loop, in its own process on another CPU
            device = open_device(spec["device"] + "-process", cpu=0 if cpus > 1 else None, **options)
        else:
            device = open_device(spec["device"], **options)
        from dataclasses import replace

        from server.realtime.safety import SafetyLimits

        # a device may deliver feedback less regularly than a CAN drive (the simulated patient on
        # a shared CPU): it says how many ticks without new data are still normal
        limits = replace(SafetyLimits(), stale_ticks=getattr(device, "max_feedback_gap_ticks", SafetyLimits.stale_ticks))
        config = LoopConfig(rate_hz=spec.get("rate_hz", 1000.0), limits=limits)
        from controller.gravity import models_for
        from server.devices.pair import DevicePair

        two = isinstance(device, DevicePair)
        if two:
            config = replace(config, affected_side=device.affected_side, shoulder_width_m=device.shoulder_width_m)
            core = LoopCore(device.arms, config, gravity=models_for(device.arms, spec.get("gravity_params")))
        else:
            a = getattr(device, "arm", None) or model.arm(device.side)
            core = LoopCore(a, config, gravity=models_for((a,), spec.get("gravity_params")))
        # every compiled kernel compiled (or loaded from the cache) before the first tick
        from controller import jit

        t_warm = time.perf_counter()
        warm = jit.warm_up(("server.realtime.safety",))
        setup["kernels_warm_s"] = round(time.perf_counter() - t_warm, 3)
        setup["kernels"] = warm
        patient = getattr(device, "patient", None)
        gc.collect()
        gc.freeze()  # what exists now is never scanned again
        gc.disable()  # no collector pauses inside ticks; the tick allocates no reference cycles
        out_q.put(("ready", {"setup": setup, "side": device.side, "pid": os.getpid(), "record": core.describe(),
                             "shoulder_width_m": device.shoulder_width_m if two else None,
                             "patient_truth": patient.ground_truth() if patient is not None else None}))
        last_status = [None]

        def poll():
            out = []
            while cmd_conn.poll():
                out.append(cmd_conn.recv())
            return out

        def publish(rows, emg, events):
            status = core.status()
            changed = status != last_status[0]
            last_status[0] = status
            out_q.put(("batch", rows.astype("<f8").tobytes(), emg, events, status if changed else None))

        from server.realtime import cpu_accounting

        os_before = cpu_accounting.snapshot(setup.get("cpu"))
        stats = run_realtime(core, device, clock, poll, publish, lambda: time.monotonic() - heartbeat.value,
                             _StopWhen(stop_flag))
        # where the time the loop did not get went (guest tasks, interrupts, the hypervisor)
        stats["os"] = cpu_accounting.delta(os_before, cpu_accounting.snapshot(setup.get("cpu")))
        device.close()
        out_q.put(("stopped", dict(stats, dropped_batches=out_q.dropped)))
        out_q.flush(block=True)
    except Exception as e:  # report, never hang: the server shows it and the device is closed
        if device is not None:  # the safe state first (a write to a server that is gone fails with EPIPE)
            try:
                from server.devices.pair import DevicePair

                two = isinstance(device, DevicePair)
                device.set_brakes(True)
                device.write([np.zeros(7)] * 2 if two else np.zeros(7))
                device.close()
            except Exception:
                pass
        try:
            out_q.put(("error", f"{type(e).__name__}: {e}", traceback.format_exc()))
            out_q.flush(block=True)
        except OSError:  # no server to tell
            pass


class ProcessRunner:
    """The server's handle on the loop process."""

    # The first start on a machine compiles the kernels of the loop and of the mock (about 45 s on
    # this 2-core VM; from numba's cache after that, under a second): wait for it, never trip on it.
    def __init__(self, spec: dict, start_timeout_s: float = 300.0):
        ctx = mp.get_context("spawn")
        cmd_recv, self.cmd_send = ctx.Pipe(duplex=False)
        self.out_recv, out_send = ctx.Pipe(duplex=False)
        self.heartbeat = ctx.Value("d", time.monotonic(), lock=False)
        # a plain byte, as the heartbeat: an Event's lock, taken by the server's set() while the
        # loop polls it, would make the loop wait on the server (a futex sleep inside a tick)
        self.stop_flag = ctx.Value("b", 0, lock=False)
        self.proc = ctx.Process(target=loop_main, args=(spec, cmd_recv, out_send, self.heartbeat, self.stop_flag),
                                name="exo-loop", daemon=False)
        self.proc.start()
        self.info: dict = {}
        self.error: str | None = None
        self.stats: dict | None = None
        self.layout = None  # the loop's record layout, from its "ready" message
        deadline = time.monotonic() + start_timeout_s
        while True:
            self.beat()
            if not self.out_recv.poll(0.2):
                if not self.proc.is_alive() or time.monotonic() > deadline:
                    raise StartError("the hardware loop process did not start" + (
                        f" (it exited with code {self.proc.exitcode})" if not self.proc.is_alive() else
                        f" within {start_timeout_s:.0f} s"))
                continue
            msg = self.out_recv.recv()
            if msg[0] == "ready":
                self.info = msg[1]
                rec = self.info["record"]
                self.layout = TickLayout(rec["layout"], tuple(rec["arms"]))
                break
            if msg[0] == "error":
                raise StartError(f"the hardware loop failed to start: {msg[1]}")

    def beat(self) -> None:
        self.heartbeat.value = time.monotonic()

    def send(self, cmd) -> None:
        self.cmd_send.send(cmd)

    def poll(self) -> list:
        """Batches published since the last poll: (rows (n, size), emg, events, status or None)."""
        out = []
        while True:
            try:
                if not self.out_recv.poll():
                    return out
                msg = self.out_recv.recv()
            except (EOFError, OSError):
                return out
            if msg[0] == "batch":
                rows = np.frombuffer(msg[1], "<f8").reshape(-1, self.layout.size)
                out.append((rows, msg[2], msg[3], msg[4]))
            elif msg[0] == "error":
                self.error = msg[1]
            elif msg[0] == "stopped":
                self.stats = msg[1]

    @property
    def alive(self) -> bool:
        return self.proc.is_alive()

    def kill(self) -> None:
        """End a hung loop process at once (SIGKILL: it may be stopped or stuck in a call)."""
        self.proc.kill()
        self.proc.join(0.5)

    def stop(self, timeout_s: float = 5.0) -> list:
        try:
            self.send(Stop())
        except (BrokenPipeError, OSError):
            pass
        self.stop_flag.value = 1
        batches = []
        deadline = time.monotonic() + timeout_s
        while self.proc.is_alive() and time.monotonic() < deadline:
            batches += self.poll()
            time.sleep(0.01)
        batches += self.poll()
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join(1.0)
        return batches
