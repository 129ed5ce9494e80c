"""The hardware loop's tick (DESIGN.md, "One tick, as data"); its two runners are in
``server.realtime.runners``.

``LoopCore.tick`` runs the staged pipeline on one device sample per arm, each stage a function
over buffers allocated once:

1. sample in and estimate (``controller.estimate``): validated once, decoupled, every frame and
   sensor Jacobian, world wrenches (tared), gravity torque, swivel, EMG envelopes, enable edges;
2. mode (``controller.modes``): the treatment mode fills its command from the estimate (with a
   bumpless cross-fade after every mode or gain change: the old mode keeps running meanwhile);
3. joint control (``controller.joint_control``): PID, friction and gravity compensation;
4. safety (``server.realtime.safety``): one compiled pass over every limit, then the torque and
   rate limits; a fault on any arm puts every arm in the safe state;
5. command out: joint to motor torques through the cable coupling, and the tick's record row.

The decoupler, gravity model, supervisor, estimate and the mode's state are per arm
(``ArmChannel``); a two-arm device is two channels and a wider row (``controller.records``):
each arm's estimate sees the other's (the mirror mode), and the arms' links are kept apart
(``arms_too_close`` on both below ``SafetyLimits.arm_distance_m``).
The estimator's state survives mode and gain changes. The core knows no clock and no I/O.

Each tick yields one record row (``LoopCore.layout``), the raw EMG block, and events (mode
changes, faults, commands) for the recorder and the UI.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from controller import jit
from controller import modes as M
from controller.decoupling import Decoupler
from controller.errors import ExoError, InputError
from controller.estimate import Estimate
from controller.gravity import GravityModel
from controller.mirror import arms_distance_kernel, shoulder_in_trunk_m
from controller.joint_control import FrictionModel, PidGains, gain_table, joint_torque_kernel
from controller.model import Arm
from controller.records import TICK_LAYOUT, TickLayout
from server.realtime.commands import ClientLost, DeviceCall, EStop, Reset, SetMode, Stop, Tare  # noqa: F401
from server.realtime.safety import SafetyLimits, Supervisor


@jit.kernel
def finish_kernel(torque_inv, tau_joint, tau_joint_out, tau_motor_out, row, i_scalars, i_common, seq, enable, brakes,
                  faults, swivel, t_s, period_s, lateness_s, mode) -> None:
    """The command out and the record: ``motor_torque_kernel``, then the arm's scalars (seq,
    enable, brakes, faults, swivel at i_scalars..) and the tick's (t, period, lateness, mode at
    i_common..) into the row."""
    motor_torque_kernel(torque_inv, tau_joint, tau_joint_out, tau_motor_out)
    row[i_scalars], row[i_scalars + 1], row[i_scalars + 2] = seq, 1.0 if enable else 0.0, 1.0 if brakes else 0.0
    row[i_scalars + 3], row[i_scalars + 4] = faults, swivel
    row[i_common], row[i_common + 1], row[i_common + 2], row[i_common + 3] = t_s, period_s, lateness_s, mode


@jit.kernel
def motor_torque_kernel(torque_inv, tau_joint, tau_joint_out, tau_motor_out) -> None:
    """tau_M = (D^tau)^-1 tau_J (eq. 3.10 inverted), and tau_J copied for the record."""
    for i in range(tau_joint.shape[0]):
        acc = 0.0
        for j in range(tau_joint.shape[0]):
            acc += torque_inv[i, j] * tau_joint[j]
        tau_motor_out[i] = acc
        tau_joint_out[i] = tau_joint[i]


_NO_Q_DES = np.zeros(0)
RESET_DISTANCE_STEP_M = 0.01


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 1000.0
    gains: PidGains = PidGains()
    friction: FrictionModel = FrictionModel()
    limits: SafetyLimits = SafetyLimits()
    transition_s: float = 0.3  # cross-fade on mode and gain changes
    initial_mode: str = "manual"
    initial_data: dict = field(default_factory=dict)  # the initial mode's array parameters (``Mode.data``)
    auto_tare: bool = True  # tare the sensors from the still device at each enable press (controller.estimate)
    # two arms: the patient's affected (treated) arm, which the mirror mode moves, and the
    # distance between the device's shoulder centres (the trunk frame of controller.mirror)
    affected_side: str | None = None
    shoulder_width_m: float = 0.40


class _ModeRun:
    """One mode with its parameters on one arm: its state, command, PID integral and torque."""

    __slots__ = ("mode", "params", "data", "state", "started", "cmd", "integral", "tau")

    def __init__(self, mode: M.Mode, params: dict, data: dict):
        self.mode, self.params, self.data = mode, params, data
        self.state, self.started = None, False
        self.cmd = M.ModeCommand()
        self.integral = np.zeros(7)
        self.tau = np.zeros(7)


class ArmChannel:
    """Everything the tick keeps for one arm. Its estimate and command buffers are views of the
    core's record row, so that the row fills as the stages run."""

    def __init__(self, a: Arm, config: LoopConfig, gravity: GravityModel, row: np.ndarray, fields: dict, index: int):
        self.arm, self.index = a, index
        self.decoupler = Decoupler(a)
        self.torque_inv = jit.buffer(self.decoupler.torque_inv)
        self.gravity = gravity
        self.supervisor = Supervisor(np.array(a.joint_limits_rad), config.limits)
        self.fields = fields
        view = {name: row[sl] for name, sl in fields.items() if isinstance(sl, slice)}
        self.est = Estimate(a, gravity.params, self.decoupler.position_inv, buffers={
            "q": view["q_rad"], "qd": view["qd_radps"], "wrench_sensor": view["wrench"].reshape(4, 6),
            "points": row[fields["elbow_m"].start:fields["tool_m"].stop].reshape(3, 3)}, auto_tare=config.auto_tare)
        self.q_des, self.tau_joint, self.tau_motor = view["q_des_rad"], view["tau_joint_nm"], view["tau_motor_nm"]
        self.current: _ModeRun | None = None
        self.previous: _ModeRun | None = None
        self.brakes = True
        self.blend = np.zeros(7)
        self.scalars = slice(fields["seq"], fields["swivel_rad"] + 1)  # seq, enable, brakes, faults, swivel
        self.i_scalars = fields["seq"]


