"""The hardware loop's tick (DESIGN.md, "One tick, as data") and its two runners.

``LoopCore.tick`` is the whole pipeline for one sample: decoupling, kinematics, the treatment
mode (with a bumpless cross-fade on every mode or gain change), joint PID with gravity and
friction compensation, the safety supervisor, torque decoupling. It knows no clock and no I/O.

- ``SimRunner`` ticks it in-process on a ``SimClock``: tests and headless protocols, as fast as
  the computation goes.
- ``run_realtime`` (used by ``server.realtime.process``) ticks it on wall time with absolute deadlines,
  sleeping and then spinning the last 200 us, in its own process.

Each tick yields one record row (``TICK_LAYOUT``), the raw EMG block, and events (mode
changes, faults, commands) for the recorder and the UI.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from controller import kinematics as K
from controller import modes as M
from controller.decoupling import Decoupler
from controller.errors import ExoError, InputError
from controller.gravity import GravityModel
from controller.joint_control import FrictionModel, PidGains, PidState, pid_step
from controller.model import SENSOR_NAMES, Arm
from server.realtime.safety import SafetyLimits, Supervisor

from controller.records import TICK_LAYOUT  # the recording's row layout (re-exported)

MODE_INDEX: dict[str, int] = {}


def mode_index(name: str) -> int:
    if name not in MODE_INDEX:
        MODE_INDEX[name] = len(MODE_INDEX)
    return MODE_INDEX[name]


# ---------------------------------------------------------------- commands (server -> loop)
@dataclass(frozen=True)
class SetMode:
    name: str
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class EStop:
    source: str = "server"


@dataclass(frozen=True)
class Reset:
    pass


@dataclass(frozen=True)
class Tare:
    """Zero the force sensors: their present reading becomes the offset."""


@dataclass(frozen=True)
class ClientLost:
    """The controlling UI client went away: a moving device goes to a safe hold."""


@dataclass(frozen=True)
class Stop:
    pass


@dataclass(frozen=True)
class DeviceCall:
    """A call on the device itself (mock-only extras such as ``perform`` or ``inject``), made
    between ticks in the process that owns the device."""

    method: str
    args: tuple = ()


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


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 1000.0
    gains: PidGains = PidGains()
    friction: FrictionModel = FrictionModel()
    limits: SafetyLimits = SafetyLimits()
    transition_s: float = 0.3  # cross-fade on mode and gain changes
    initial_mode: str = "manual"


class _ModeRun:
    def __init__(self, mode: M.Mode, params: dict):
        self.mode, self.params, self.state, self.pid = mode, params, None, PidState()
        self.started = False


class LoopCore:
    """One tick of the pipeline. ``apply`` takes commands between ticks."""

    def __init__(self, arm: Arm, config: LoopConfig | None = None, gravity: GravityModel | None = None):
        self.arm = arm
        self.config = config or LoopConfig()
        self.dt = 1.0 / self.config.rate_hz
        self.decoupler = Decoupler(arm)
        self.gravity = gravity or GravityModel(arm)
        self.supervisor = Supervisor(np.array(arm.joint_limits_rad), self.config.limits)
        self.current = _ModeRun(M.get(self.config.initial_mode), M.get(self.config.initial_mode).check_params({}))
        self.previous: _ModeRun | None = None
        self.blend_t = 0.0
        self.wrench_offset = np.zeros((4, 6))
        self.events: list[dict] = []
        self.t_s = 0.0
        self.last_q = np.zeros(7)
        self.last_wrenches = np.zeros((4, 6))
        self.stopped = False
        self._tare_pending = False

    # ------------------------------------------------------------------ commands
    def apply(self, cmd) -> None:
        """Take a command at a tick boundary. Bad commands become 'refused' events, never
        exceptions in the loop."""
        try:
            if isinstance(cmd, SetMode):
                mode = M.get(cmd.name)
                params = mode.check_params(cmd.params)
                if self.supervisor.faulted and mode.name != self.current.mode.name:
                    pass  # a mode may be chosen while faulted; the device stays safe until reset
                self.previous, self.current = self.current, _ModeRun(mode, params)
                self.blend_t = 0.0
                self._event("mode", mode=mode.name, params=params)
            elif isinstance(cmd, EStop):
                self.supervisor.trip("estop", self.t_s, f"emergency stop pressed ({cmd.source})")
            elif isinstance(cmd, Reset):
                left = self.supervisor.reset(self.t_s)
                self._event("reset", remaining=left)
            elif isinstance(cmd, Tare):
                self._tare_pending = True
            elif isinstance(cmd, ClientLost):
                if self.current.mode.name not in ("hold",):
                    self.apply(SetMode("hold"))
                self._event("client_lost")
            elif isinstance(cmd, Stop):
                self.stopped = True
            else:
                raise InputError("command", f"is a {type(cmd).__name__}", "SetMode, EStop, Reset, Tare, ClientLost, Stop")
        except ExoError as e:
            self._event("refused", command=type(cmd).__name__, reason=str(e))

    def _event(self, kind: str, **data) -> None:
        self.events.append({"t_s": self.t_s, "kind": kind, **data})

    # ------------------------------------------------------------------ the tick
    def tick(self, sample, period_s: float = 0.0, lateness_s: float = 0.0, server_age_s: float | None = None):
        """One tick: returns (motor torques, brakes engaged, record row)."""
        t0 = time.perf_counter()
        dt = self.dt
        self.t_s = sample.t_s
        dec = self.decoupler
        q = dec.position_inv @ sample.angle_motor_rad
        qd = dec.position_inv @ sample.velocity_motor_radps
        finite = bool(np.all(np.isfinite(q)))
        if self._tare_pending and np.all(np.isfinite(sample.wrenches_in_sensor)):
            self.wrench_offset = sample.wrenches_in_sensor.copy()
            self._tare_pending = False
            self._event("tare", offset=self.wrench_offset.tolist())
        wrenches = sample.wrenches_in_sensor - self.wrench_offset
        fk = K.forward(self.arm, q if finite else self.last_q)
        world = np.empty((4, 6))
        for k, name in enumerate(SENSOR_NAMES):
            rot = fk.frames[name][:3, :3]
            world[k, :3] = rot @ wrenches[k, :3]
            world[k, 3:] = rot @ wrenches[k, 3:]
        inp = M.ModeInput(t_s=sample.t_s, dt_s=dt, q=q, qd=qd, fk=fk, wrenches_world=world, emg_v=sample.emg_v,
                          arm=self.arm)
        tau_g = self.gravity.torque(q) if finite else np.zeros(7)
        tau, q_des = self._mode_torque(self.current, inp, tau_g)
        if self.previous is not None:
            self.blend_t += dt
            beta = min(1.0, self.blend_t / self.config.transition_s)
            tau_prev, _ = self._mode_torque(self.previous, inp, tau_g)
            tau = beta * tau + (1.0 - beta) * tau_prev
            if beta >= 1.0:
                self.previous = None
        tau_safe, brakes = self.supervisor.check(sample, q, qd, tau, sample.t_s, dt, period_s, server_age_s)
        for f in self.supervisor.events:  # faults tripped by this check or by a command (e-stop)
            self._event("fault", code=f.code, message=f.message, t_fault_s=f.t_s)
        del self.supervisor.events[:]
        tau_motor = dec.torque_inv @ tau_safe
        compute = time.perf_counter() - t0
        row = np.empty(TICK_LAYOUT.size)
        sl = TICK_LAYOUT.slices
        row[sl["t_s"]] = sample.t_s
        row[sl["seq"]] = sample.seq
        row[sl["period_s"]] = period_s
        row[sl["lateness_s"]] = lateness_s
        row[sl["compute_s"]] = compute
        row[sl["io_s"]] = 0.0
        row[sl["q_rad"]] = q
        row[sl["qd_radps"]] = qd
        row[sl["q_des_rad"]] = q_des if q_des is not None else np.nan
        row[sl["tau_joint_nm"]] = tau_safe
        row[sl["tau_motor_nm"]] = tau_motor
        row[sl["wrench"]] = wrenches.ravel()
        row[sl["enable"]] = float(sample.enable)
        row[sl["brakes"]] = float(brakes)
        row[sl["mode"]] = mode_index(self.current.mode.name)
        row[sl["faults"]] = self.supervisor.fault_bits
        row[sl["elbow_m"]] = fk.elbow
        row[sl["wrist_m"]] = fk.wrist
        row[sl["tool_m"]] = fk.tool[:3, 3]
        if finite:
            self.last_q = q
        self.last_wrenches = wrenches
        return tau_motor, brakes, row

    def _mode_torque(self, run: _ModeRun, inp: M.ModeInput, tau_g: np.ndarray):
        if not run.started:
            run.state = run.mode.init(inp, run.params)
            run.started = True
        run.state, out = run.mode.step(run.state, inp, run.params)
        tau = out.tau_ff_nm + out.gravity_support * tau_g
        if out.friction_comp:
            ref = out.qd_des if out.qd_des is not None else inp.qd
            tau = tau + out.friction_comp * self.config.friction.torque(ref)
        if out.q_des is not None:
            qd_des = out.qd_des if out.qd_des is not None else np.zeros(7)
            run.pid, tau_pid = pid_step(run.pid, out.q_des, qd_des, inp.q, inp.qd, self.config.gains, inp.dt_s,
                                        out.stiffness_scale)
            tau = tau + tau_pid
        return tau, out.q_des

    def status(self) -> dict:
        return {"mode": self.current.mode.name, "params": self.current.params,
                "faults": [{"code": f.code, "t_s": f.t_s, "message": f.message}
                           for f in self.supervisor.state.faults.values()],
                "enabled": self.supervisor.state.enabled}


# ---------------------------------------------------------------- in-process runner (simulated time)
class SimRunner:
    """Ticks a ``LoopCore`` against a device on a ``SimClock``: each tick advances the clock one
    period, reads, ticks, writes. Records, EMG blocks and events accumulate until drained."""

    def __init__(self, core: LoopCore, device, clock):
        self.core, self.device, self.clock = core, device, clock
        self.period = core.dt
        self.records: list[np.ndarray] = []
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
        while self.commands:
            apply_command(self.core, self.device, self.commands.pop(0))
        self.clock.advance(self.period)
        t_io = time.perf_counter()
        sample = self.device.read()
        io = time.perf_counter() - t_io
        tau, brakes, row = self.core.tick(sample, period_s=self.period)
        t_io = time.perf_counter()
        self.device.set_brakes(brakes)
        self.device.write(tau)
        row[TICK_LAYOUT.slices["io_s"]] = io + time.perf_counter() - t_io
        self.records.append(row)
        if len(sample.emg_v):
            self.emg.append((sample.t_s, sample.emg_v))
        if self.core.events:
            self.events.extend(self.core.events)
            self.core.events = []
        self.latest = row
        self.ticks += 1
        for hook in self.tick_hooks:
            hook(sample, row)

    def drain(self):
        rec, emg, ev = self.records, self.emg, self.events
        self.records, self.emg, self.events = [], [], []
        return (np.array(rec) if rec else np.zeros((0, TICK_LAYOUT.size))), emg, ev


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
    ticks; server_age() -> seconds since the server's last heartbeat (or None)."""
    period = core.dt
    rows, emg, events = [], [], []
    deadline = clock.now() + period
    started = last_wake = clock.now()
    ticks = overruns = slow_publish = 0
    overrun_late_s = 0.0  # the time overrunning ticks came late by, in all
    slices = TICK_LAYOUT.slices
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
        row[slices["io_s"]] = io + time.perf_counter() - t_io
        rows.append(row)
        if len(sample.emg_v):
            emg.append((sample.t_s, sample.emg_v))
        if core.events:
            events.extend(core.events)
            core.events = []
        ticks += 1
        if period_s > core.config.limits.overrun_period_s:
            overruns += 1
            overrun_late_s += period_s - period
        if len(rows) >= publish_every:
            t_pub = time.perf_counter()
            publish(np.array(rows), emg, events)
            slow_publish += time.perf_counter() - t_pub > 0.5 * period
            rows, emg, events = [], [], []
        deadline += period
        if clock.now() > deadline + 10 * period:  # far behind (a stall): skip, do not burst
            deadline = clock.now() + period
    if rows or events:
        publish(np.array(rows) if rows else np.zeros((0, TICK_LAYOUT.size)), emg, events)
    device.set_brakes(True)
    device.write(np.zeros(7))
    return {"ticks": ticks, "wall_s": round(clock.now() - started, 3), "overruns": overruns,
            "overrun_late_ms": round(overrun_late_s * 1e3, 3), "slow_publish": slow_publish}


__all__ = ["LoopCore", "LoopConfig", "SimRunner", "run_realtime", "TICK_LAYOUT", "SetMode", "EStop", "Reset",
           "Tare", "ClientLost", "Stop", "DeviceCall", "realtime_setup", "mode_index", "MODE_INDEX"]
