"""The safety supervisor: limits, rate limits, the dead-man enable switch, watchdogs, sensor
sanity, latched faults. Modelled on libfranka's reflexes and IEC 80601-2-78 (docs/safety.md).

Each tick ``check`` gets the device sample, the joint state and the torque the controller
wants, and returns the torque to apply and whether the brakes must be on. The safe state is zero
motor torque with the brakes on. A fault is latched (with its time and message) and stays until a
deliberate ``reset`` when its cause is gone. Releasing the enable switch is not a fault: the
device goes to the safe state in that same tick and resumes, torque ramping from zero, when the
switch is pressed again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from server.devices.base import DriveState, Sample

# Fault codes (a bit each, for the recording).
FAULTS = ("estop", "joint_position", "joint_velocity", "joint_acceleration", "drive", "stale_feedback",
          "sensor_nan", "sensor_saturated", "sensor_stuck", "sensor_jump", "loop_overrun", "server_watchdog",
          "angle_nan", "client_lost")
FAULT_BIT = {name: 1 << i for i, name in enumerate(FAULTS)}


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds (configuration). Joint position: the joint limits plus ``position_margin_rad``."""

    position_margin_rad: float = math.radians(4.0)
    velocity_radps: tuple = (2.5, 2.5, 3.0, 3.0, 4.0, 5.0, 5.0)
    # measured acceleration: a collision or a runaway, not normal motion (a light wrist link
    # falling with the motors off reaches a few hundred rad/s^2)
    acceleration_radps2: tuple = (300.0, 300.0, 400.0, 400.0, 1000.0, 2000.0, 2000.0)
    torque_joint_nm: tuple = (25.0, 25.0, 12.0, 12.0, 4.0, 2.5, 2.5)
    torque_rate_nm_per_s: tuple = (150.0, 150.0, 80.0, 80.0, 30.0, 20.0, 20.0)
    # ATI Mini40 ranges (Fx, Fy, Fz N; Tx, Ty, Tz N m), US calibration SI-80-4
    sensor_range: tuple = (80.0, 80.0, 240.0, 4.0, 4.0, 4.0)
    sensor_jump: tuple = (40.0, 40.0, 60.0, 2.0, 2.0, 2.0)  # largest plausible change in one tick
    stuck_ticks: int = 100  # identical readings this many ticks in a row: stuck
    stale_ticks: int = 3  # no new device data this many ticks: stale
    overrun_period_s: float = 1.5e-3
    overrun_burst: int = 5  # this many overruns within the last 100 ticks: fault
    server_timeout_s: float = 0.5
    velocity_filter_s: float = 0.005  # low-pass of the acceleration estimate


@dataclass
class Fault:
    code: str
    t_s: float
    message: str


@dataclass
class SupervisorState:
    faults: dict = field(default_factory=dict)  # code -> Fault
    last_seq: int = -1
    same_seq: int = 0
    last_wrench: np.ndarray | None = None
    same_wrench: int = 0
    last_tau: np.ndarray = field(default_factory=lambda: np.zeros(7))
    last_qd: np.ndarray | None = None
    accel: np.ndarray = field(default_factory=lambda: np.zeros(7))
    overruns: list = field(default_factory=list)  # tick indices of recent overruns
    tick: int = 0
    enabled: bool = False


