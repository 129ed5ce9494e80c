"""The two ways to tick a ``server.realtime.loop.LoopCore`` against a device:

- ``SimRunner`` ticks it in-process on a ``SimClock``: tests and headless protocols, as fast as
  the computation goes.
- ``run_realtime`` (used by ``server.realtime.process``) ticks it on wall time with absolute
  deadlines, in its own process (``realtime_setup``: its scheduling).

Both hand the loop's commands over with ``apply_command`` (device extras go to the device).
"""

from __future__ import annotations

import time

import numpy as np

from controller.errors import ExoError
from server.realtime.commands import DeviceCall, Reset
from server.realtime.loop import LoopCore


def apply_command(core: "LoopCore", device, cmd) -> None:
    if isinstance(cmd, DeviceCall):
        fn = getattr(device, cmd.method, None)
        if fn is None or cmd.method.startswith("_") or cmd.method in ("read", "write", "set_brakes", "close"):
            core._event("refused", command=f"device.{cmd.method}", reason="not a device extra of this backend")
            return
        try:
            fn(*cmd.args)
            core._event("device_call", method=cmd.method)
        except ExoError as e:
            core._event("refused", command=f"device.{cmd.method}", reason=str(e))
    else:
        if isinstance(cmd, Reset) and getattr(type(device), "reset", None) is not None:
            device.reset()  # a backend's own fault latch (the CAN driver's) clears with the loop's
        core.apply(cmd)



class SimRunner:
    """Ticks a ``LoopCore`` against a device on a ``SimClock``: each tick advances the clock one
    period, reads, ticks, writes. Records, EMG blocks and events accumulate until drained."""

    def __init__(self, core: LoopCore, device, clock):
        self.core, self.device, self.clock = core, device, clock
        self.period = core.dt
        self._rows = np.empty((1024, core.layout.size))
        self._n = 0
        self._io = core.layout.slices["io_s"]
        self.emg: list[tuple[float, np.ndarray]] = []
        self.events: list[dict] = []
        self.commands: list = []
        self.ticks = 0
        self.latest: np.ndarray | None = None
        self.tick_hooks: list = []  # callables(sample, row) run after each tick (mock patient scripts)

    def send(self, cmd) -> None:
        self.commands.append(cmd)

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.period))):
            self.step()

    def step(self) -> None:
        core, device = self.core, self.device
        while self.commands:
            apply_command(core, device, self.commands.pop(0))
        self.clock.advance(self.period)
        t_io = time.perf_counter()
        sample = device.read()
        io = time.perf_counter() - t_io
        tau, brakes, row = core.tick(sample, period_s=self.period)
        t_io = time.perf_counter()
        device.set_brakes(brakes)
        device.write(tau)
        if self._n == len(self._rows):
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
        out = self._rows[self._n]
        out[:] = row
        out[self._io] = io + time.perf_counter() - t_io
        self._n += 1
        emg = sample.emg_v if len(core.channels) == 1 else sample[0].emg_v
        if len(emg):
            self.emg.append((core.t_s, emg))
        if core.events:
            self.events.extend(core.events)
            core.events = []
        self.latest = out
        self.ticks += 1
        for hook in self.tick_hooks:
            hook(sample, out)

    def drain(self):
        rows = self._rows[:self._n].copy()
        emg, ev = self.emg, self.events
        self._n, self.emg, self.events = 0, [], []
        if len(rows):
            self.latest = rows[-1]
        return rows, emg, ev


def realtime_setup(cpu: int | None = None) -> dict:
    """Best effort for a 1 kHz thread: SCHED_FIFO, 1 ns timer slack, a CPU of its own.
    Returns what worked (each may be refused by the OS: the loop then runs without it)."""
    import ctypes
    import os

    done = {}
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        done["sched_fifo"] = True
    except (AttributeError, PermissionError, OSError):
        done["sched_fifo"] = False
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        done["timerslack_1ns"] = libc.prctl(29, 1, 0, 0, 0) == 0  # PR_SET_TIMERSLACK
    except OSError:
        done["timerslack_1ns"] = False
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            done["cpu"] = cpu
        except (AttributeError, OSError):
            done["cpu"] = None
    return done


def run_realtime(core: LoopCore, device, clock, poll_commands, publish, server_age, should_stop,
                 publish_every: int = 10) -> dict:
    """Tick on wall time with absolute deadlines until ``should_stop()``; returns statistics.

    poll_commands() -> list of commands; publish(rows, emg, events) every ``publish_every``
    ticks (rows: a fresh (n, size) array); server_age() -> seconds since the server's last
    heartbeat (or None)."""
    period = core.dt
    size = core.layout.size
    rows = np.empty((publish_every, size))
    n = 0
    emg, events = [], []
    deadline = clock.now() + period
    started = last_wake = clock.now()
    ticks = overruns = slow_publish = 0
    overrun_late_s = 0.0  # the time overrunning ticks came late by, in all
    i_io = core.layout.slices["io_s"]
    single = len(core.channels) == 1
    while not should_stop() and not core.stopped:
        lateness = clock.sleep_until(deadline)
        wake = clock.now()
        period_s, last_wake = wake - last_wake, wake
        for cmd in poll_commands():
            apply_command(core, device, cmd)
        t_io = time.perf_counter()
        sample = device.read()
        io = time.perf_counter() - t_io
        tau, brakes, row = core.tick(sample, period_s=period_s, lateness_s=lateness, server_age_s=server_age())
        t_io = time.perf_counter()
        device.set_brakes(brakes)
        device.write(tau)
        rows[n] = row
        rows[n, i_io] = io + time.perf_counter() - t_io
        n += 1
        block = sample.emg_v if single else sample[0].emg_v
        if len(block):
            emg.append((core.t_s, block))
        if core.events:
            events.extend(core.events)
            core.events = []
        ticks += 1
        if period_s > core.config.limits.overrun_period_s:
            overruns += 1
            overrun_late_s += period_s - period
        if n >= publish_every:
            t_pub = time.perf_counter()
            publish(rows[:n], emg, events)
            slow_publish += time.perf_counter() - t_pub > 0.5 * period
            n, emg, events = 0, [], []
        deadline += period
        if clock.now() > deadline + 10 * period:  # far behind (a stall): skip, do not burst
            deadline = clock.now() + period
    if n or events:
        publish(rows[:n], emg, events)
    for ch in core.channels:
        ch.brakes = True
    device.set_brakes(True if single else [True] * len(core.channels))
    device.write(np.zeros(7) if single else [np.zeros(7)] * len(core.channels))
    return {"ticks": ticks, "wall_s": round(clock.now() - started, 3), "overruns": overruns,
            "overrun_late_ms": round(overrun_late_s * 1e3, 3), "slow_publish": slow_publish}
