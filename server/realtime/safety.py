"""The safety supervisor: limits, rate limits, the dead-man enable switch, watchdogs, sensor
sanity, latched faults. Modelled on libfranka's reflexes and IEC 80601-2-78 (docs/safety.md).

Each tick ``check`` gets the device sample, the arm's estimate (joint state, tared wrenches and
the estimator's finiteness flags) and the torque the controller wants, and returns the torque to
apply and whether the brakes must be on. Every per-joint and per-sensor test runs in one
compiled pass (``conditions_kernel``) that returns a bit per condition present; the messages,
which name the joint or sensor and the allowed range, are written only when a bit is set. The safe state is zero
motor torque with the brakes on. A fault is latched (with its time and message) and stays until a
deliberate ``reset`` when its cause is gone. Releasing the enable switch is not a fault: the
device goes to the safe state in that same tick and resumes, torque ramping from zero, when the
switch is pressed again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller import jit
from server.devices.base import DriveState, Sample

# Fault codes (a bit each, for the recording).
FAULTS = ("estop", "joint_position", "joint_velocity", "joint_acceleration", "drive", "stale_feedback",
          "sensor_nan", "sensor_saturated", "sensor_stuck", "sensor_jump", "loop_overrun", "server_watchdog",
          "angle_nan", "client_lost")
FAULT_BIT = {name: 1 << i for i, name in enumerate(FAULTS)}
_DRIVE, _ANGLE_NAN, _POSITION, _VELOCITY, _ACCEL = (FAULT_BIT[c] for c in (
    "drive", "angle_nan", "joint_position", "joint_velocity", "joint_acceleration"))
_SENSOR_NAN, _SATURATED, _STUCK, _JUMP = (FAULT_BIT[c] for c in ("sensor_nan", "sensor_saturated", "sensor_stuck",
                                                                  "sensor_jump"))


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


@jit.kernel
def conditions_kernel(q, qd, wrench, status, angles_ok, wrenches_ok, lo, hi, v_max, a_max, sensor_range,
                      sensor_jump, state, last_qd, accel, last_wrench, alpha, dt_s, mask_word, enabled_word,
                      stuck_ticks) -> int:
    """One pass over joints, drives and sensors; returns the FAULT_BIT of every condition present.

    ``state`` (int64, 4): [last_qd valid, last_wrench valid, ticks the wrenches stayed identical,
    the first sensor that jumped];
    last_qd, accel (7,) and last_wrench (4, 6) are updated as the old per-check code did: the
    acceleration is the low-passed difference of velocities (only while they are finite), the
    stuck count grows while no wrench value changes."""
    bits = 0
    for j in range(status.shape[0]):
        if (status[j] & mask_word) != enabled_word:
            bits |= 1 << 4  # drive
    if not angles_ok:
        bits |= 1 << 12  # angle_nan
    else:
        for j in range(q.shape[0]):
            if q[j] < lo[j] or q[j] > hi[j]:
                bits |= 1 << 1
            if abs(qd[j]) > v_max[j]:
                bits |= 1 << 2
        if state[0]:
            for j in range(q.shape[0]):
                accel[j] += alpha * ((qd[j] - last_qd[j]) / dt_s - accel[j])
                if abs(accel[j]) > a_max[j]:
                    bits |= 1 << 3
        for j in range(q.shape[0]):
            last_qd[j] = qd[j]
        state[0] = 1
    if not wrenches_ok:
        bits |= 1 << 6  # sensor_nan
    else:
        changed = False
        for k in range(wrench.shape[0]):
            for i in range(wrench.shape[1]):
                w = wrench[k, i]
                if abs(w) >= sensor_range[i]:
                    bits |= 1 << 7
                if state[1]:
                    d = abs(w - last_wrench[k, i])
                    if d != 0.0:
                        changed = True
                    if d > sensor_jump[i]:
                        if not bits & (1 << 9):
                            state[3] = k
                        bits |= 1 << 9
                last_wrench[k, i] = w
        if state[1]:
            if changed:
                state[2] = 0
            else:
                state[2] += 1
                if state[2] >= stuck_ticks:
                    bits |= 1 << 8
        state[1] = 1
    return bits


@jit.kernel
def limit_kernel(tau_wanted, tau_max, step, last_tau) -> None:
    """Clamp to +-tau_max (NaN asks for nothing), then move last_tau at most ``step`` towards it
    (the rate limit; from zero after each enable); the result is left in last_tau."""
    for j in range(tau_wanted.shape[0]):
        t = tau_wanted[j]
        if math.isnan(t):
            t = 0.0
        t = min(max(t, -tau_max[j]), tau_max[j])
        last_tau[j] += min(max(t - last_tau[j], -step[j]), step[j])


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
    overruns: list = field(default_factory=list)  # tick indices of recent overruns
    tick: int = 0
    enabled: bool = False


class Supervisor:
    def __init__(self, joint_limits_rad: np.ndarray, limits: SafetyLimits | None = None):
        self.limits = limits or SafetyLimits()
        lim = self.limits
        self.lo = np.ascontiguousarray(joint_limits_rad[:, 0] - lim.position_margin_rad)
        self.hi = np.ascontiguousarray(joint_limits_rad[:, 1] + lim.position_margin_rad)
        self.v_max = np.array(lim.velocity_radps, dtype=float)
        self.a_max = np.array(lim.acceleration_radps2, dtype=float)
        self.tau_max = np.array(lim.torque_joint_nm, dtype=float)
        self.rate = np.array(lim.torque_rate_nm_per_s, dtype=float)
        self.range = np.array(lim.sensor_range, dtype=float)
        self.jump = np.array(lim.sensor_jump, dtype=float)
        self.state = SupervisorState()
        self.events: list[Fault] = []  # new faults since the last drain, for the recording and the UI
        self.fault_bits = 0  # the latched faults as FAULT_BIT bits
        self.tau = np.zeros(7)  # the torque commanded last (the rate limit's memory)
        self._flags = np.zeros(4, dtype=np.int64)
        self._last_qd = np.zeros(7)
        self._accel = np.zeros(7)
        self._last_wrench = np.zeros((4, 6))
        self._step = np.zeros(7)
        self._step_dt = None
        self._alpha = 1.0
        self._present = 0  # FAULT_BIT of the conditions present at the last check
        self._reset_pending = False

    # ------------------------------------------------------------------ faults
    def trip(self, code: str, t_s: float, message: str) -> None:
        if code not in self.state.faults:
            f = Fault(code, t_s, message)
            self.state.faults[code] = f
            self.fault_bits |= FAULT_BIT[code]
            self.events.append(f)

    @property
    def faulted(self) -> bool:
        return self.fault_bits != 0

    def reset(self, t_s: float) -> list[str]:
        """A deliberate reset: clears the latched faults. Those whose cause is a device state
        (stale feedback, a drive fault) are cleared by the next check only if the cause is gone
        then. Returns the codes waiting for that check."""
        waiting = {c: f for c, f in self.state.faults.items() if c in ("stale_feedback", "drive")}
        self._set_faults(waiting)
        self._reset_pending = bool(waiting)
        self.state.overruns = []
        return sorted(waiting)

    def _set_faults(self, faults: dict) -> None:
        self.state.faults = faults
        self.fault_bits = 0
        for code in faults:
            self.fault_bits |= FAULT_BIT[code]

    # ------------------------------------------------------------------ the check
    def check(self, sample: Sample, est, tau_wanted: np.ndarray, t_s: float, dt_s: float, period_s: float,
              server_age_s: float | None = None) -> tuple[np.ndarray, bool]:
        """Returns (joint torque to apply, brakes engaged). ``est``: the arm's
        ``controller.estimate.Estimate`` of this tick (joint state, tared wrenches, flags)."""
        s, lim = self.state, self.limits
        s.tick += 1
        present = 0
        # feedback watchdog
        if sample.seq == s.last_seq:
            s.same_seq += 1
            if s.same_seq >= lim.stale_ticks:
                present |= FAULT_BIT["stale_feedback"]
                self.trip("stale_feedback", t_s, f"no new device data for {s.same_seq} ticks (limit {lim.stale_ticks})")
        else:
            s.same_seq = 0
            s.last_seq = sample.seq
        if self._step_dt != dt_s:
            self._step[:] = self.rate * dt_s
            self._alpha = min(1.0, dt_s / lim.velocity_filter_s)
            self._step_dt = dt_s
        bits = conditions_kernel(est.q, est.qd, sample.wrenches_in_sensor, sample.drive_status, est.angles_finite,
                                 est.wrenches_finite, self.lo, self.hi, self.v_max, self.a_max, self.range, self.jump,
                                 self._flags, self._last_qd, self._accel, self._last_wrench, self._alpha, dt_s,
                                 DriveState.MASK, DriveState.ENABLED_WORD, lim.stuck_ticks)
        if bits:
            present |= bits & _DRIVE
            self._describe(bits, sample, est, t_s)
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
            self._set_faults({c: f for c, f in s.faults.items() if FAULT_BIT[c] & present})
            self._reset_pending = False
        self._present = present
        # decision
        if not sample.enable or self.fault_bits:
            self.tau[:] = 0.0
            s.enabled = False
            return self.tau, True
        limit_kernel(tau_wanted, self.tau_max, self._step, self.tau)
        s.enabled = True
        return self.tau, False

    def _describe(self, bits: int, sample: Sample, est, t_s: float) -> None:
        """Trip each condition present with a message naming the joint or sensor and the range
        (only here, off the fast path)."""
        deg = math.degrees
        q, qd = est.q, est.qd
        if bits & _DRIVE:
            status = np.asarray(sample.drive_status)
            j = int(np.argmax((status & DriveState.MASK) != DriveState.ENABLED_WORD))
            self.trip("drive", t_s, f"drive {j + 1} reports statusword 0x{int(status[j]):04X} (not OPERATION ENABLED)")
        if bits & _ANGLE_NAN:
            self.trip("angle_nan", t_s, "joint angle or velocity is not finite")
        if bits & _POSITION:
            j = int(np.argmax((q < self.lo) | (q > self.hi)))
            self.trip("joint_position", t_s, f"joint {j + 1} at {deg(q[j]):.1f} deg; allowed "
                      f"{deg(self.lo[j]):.1f} .. {deg(self.hi[j]):.1f} deg")
        if bits & _VELOCITY:
            j = int(np.argmax(np.abs(qd) > self.v_max))
            self.trip("joint_velocity", t_s, f"joint {j + 1} at {qd[j]:.2f} rad/s; allowed +-{self.v_max[j]:g}")
        if bits & _ACCEL:
            j = int(np.argmax(np.abs(self._accel) > self.a_max))
            self.trip("joint_acceleration", t_s,
                      f"joint {j + 1} at {self._accel[j]:.0f} rad/s^2; allowed +-{self.a_max[j]:g}")
        w = sample.wrenches_in_sensor
        if bits & _SENSOR_NAN:
            k = int(np.argmin(np.isfinite(w).all(axis=1)))
            self.trip("sensor_nan", t_s, f"force sensor {k + 1} reads NaN or infinity")
        if bits & _SATURATED:
            k = int(np.argmax((np.abs(w) >= self.range).any(axis=1)))
            self.trip("sensor_saturated", t_s, f"force sensor {k + 1} at or beyond its range {list(self.range)}")
        if bits & _STUCK:
            self.trip("sensor_stuck", t_s, f"force sensors unchanged for {int(self._flags[2])} ticks")
        if bits & _JUMP:
            self.trip("sensor_jump", t_s, f"force sensor {int(self._flags[3]) + 1} jumped beyond {list(self.jump)} "
                      "in one tick")


@jit.warms
def _warm() -> None:
    from controller.model import arm

    sup = Supervisor(np.array(arm("right").joint_limits_rad))
    z = np.zeros(7)
    conditions_kernel(z, z, np.zeros((4, 6)), np.full(7, DriveState.ENABLED_WORD, dtype=np.uint16), True, True,
                      sup.lo, sup.hi, sup.v_max, sup.a_max, sup.range, sup.jump, sup._flags, sup._last_qd,
                      sup._accel, sup._last_wrench, 0.2, 0.001, DriveState.MASK, DriveState.ENABLED_WORD, 100)
    limit_kernel(z, sup.tau_max, z, np.zeros(7))