class Supervisor:
    def __init__(self, joint_limits_rad: np.ndarray, limits: SafetyLimits | None = None):
        self.limits = limits or SafetyLimits()
        lim = self.limits
        self.lo = joint_limits_rad[:, 0] - lim.position_margin_rad
        self.hi = joint_limits_rad[:, 1] + lim.position_margin_rad
        self.v_max = np.array(lim.velocity_radps)
        self.a_max = np.array(lim.acceleration_radps2)
        self.tau_max = np.array(lim.torque_joint_nm)
        self.rate = np.array(lim.torque_rate_nm_per_s)
        self.range = np.array(lim.sensor_range)
        self.jump = np.array(lim.sensor_jump)
        self.state = SupervisorState()
        self.events: list[Fault] = []  # new faults since the last drain, for the recording and the UI
        self._present: set = set()  # fault causes seen in the last check
        self._reset_pending = False

    # ------------------------------------------------------------------ faults
    def trip(self, code: str, t_s: float, message: str) -> None:
        if code not in self.state.faults:
            f = Fault(code, t_s, message)
            self.state.faults[code] = f
            self.events.append(f)

    @property
    def faulted(self) -> bool:
        return bool(self.state.faults)

    @property
    def fault_bits(self) -> int:
        bits = 0
        for code in self.state.faults:
            bits |= FAULT_BIT[code]
        return bits

    def reset(self, t_s: float) -> list[str]:
        """A deliberate reset: clears the latched faults. Those whose cause is a device state
        (stale feedback, a drive fault) are cleared by the next check only if the cause is gone
        then. Returns the codes waiting for that check."""
        waiting = {c: f for c, f in self.state.faults.items() if c in ("stale_feedback", "drive")}
        self.state.faults = waiting
        self._reset_pending = bool(waiting)
        self.state.overruns = []
        return sorted(waiting)

    # ------------------------------------------------------------------ the check
    def check(self, sample: Sample, q: np.ndarray, qd: np.ndarray, tau_wanted: np.ndarray, t_s: float,
              dt_s: float, period_s: float, server_age_s: float | None = None) -> tuple[np.ndarray, bool]:
        """Returns (joint torque to apply, brakes engaged)."""
        s, lim = self.state, self.limits
        s.tick += 1
        self._present = set()
        # feedback watchdog
        if sample.seq == s.last_seq:
            s.same_seq += 1
            if s.same_seq >= lim.stale_ticks:
                self._present.add("stale_feedback")
                self.trip("stale_feedback", t_s, f"no new device data for {s.same_seq} ticks (limit {lim.stale_ticks})")
        else:
            s.same_seq = 0
            s.last_seq = sample.seq
        # drives (a faulted statusword is never OPERATION ENABLED)
        status = np.asarray(sample.drive_status)
        not_enabled = (status & DriveState.MASK) != DriveState.ENABLED_WORD
        if not_enabled.any():
            j = int(np.argmax(not_enabled))
            self._present.add("drive")
            self.trip("drive", t_s, f"drive {j + 1} reports statusword 0x{int(status[j]):04X} (not OPERATION ENABLED)")
        # joint state
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            self.trip("angle_nan", t_s, "joint angle or velocity is not finite")
        else:
            bad = (q < self.lo) | (q > self.hi)
            if bad.any():
                j = int(np.argmax(bad))
                self.trip("joint_position", t_s, f"joint {j + 1} at {math.degrees(q[j]):.1f} deg; allowed "
                          f"{math.degrees(self.lo[j]):.1f} .. {math.degrees(self.hi[j]):.1f} deg")
            bad = np.abs(qd) > self.v_max
            if bad.any():
                j = int(np.argmax(bad))
                self.trip("joint_velocity", t_s, f"joint {j + 1} at {qd[j]:.2f} rad/s; allowed +-{self.v_max[j]:g}")
            if s.last_qd is not None:
                alpha = min(1.0, dt_s / lim.velocity_filter_s)
                s.accel += alpha * ((qd - s.last_qd) / dt_s - s.accel)
                bad = np.abs(s.accel) > self.a_max
                if bad.any():
                    j = int(np.argmax(bad))
                    self.trip("joint_acceleration", t_s,
                              f"joint {j + 1} at {s.accel[j]:.0f} rad/s^2; allowed +-{self.a_max[j]:g}")
            s.last_qd = qd.copy()
        # force/torque sensors
        w = sample.wrenches_in_sensor
        finite = np.isfinite(w)
        if not finite.all():
            k = int(np.argmin(finite.all(axis=1)))
            self.trip("sensor_nan", t_s, f"force sensor {k + 1} reads NaN or infinity")
        else:
            over = np.abs(w) >= self.range
            if over.any():
                k = int(np.argmax(over.any(axis=1)))
                self.trip("sensor_saturated", t_s, f"force sensor {k + 1} at or beyond its range {list(self.range)}")
            if s.last_wrench is not None:
                change = np.abs(w - s.last_wrench)
                if change.any():
                    s.same_wrench = 0
                else:
                    s.same_wrench += 1
                    if s.same_wrench >= lim.stuck_ticks:
                        self.trip("sensor_stuck", t_s, f"force sensors unchanged for {s.same_wrench} ticks")
                jumped = change > self.jump
                if jumped.any():
                    k = int(np.argmax(jumped.any(axis=1)))
                    self.trip("sensor_jump", t_s, f"force sensor {k + 1} jumped beyond {list(self.jump)} in one tick")
            s.last_wrench = w.copy()
        # the loop itself and the server
        if period_s > lim.overrun_period_s:
            s.overruns.append(s.tick)
        if s.overruns and s.overruns[0] <= s.tick - 100:
            s.overruns = [k for k in s.overruns if k > s.tick - 100]
        if len(s.overruns) >= lim.overrun_burst:
            self.trip("loop_overrun", t_s, f"{len(s.overruns)} periods over {lim.overrun_period_s * 1e3:g} ms "
                      f"in the last 100 ticks")
        if server_age_s is not None and server_age_s > lim.server_timeout_s:
            self.trip("server_watchdog", t_s, f"no heartbeat from the server for {server_age_s:.2f} s")
        if self._reset_pending:
            for code in [c for c in self.state.faults if c not in self._present]:
                del self.state.faults[code]
            self._reset_pending = False
        # decision
        enabled = bool(sample.enable) and not self.faulted
        if not enabled:
            s.last_tau = np.zeros(7)
            s.enabled = False
            return s.last_tau, True
        tau = np.where(np.isnan(tau_wanted), 0.0, tau_wanted)  # NaN asks for nothing; inf is clipped
        tau = np.minimum(np.maximum(tau, -self.tau_max), self.tau_max)
        step = self.rate * dt_s
        tau = s.last_tau + np.minimum(np.maximum(tau - s.last_tau, -step), step)  # from zero after each enable too
        s.last_tau = tau
        s.enabled = True
        return tau, False