class LoopCore:
    """One tick of the pipeline for one or more arms. ``apply`` takes commands between ticks."""

    def __init__(self, arm: Arm | tuple, config: LoopConfig | None = None, gravity=None):
        arms = (arm,) if isinstance(arm, Arm) else tuple(arm)
        if len({a.side for a in arms}) != len(arms):
            raise InputError("arms", f"are {[a.side for a in arms]}", "one arm per side")
        self.arms, self.arm = arms, arms[0]
        self.config = config or LoopConfig()
        if self.config.limits.overrun_period_s is None:  # 1.5 nominal periods at this loop's rate
            from server.realtime.safety import OVERRUN_PERIODS

            limits = replace(self.config.limits, overrun_period_s=OVERRUN_PERIODS / self.config.rate_hz)
            self.config = replace(self.config, limits=limits)
        self.dt = 1.0 / self.config.rate_hz
        self.layout = TickLayout.for_arms(tuple(a.side for a in arms))
        self.row = np.zeros(self.layout.size)
        gravities = gravity if isinstance(gravity, (tuple, list)) else (gravity,) * len(arms)
        self.channels = [ArmChannel(a, self.config, g or GravityModel(a), self.row, self.layout.arm(i), i)
                         for i, (a, g) in enumerate(zip(arms, gravities))]
        if len(arms) > 1:
            self._pair_arms()
        self._table = gain_table(self.config.gains, self.config.friction)
        self._eps = float(self.config.friction.eps_radps)
        self.mode_names = list(M.REGISTRY)  # the row's mode index -> name (recorded with every session)
        initial = M.get(self.config.initial_mode)
        self._check_arms(initial)
        self.mode = initial
        self.params, self.data = initial.check_params({}), initial.check_data(self.config.initial_data)
        for ch in self.channels:
            ch.current = _ModeRun(initial, self.params, self.data)
        self.mode_number = self._index(initial.name)
        self.blend_t = 0.0
        self.events: list[dict] = []
        self.t_s = 0.0
        self.stopped = False
        self._tare_pending = False
        sl = self.layout.slices
        self._common = slice(sl["t_s"], sl["mode"] + 1)  # t_s, period_s, lateness_s, mode: together
        self._i_common = sl["t_s"]
        self._i_compute = sl["compute_s"]

    def _pair_arms(self) -> None:
        """Two arms: each estimate sees the other's (the mirror mode), its role and its shoulder."""
        c = self.config
        if c.affected_side is not None and c.affected_side not in self.layout.sides:
            raise InputError("affected_side", f"is {c.affected_side!r}", " or ".join(self.layout.sides))
        if not 0.2 <= c.shoulder_width_m <= 0.7:
            raise InputError("shoulder_width_m", f"is {c.shoulder_width_m!r}", "0.2 .. 0.7 m")
        a, b = self.channels[0], self.channels[1]
        a.est.peer, b.est.peer = b.est, a.est
        for ch in self.channels:
            ch.est.affected = ch.arm.side == c.affected_side
            ch.est.shoulder_in_trunk_m[:] = shoulder_in_trunk_m(ch.arm.side, c.shoulder_width_m)
        self._i_distance = self.layout.slices["arm_distance_m"]
        self._arm_distance_m = self._distance_limit = float(c.limits.arm_distance_m)
        self._distance_now = float("inf")

    def _check_arms(self, mode: M.Mode) -> None:
        if mode.bilateral and len(self.channels) < 2:
            raise InputError("mode", f"is {mode.name!r}, which needs both arms", "a mode for one arm on this one-arm "
                             "device")
        if mode.bilateral and self.config.affected_side is None:
            raise InputError("affected_side", "is not set", "the patient's affected arm (right or left) for "
                             f"{mode.name!r}")

    @property
    def supervisor(self) -> Supervisor:
        """The first arm's supervisor (the only one on a one-arm device)."""
        return self.channels[0].supervisor

    @property
    def wrench_offset(self) -> np.ndarray:
        return self.channels[0].est.tare

    def _index(self, name: str) -> int:
        if name not in self.mode_names:
            self.mode_names.append(name)  # a mode registered after the core was made
        return self.mode_names.index(name)

    # ------------------------------------------------------------------ commands
    def apply(self, cmd) -> None:
        """Take a command at a tick boundary. Bad commands become 'refused' events, never
        exceptions in the loop."""
        try:
            if isinstance(cmd, SetMode):
                mode = M.get(cmd.name)
                self._check_arms(mode)
                params = mode.check_params(cmd.params)
                data = mode.check_data(cmd.data)
                self.mode, self.params, self.data = mode, params, data
                for ch in self.channels:
                    ch.previous, ch.current = ch.current, _ModeRun(mode, params, data)
                self.blend_t = 0.0
                self.mode_number = self._index(mode.name)
                self._event("mode", mode=mode.name, params=params, index=self.mode_number,
                            data={k: v.tolist() for k, v in data.items()})
            elif isinstance(cmd, EStop):
                for ch in self.channels:
                    ch.supervisor.trip("estop", self.t_s, f"emergency stop pressed ({cmd.source})")
            elif isinstance(cmd, Reset):
                had = any(ch.supervisor.state.faults for ch in self.channels)
                self._reset_distance()
                left = sorted({c for ch in self.channels for c in ch.supervisor.reset(self.t_s)})
                if had and not left:  # recovered: the mode starts afresh from where the arm is now,
                    for ch in self.channels:  # never toward a target it took before or during the fault
                        ch.current.started, ch.previous = False, None
                        ch.current.integral[:] = 0.0
                self._event("reset", remaining=left)
            elif isinstance(cmd, Tare):
                self._tare_pending = True
            elif isinstance(cmd, ClientLost):
                if self.mode.name != "hold":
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
        """One tick. One arm: ``sample`` -> (motor torques, brakes engaged, record row); several:
        a sequence of samples -> (list of motor torques, list of brakes, row). The row is the
        core's own buffer, overwritten by the next tick: copy what you keep."""
        t0 = time.perf_counter()
        if len(self.channels) == 1:
            return self._tick_one(sample, period_s, lateness_s, server_age_s, t0)
        return self._tick_arms(sample, period_s, lateness_s, server_age_s, t0)

    def _tick_one(self, s, period_s, lateness_s, server_age_s, t0):
        """``tick`` for a one-arm device (the stages of ``_tick_arms`` without the loops)."""
        ch = self.channels[0]
        est, sup, dt, row = ch.est, ch.supervisor, self.dt, self.row
        self.t_s = s.t_s
        if self._tare_pending:
            self._tare(ch, s)
        est.update(s, dt)  # 1. sample in and estimate
        if est.tared:
            self._auto_tare_event(ch)
        self.blend_t += dt
        tau = self._run(ch.current, est, ch.q_des, ch.supervisor)  # 2-3. mode, joint control
        if ch.previous is not None:
            tau = self._blend(ch, tau)
        tau_safe, ch.brakes = sup.check(s, est, tau, s.t_s, dt, period_s, server_age_s)  # 4. safety
        if sup.events:
            self._fault_events(ch, True)
        finish_kernel(ch.torque_inv, tau_safe, ch.tau_joint, ch.tau_motor, row, ch.i_scalars, self._i_common,  # 5.
                      s.seq, est.enable, ch.brakes, sup.fault_bits, est.swivel_rad, s.t_s, period_s, lateness_s,
                      self.mode_number)
        row[self._i_compute] = time.perf_counter() - t0
        return ch.tau_motor, ch.brakes, row

    def _tick_arms(self, samples, period_s, lateness_s, server_age_s, t0):
        dt, row = self.dt, self.row
        self.t_s = samples[0].t_s
        for ch, s in zip(self.channels, samples):  # 1. sample in and estimate
            if self._tare_pending:
                self._tare(ch, s)
            ch.est.update(s, dt)
            if ch.est.tared:
                self._auto_tare_event(ch)
        self._arms_apart(samples[0].t_s)
        any_fault = False
        self.blend_t += dt
        for ch, s in zip(self.channels, samples):  # 2-4. mode, joint control, safety
            tau = self._run(ch.current, ch.est, ch.q_des, ch.supervisor)
            if ch.previous is not None:
                tau = self._blend(ch, tau)
            tau_safe, ch.brakes = ch.supervisor.check(s, ch.est, tau, s.t_s, dt, period_s, server_age_s)
            any_fault |= ch.supervisor.faulted
        for ch, s in zip(self.channels, samples):  # 5. command out; a fault on one arm stops every arm
            sup = ch.supervisor
            if any_fault and not ch.brakes:
                sup.tau[:] = 0.0
                ch.brakes = True
            if sup.events:
                self._fault_events(ch, False)
            finish_kernel(ch.torque_inv, sup.tau, ch.tau_joint, ch.tau_motor, row, ch.i_scalars, self._i_common, s.seq,
                          ch.est.enable, ch.brakes, sup.fault_bits, ch.est.swivel_rad, self.t_s, period_s, lateness_s,
                          self.mode_number)
        row[self._i_compute] = time.perf_counter() - t0
        return [ch.tau_motor for ch in self.channels], [ch.brakes for ch in self.channels], row

    def _arms_apart(self, t_s: float) -> None:
        """The two arms' links no closer than the safety limit, each tick: else both fault. After a
        reset with the arms too close they may move apart, never closer (``_reset_distance``)."""
        a, b = self.channels[0].est, self.channels[1].est
        d = arms_distance_kernel(a.points, a.shoulder_in_trunk_m, b.points, b.shoulder_in_trunk_m)
        self.row[self._i_distance] = d
        self._distance_now = d
        limit = self._arm_distance_m
        if d >= limit:
            self._distance_limit = limit
        elif d < self._distance_limit:  # (NaN compares false: a NaN angle is its own fault)
            for ch in self.channels:
                ch.supervisor.trip("arms_too_close", t_s, f"the arms' links are {d * 100:.1f} cm apart; allowed "
                                   f"{limit * 100:g} cm or more")

    def _reset_distance(self) -> None:
        """A deliberate reset with the arms too close: the limit becomes 1 cm below where they are
        (so that they can be moved apart) until they are apart again."""
        if len(self.channels) > 1 and self._distance_now < self._arm_distance_m:
            self._distance_limit = self._distance_now - RESET_DISTANCE_STEP_M

    def _tare(self, ch: ArmChannel, s) -> None:
        if np.isfinite(s.wrenches_in_sensor).all():
            ch.est.set_tare(s.wrenches_in_sensor)
            self._event("tare", arm=ch.arm.side, offset=ch.est.tare.tolist())
        if ch is self.channels[-1]:
            self._tare_pending = False

    def _auto_tare_event(self, ch: ArmChannel) -> None:
        self._event("tare", arm=ch.arm.side, offset=ch.est.tare.tolist(), reason="enable pressed")

    def _blend(self, ch: ArmChannel, tau: np.ndarray) -> np.ndarray:
        """The cross-fade after a mode or gain change: the old mode keeps running, its torque's
        share falling linearly over ``transition_s``. With the brakes on (the switch up, a fault, the
        preload) the fade ends at once: nothing moves, and the new mode's torque builds at the rate
        limit under the brakes, so they never release onto a fade that does not yet carry the device."""
        if ch.brakes:
            ch.previous = None
            return tau
        beta = min(1.0, self.blend_t / self.config.transition_s)
        tau_prev = self._run(ch.previous, ch.est, None, ch.supervisor)
        out = ch.blend
        out[:] = beta * tau + (1.0 - beta) * tau_prev
        if beta >= 1.0:
            ch.previous = None
        return out

    def _fault_events(self, ch: ArmChannel, single: bool) -> None:
        sup = ch.supervisor
        for f in sup.events:  # faults tripped by this check or by a command (e-stop)
            self._event("fault", code=f.code, message=f.message, t_fault_s=f.t_s, **({} if single else {"arm": ch.arm.side}))
        del sup.events[:]

    def _run(self, run: _ModeRun, est, q_des_out, sup) -> np.ndarray:
        """The mode's step and the joint control for one arm; returns the run's torque buffer
        and writes its desired angles (NaN when it has none) into ``q_des_out`` if given. A
        fault the mode asks for latches on the arm's supervisor ``sup``."""
        cmd = run.cmd
        cmd.reset()
        if not run.started:
            run.state = run.mode.init(est, run.params, run.data)
            run.started = True
        if est.pressed:
            run.integral[:] = 0.0  # a press starts the PID afresh
        run.state = run.mode.step(run.state, est, run.params, run.data, cmd)
        if cmd.fault is not None:  # a hazard the mode found: this arm's safe state, in this tick
            sup.trip(cmd.fault[0], self.t_s, cmd.fault[1])
        joint_torque_kernel(cmd.q_des, cmd.qd_des, cmd.tau_ff, cmd.has_q_des, cmd.has_qd_des, cmd.gravity_support,
                            cmd.friction_comp, cmd.stiffness_scale, est.q, est.qd, est.tau_gravity, self._table,
                            self._eps, run.integral, self.dt, est.enable and not est.brakes, run.tau,
                            _NO_Q_DES if q_des_out is None else q_des_out)
        return run.tau

    def status(self) -> dict:
        single = len(self.channels) == 1
        faults = [dict({"code": f.code, "t_s": f.t_s, "message": f.message}, **({} if single else {"arm": ch.arm.side}))
                  for ch in self.channels for f in ch.supervisor.state.faults.values()]
        return {"mode": self.mode.name, "params": self.params, "faults": faults,
                "enabled": all(ch.supervisor.state.enabled for ch in self.channels)}

    def describe(self) -> dict:
        """What a recording needs to decode this core's rows: layout, arms, mode index -> name."""
        return {"layout": self.layout.describe(), "arms": list(self.layout.sides), "modes": list(self.mode_names)}


# ---------------------------------------------------------------- in-process runner (simulated time)
__all__ = ["LoopCore", "LoopConfig", "ArmChannel", "TICK_LAYOUT", "SetMode", "EStop", "Reset", "Tare", "ClientLost",
           "Stop", "DeviceCall"]


@jit.warms
def _warm() -> None:
    z = np.zeros(7)
    motor_torque_kernel(np.eye(7), z, np.zeros(7), np.zeros(7))
    finish_kernel(np.eye(7), z, np.zeros(7), np.zeros(7), np.zeros(20), 0, 10, 1, True, False, 0, 0.0, 0.0, 0.0, 0.0, 0)
