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
from dataclasses import dataclass, field, replace

import numpy as np

from controller import jit
from server.devices.base import DriveState, Sample

# Fault codes (a bit each, for the recording).
FAULTS = ("estop", "joint_position", "joint_velocity", "joint_acceleration", "drive", "stale_feedback",
          "sensor_nan", "sensor_saturated", "sensor_stuck", "sensor_jump", "loop_overrun", "server_watchdog",
          "angle_nan", "client_lost", "arms_too_close", "strap_force")
FAULT_BIT = {name: 1 << i for i, name in enumerate(FAULTS)}
SENSOR_WORDS = ("upper arm", "forearm", "handle", "tip")  # the four sensors, in the order of controller.model
AXES, AXIS_UNITS = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz"), ("N", "N", "N", "N m", "N m", "N m")
_DRIVE, _ANGLE_NAN, _POSITION, _VELOCITY, _ACCEL = (FAULT_BIT[c] for c in (
    "drive", "angle_nan", "joint_position", "joint_velocity", "joint_acceleration"))
_SENSOR_NAN, _SATURATED, _STUCK, _JUMP = (FAULT_BIT[c] for c in ("sensor_nan", "sensor_saturated", "sensor_stuck",
                                                                  "sensor_jump"))
_STRAP = FAULT_BIT["strap_force"]
assert _STRAP == 1 << 15  # conditions_kernel's bit
N_STRAPS = 3  # sensors 1-3 sit at the straps (the upper-arm cuff, the forearm cuff, the handle); 4 at the tool tip


OVERRUN_PERIODS = 1.5  # the default overrun: a period this many nominal periods long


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
    # the force's magnitude at the upper-arm cuff, the forearm cuff and the handle (sensors 1-3),
    # whatever the mode: past the lateral range (80 N per axis), so the axial direction (240 N) is
    # bounded too; a clinic's risk file sets it (ISO/TS 15066's body-region limits are its order)
    strap_force_n: float = 150.0
    stuck_ticks: int = 100  # identical readings this many ticks in a row: stuck
    stale_ticks: int = 3  # no new device data this many ticks: stale
    # a period longer than this is an overrun; None: 1.5 nominal periods (1.5 ms at 1 kHz, 3 ms at
    # the CAN configuration's 500 Hz: a fixed 1.5 ms made every 500 Hz tick an overrun)
    overrun_period_s: float | None = None
    overrun_burst: int = 5  # this many overruns within the last 100 ticks: fault
    server_timeout_s: float = 0.5
    velocity_filter_s: float = 0.005  # low-pass of the acceleration estimate
    # two arms: the smallest distance between their links' centre lines (controller.mirror); a
    # link with its cuff and the patient's arm is about 5 cm from its centre line to its outside
    arm_distance_m: float = 0.10


@jit.kernel
def conditions_kernel(q, qd, wrench, status, angles_ok, wrenches_ok, lo, hi, v_max, a_max, sensor_range,
                      sensor_jump, strap_n, state, last_qd, accel, last_wrench, alpha, dt_s, mask_word, enabled_word,
                      stuck_ticks) -> int:
    """One pass over joints, drives and sensors; returns the FAULT_BIT of every condition present.

    ``state`` (int64, 4 or more): [last_qd valid, last_wrench valid, ticks the wrenches stayed
    identical, the first sensor that jumped];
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
        for k in range(min(N_STRAPS, wrench.shape[0])):  # strap_force: the force's magnitude
            if wrench[k, 0] ** 2 + wrench[k, 1] ** 2 + wrench[k, 2] ** 2 > strap_n[k] ** 2:
                bits |= 1 << 15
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
def limit_kernel(tau_wanted, tau_max, step, last_tau) -> bool:
    """Clamp to +-tau_max (NaN asks for nothing), then move last_tau at most ``step`` towards it
    (the rate limit; from zero after each enable); the result is left in last_tau. Returns
    True while the rate limit holds some joint short of its clamped torque."""
    short = False
    for j in range(tau_wanted.shape[0]):
        t = tau_wanted[j]
        if math.isnan(t):
            t = 0.0
        t = min(max(t, -tau_max[j]), tau_max[j])
        d = t - last_tau[j]
        if abs(d) > step[j]:
            short = True
        last_tau[j] += min(max(d, -step[j]), step[j])
    return short


_STALE, _OVERRUN, _SERVER = (FAULT_BIT[c] for c in ("stale_feedback", "loop_overrun", "server_watchdog"))
# state_i entries of supervise_kernel beyond conditions_kernel's four
_LAST_SEQ, _SAME_SEQ, _RING_POS, _OVERRUNS, _FROM_SAFE, _PRELOAD = 4, 5, 6, 7, 8, 9
PRELOAD_MAX_S = 0.25  # the brakes stay on at most this long after the safe state while the torque builds


@jit.kernel
def supervise_kernel(q, qd, wrench, status, angles_ok, wrenches_ok, enable, seq, period_s, server_age_s, tau_wanted,
                     joint, sensor, fparams, iparams, state_i, ring, state_f, last_wrench, latched, waiting,
                     tau) -> int:
    """The whole per-tick check and the torque decision in one pass. Returns the FAULT_BIT of
    every condition present (``conditions_kernel``'s, stale feedback, an overrun burst, the
    server's watchdog), with bit 40 set when the device must be in its safe state: the enable
    switch released, a fault latched (``latched``; after a reset, the ``waiting`` device faults
    stay only while present) or tripping now. Then ``tau`` is zero, else the limited, rate-limited
    ``tau_wanted`` (``limit_kernel``). Leaving the safe state, the torque builds from zero at the
    rate limit with the brakes still on (bit 41: the preload) until it is what the mode asks, at
    most ``iparams[5]`` ticks: the brakes never release onto a device whose motors do not yet
    carry it. ``joint`` (6, 7): lo, hi, v_max, a_max, tau_max, the rate step; ``sensor`` (3, 6):
    range, jump, the strap force limits; ``fparams``: alpha, dt, overrun period, server timeout;
    ``iparams``: statusword mask, enabled word, stuck ticks, stale ticks, overrun burst, preload ticks."""
    bits = conditions_kernel(q, qd, wrench, status, angles_ok, wrenches_ok, joint[0], joint[1], joint[2], joint[3],
                             sensor[0], sensor[1], sensor[2], state_i, state_f[0], state_f[1], last_wrench, fparams[0],
                             fparams[1], iparams[0], iparams[1], iparams[2])
    if seq == state_i[_LAST_SEQ]:  # the feedback watchdog
        state_i[_SAME_SEQ] += 1
        if state_i[_SAME_SEQ] >= iparams[3]:
            bits |= 1 << 5
    else:
        state_i[_SAME_SEQ] = 0
        state_i[_LAST_SEQ] = seq
    k = state_i[_RING_POS]  # overruns within the last len(ring) ticks
    over = 1 if period_s > fparams[2] else 0
    state_i[_OVERRUNS] += over - ring[k]
    ring[k] = over
    state_i[_RING_POS] = (k + 1) % ring.shape[0]
    if state_i[_OVERRUNS] >= iparams[4]:
        bits |= 1 << 10
    if server_age_s > fparams[3]:  # NaN (no heartbeat given) compares false
        bits |= 1 << 11
    device = bits & ((1 << 5) | (1 << 4))
    held = (latched & ~waiting) | (latched & waiting & device)
    safe = (not enable) or held != 0 or bits != 0
    preload = False
    if safe:
        for j in range(tau.shape[0]):
            tau[j] = 0.0
        state_i[_FROM_SAFE] = 1
        state_i[_PRELOAD] = 0
    else:
        building = limit_kernel(tau_wanted, joint[4], joint[5], tau)
        if state_i[_FROM_SAFE] == 1:
            if building and state_i[_PRELOAD] < iparams[5]:
                state_i[_PRELOAD] += 1
                preload = True
            else:
                state_i[_FROM_SAFE] = 0
    return bits | ((1 << 40) if safe else 0) | ((1 << 41) if preload else 0)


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
    def __init__(self, joint_limits_rad: np.ndarray, limits: SafetyLimits | None = None, rate_hz: float = 1000.0):
        lim = limits or SafetyLimits()
        if lim.overrun_period_s is None:
            lim = replace(lim, overrun_period_s=OVERRUN_PERIODS / rate_hz)
        self.limits = lim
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
        # the compiled pass's constants and state (supervise_kernel)
        self._joint = np.ascontiguousarray([self.lo, self.hi, self.v_max, self.a_max, self.tau_max, np.zeros(7)])
        self.strap_n = float(lim.strap_force_n)
        self._sensor = np.ascontiguousarray([self.range, self.jump, [self.strap_n] * N_STRAPS + [0.0] * (6 - N_STRAPS)])
        self._fparams = np.array([1.0, 1e-3, lim.overrun_period_s, lim.server_timeout_s])
        self._iparams = np.array([DriveState.MASK, DriveState.ENABLED_WORD, lim.stuck_ticks, lim.stale_ticks,
                                  lim.overrun_burst, 250], dtype=np.int64)
        self._state_i = np.zeros(10, dtype=np.int64)
        self._state_i[_FROM_SAFE] = 1  # the device starts braked
        self._state_i[_LAST_SEQ] = -1
        self._ring = np.zeros(100, dtype=np.int64)
        self._state_f = np.zeros((2, 7))  # last velocities, filtered acceleration
        self._last_wrench = np.zeros((4, 6))
        self._dt = None
        self._waiting = 0  # after a reset: device faults that stay while their cause is present

    @property
    def _accel(self) -> np.ndarray:
        return self._state_f[1]

    @property
    def _flags(self) -> np.ndarray:
        return self._state_i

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
        self._waiting = self.fault_bits
        self._ring[:] = 0
        self._state_i[_OVERRUNS] = 0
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
        if self._dt != dt_s:
            self._joint[5] = self.rate * dt_s
            self._fparams[0] = min(1.0, dt_s / self.limits.velocity_filter_s)
            self._fparams[1] = dt_s
            self._iparams[5] = int(round(PRELOAD_MAX_S / dt_s))
            self._dt = dt_s
        r = supervise_kernel(est.q, est.qd, sample.wrenches_in_sensor, sample.drive_status, est.angles_finite,
                             est.wrenches_finite, sample.enable, sample.seq, period_s,
                             math.nan if server_age_s is None else server_age_s, tau_wanted, self._joint,
                             self._sensor, self._fparams, self._iparams, self._state_i, self._ring, self._state_f,
                             self._last_wrench, self.fault_bits, self._waiting, self.tau)
        bits = r & ((1 << 40) - 1)
        if bits or self._waiting:
            self._latch(bits, sample, est, t_s, server_age_s)
        safe = bool((r >> 40) & 1)
        self.state.enabled = not safe
        return self.tau, safe or bool(r >> 41)  # the brakes: the safe state, or the preload after it

    def _latch(self, bits: int, sample: Sample, est, t_s: float, server_age_s) -> None:
        """Off the fast path: after a reset, the waiting device faults whose cause is gone are
        cleared; every condition present trips (latched with its message)."""
        if self._waiting:
            keep = self._waiting & bits
            self._set_faults({c: f for c, f in self.state.faults.items()
                              if not FAULT_BIT[c] & self._waiting or FAULT_BIT[c] & keep})
            self._waiting = 0
        if bits & _STALE:
            n = int(self._state_i[_SAME_SEQ])
            self.trip("stale_feedback", t_s, f"no new device data for {n} ticks (limit {self.limits.stale_ticks})")
        if bits & _OVERRUN:
            self.trip("loop_overrun", t_s, f"{int(self._state_i[_OVERRUNS])} periods over "
                      f"{self.limits.overrun_period_s * 1e3:g} ms in the last {len(self._ring)} ticks")
        if bits & _SERVER:
            self.trip("server_watchdog", t_s, f"no heartbeat from the server for {server_age_s:.2f} s")
        if bits & ~(_STALE | _OVERRUN | _SERVER):
            self._describe(bits, sample, est, t_s)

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
            a = int(np.argmax(np.abs(w[k]) / self.range))
            self.trip("sensor_saturated", t_s, f"force sensor {k + 1} ({SENSOR_WORDS[k]}) {AXES[a]} reads "
                      f"{w[k, a]:.1f} {AXIS_UNITS[a]}; allowed -{self.range[a]:g} .. {self.range[a]:g} {AXIS_UNITS[a]}")
        if bits & _STRAP:
            f = np.linalg.norm(w[:N_STRAPS, :3], axis=1)
            k = int(np.argmax(f))
            self.trip("strap_force", t_s, f"the force at the {SENSOR_WORDS[k]} strap (sensor {k + 1}) is {f[k]:.0f} N; "
                      f"allowed up to {self.strap_n:g} N")
        if bits & _STUCK:
            self.trip("sensor_stuck", t_s, f"force sensors unchanged for {int(self._flags[2])} ticks")
        if bits & _JUMP:
            k = int(self._flags[3])
            self.trip("sensor_jump", t_s, f"force sensor {k + 1} ({SENSOR_WORDS[k]}) changed by more than "
                      + ", ".join(f"{AXES[a]} {self.jump[a]:g} {AXIS_UNITS[a]}" for a in range(6)) + " in one tick")


@jit.warms
def _warm() -> None:
    from controller.model import arm

    sup = Supervisor(np.array(arm("right").joint_limits_rad))
    z = np.zeros(7)
    from types import SimpleNamespace

    status = np.full(7, DriveState.ENABLED_WORD, dtype=np.uint16)
    sample = SimpleNamespace(wrenches_in_sensor=np.zeros((4, 6)), drive_status=status, enable=True, seq=1)
    est = SimpleNamespace(q=z, qd=z, angles_finite=True, wrenches_finite=True)
    sup.check(sample, est, z, 0.0, 0.001, 0.001, 0.0)
    sup.check(sample, est, z, 0.0, 0.001, 0.001, None)
