"""The mock device: a simulated EXO-UL7 with a virtual patient strapped in (docs/mock-device.md).

It implements the ``Device`` protocol on simulated or wall time: each ``read`` integrates the
physics up to the clock's present in 1 ms steps, holding the last motor torques written.
Everything the real device would report comes out in the real device's units and frames: motor
angles through the cable coupling and encoder quantisation, wrenches in the sensor frames with
noise and bias, raw EMG volts, the patient's enable switch, CiA 402 statuswords.

Mock-only extras, for tests and demos: ``perform`` (give the patient a trial to do),
``plates`` / ``place_plates`` (target plates the tip can touch), ``inject`` (faults), ``truth`` (ground truth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller import jit, model, validate
from controller.decoupling import Decoupler
from controller.errors import InputError
from server.devices.clock import SimClock, WallClock
from server.devices.base import DriveState, Sample
from server.sim import config as patient_config
from server.sim.emg import EmgSynth, emg_kernel
from server.sim.patient import GIVE_UP_AFTER_S, REST_Q_RAD, Move, VirtualPatient
from server.sim.patient_kernels import step_kernel
from server.sim.contact import Plate
from server.sim.model_error import ModelError, true_arm, true_params
from server.sim.physics import STRAPS, DeviceParams, World
from server.sim.physics_kernels import world_step

MOTOR_TORQUE_LIMIT_NM = np.array([2.5, 2.5, 1.5, 1.0, 0.15, 0.1, 0.1])
ENCODER_COUNTS_PER_REV = 4096  # 1024-line encoder, quadrature
VELOCITY_NOISE_RADPS = 0.002
DT_S = 0.001
_QUANTUM = 2 * math.pi / ENCODER_COUNTS_PER_REV
_ENABLED_STATUS = np.full(7, DriveState.ENABLED_WORD, dtype=np.uint16)

__all__ = ["MockDevice", "Move", "Plate", "DeviceParams", "MOTOR_TORQUE_LIMIT_NM"]


DRIFT_N_PER_S = 100.0  # an injected drift: slower than the supervisor's jump check sees, saturating in seconds
SPIKE_N = 100.0  # an injected spike: past the jump check (60 N along z), inside the range (240 N)


@dataclass
class _Faults:
    drive: set
    stale: bool = False
    nan_sensor: int | None = None
    saturate_sensor: int | None = None
    drift_sensor: int | None = None  # its force reads more by DRIFT_N_PER_S along its z axis from drift_from_s
    drift_from_s: float = 0.0
    stuck: np.ndarray | None = None  # every sensor's reading frozen at these values (the sensor board hung)
    spike_sensor: int | None = None  # SPIKE_N along its z axis on every other sample (interference)
    nan_angle: int | None = None  # this joint's encoder reads NaN


class MockDevice:
    """Simulated EXO-UL7. ``patient``: a shipped name (``p01_mild``), a TOML path, a
    ``PatientConfig``, or None for the device alone. ``clock``: SimClock (default) or WallClock."""

    def __init__(self, patient="p01_mild", side: str | None = None, clock=None, seed: int | None = None,
                 params: DeviceParams | None = None, start_q=None, arm: model.Arm | None = None,
                 model_error=ModelError()):
        jit.warm_up(("server.sim.mock",))  # the first mock of a process compiles (or loads) its kernels here
        cfg = patient_config.load(patient) if isinstance(patient, str) else patient
        if cfg is not None and side is not None and side != cfg.side:
            raise InputError("side", f"is {side!r} but patient {cfg.id} uses the {cfg.side} arm", repr(cfg.side))
        side = cfg.side if cfg is not None else (side or "right")
        self.side = side
        self.arm = arm or model.arm(side)
        self.decoupler = Decoupler(self.arm)
        self.clock = clock if clock is not None else SimClock()
        self.model_error = ModelError.from_option(model_error)  # the device is not the controller's model
        self.true_arm = true_arm(self.arm, self.model_error)
        self.params = true_params(params or DeviceParams(), self.model_error)
        self.rng = np.random.default_rng(seed if seed is not None else (cfg.seed if cfg else 0))
        self.cfg = cfg
        self.patient = VirtualPatient(cfg, self.arm, self.rng) if cfg is not None else None
        strap = None
        if cfg is not None:
            cuff = (cfg.strap_stiffness_n_per_m, cfg.strap_damping_ns_per_m, cfg.strap_rot_stiffness_nm_per_rad,
                    cfg.strap_rot_damping_nms_per_rad, cfg.strap_along_stiffness_n_per_m,
                    cfg.strap_along_rot_stiffness_nm_per_rad)
            grip = (cfg.grip_stiffness_n_per_m, cfg.strap_damping_ns_per_m, cfg.grip_rot_stiffness_nm_per_rad,
                    cfg.strap_rot_damping_nms_per_rad, cfg.grip_stiffness_n_per_m, cfg.grip_rot_stiffness_nm_per_rad)
            strap = {"upper_sensor": cuff, "forearm_sensor": cuff, "handle": grip}
        self.world = World(self.true_arm, self.params, self.patient.body(strap) if self.patient else None)
        q0 = REST_Q_RAD if start_q is None else validate.vector(start_q, "start_q", 7)
        self.world.q[:7] = q0
        if self.patient is not None:
            self.world.q[7:] = REST_Q_RAD
            self.emg = EmgSynth(cfg, self.rng)
        if cfg is not None:
            fb, tb = cfg.sensor_force_bias_n, cfg.sensor_torque_bias_nm
            self.sensor_bias = np.hstack([self.rng.uniform(-fb, fb, (4, 3)), self.rng.uniform(-tb, tb, (4, 3))])
            self.sensor_noise = np.array([cfg.sensor_force_noise_n] * 3 + [cfg.sensor_torque_noise_nm] * 3)
        else:  # no patient: the sensors still have their electrical noise (ATI Mini40 class)
            self.sensor_bias = np.zeros((4, 6))
            self.sensor_noise = np.array([0.05] * 3 + [0.002] * 3)
        self.t = self.clock.now()
        self.seq = 0
        self.tau_motor = np.zeros(7)
        self.tau_patient = np.zeros(7)
        self.enable_override: bool | None = None
        self.faults = _Faults(drive=set())
        self._emg_chunks: list[np.ndarray] = []
        self._emg_per_step = int(round(self.emg.rate_hz * DT_S)) if self.patient is not None else 0
        self._last: Sample | None = None
        self._last_wrench = np.zeros((4, 6))  # the sensors' last published reading (what a hung board repeats)
        self._out = self.world.outputs_view()
        self.world.drive[:7] = self.decoupler.torque
        self._stepped = False
        idx = self.world.frame_index
        self._sensor_frames = np.array([idx[n] for n in model.SENSOR_NAMES] + [idx["handle"], idx["tool"]],
                                       dtype=np.int64)
        self._position = jit.buffer(self.decoupler.position)
        w = self.world
        self._world_args = (DT_S, w._geom, w._parent, w._pose0, w._dyn, w._losses, w._gains, w._straps, w._tool_index,
                            w._gravity, w._links, w._frames, w._axes, w._jac, w._scratch, w._lin, w._tool, w._st,
                            w._work, w._obs, w._dev_frames)
        if self.patient is not None:
            e = self.emg
            self._patient_args = self.patient.step_args(DT_S) + (e.mvc_v, e.hum_v, e.phase, e.rate_hz, e.baseline_v)
        self._emg_rate = self.emg.rate_hz if self.patient is not None else 0.0
        self.closed = False
        self.steps = 0
        self._braked_s = 0.0
        self.commands_lost = False  # the drives' latch on a lost command stream (remote.py)

    # ------------------------------------------------------------------ Device protocol
    def read(self) -> Sample:
        if self.closed:
            raise InputError("device", "is closed", "an open device")
        now = self.clock.now()
        while self.t + DT_S <= now + 1e-9:
            self._step()
        if self.faults.stale and self._last is not None:
            return self._last  # feedback frozen: same seq, same data
        self._last = self._sample()
        return self._last

    def write(self, torque_motor_nm) -> None:
        tau = torque_motor_nm
        if type(tau) is not np.ndarray or tau.dtype != np.float64 or tau.shape != (7,):
            tau = validate.vector(tau, "torque_motor_nm", 7)
        clipped = np.empty(7)
        if not clip_kernel(tau, MOTOR_TORQUE_LIMIT_NM, clipped):
            validate.vector(tau, "torque_motor_nm", 7)  # raises, naming the field and what is allowed
        if not self.commands_lost:  # latched drives refuse torque until reset
            self.tau_motor = clipped
            self.world.drive[7] = clipped

    def set_brakes(self, engaged: bool) -> None:
        self.world.brakes = bool(engaged) or self.commands_lost

    def close(self) -> None:
        self.tau_motor = np.zeros(7)
        self.world.drive[7] = 0.0
        self.world.brakes = True
        self.closed = True

    def command_lost(self) -> None:
        """The drives lost their command stream: zero torque, brakes on, every drive faulted
        until ``reset`` (what a CiA 402 drive does on an RPDO deadline, 0x6007)."""
        self.tau_motor = np.zeros(7)
        self.world.drive[7] = 0.0
        self.world.brakes = True
        self.commands_lost = True

    def reset(self) -> None:
        """The loop's deliberate reset: clears the lost-command latch. Injected faults are
        conditions of the device and stay until ``inject("clear")``."""
        self.commands_lost = False

    # ------------------------------------------------------------------ simulation
    def _joint_torque_from_motors(self) -> np.ndarray:
        tau = self.tau_motor.copy()
        for j in self.faults.drive:
            tau[j] = 0.0  # a faulted drive's power stage is off
        return self.decoupler.torque @ tau

    def _active(self, tau_joint: np.ndarray) -> np.ndarray:
        return np.concatenate([tau_joint, self.tau_patient]) if self.patient is not None else tau_joint

    def _step(self) -> None:
        """One millisecond: the patient's nervous system decides (control every 10 ms, in
        Python), then one compiled call: its muscles and delays, the EMG it makes, and the
        physics of the device and its arm under the motors' and the patient's torques."""
        w = self.world
        plates = w._plates if len(w.plates) == w._plates_n else w._packed_plates()
        if self.patient is not None:
            pt = self.patient
            if pt.enable and w.brakes and pt.segments:  # its arm held: the patient waits (its plan's clock stops)
                self._braked_s += DT_S
                pt.plan_delay_s += DT_S
                if self._braked_s >= GIVE_UP_AFTER_S:
                    pt.give_up(self.t)
            else:
                self._braked_s = 0.0
            pt.prepare(self.t, w.qh, w.vh)
            e = self.emg
            k = self._emg_per_step
            base = self.rng.standard_normal((k, e.n))  # before a new noise block is drawn, as always
            noise = e._noise(k)
            out = np.empty((k, e.n))
            w.substeps = patient_step_kernel(*self._patient_args, base, noise, float(e.sample_index), out, w.q, w.v,
                                             w.drive, w.brakes, plates, *self._world_args)
            e.sample_index += k
            self._emg_chunks.append(out)
        else:
            w.substeps = world_step(DT_S, w.q, w.v, w.drive, w.brakes, w._geom, w._parent, w._pose0, w._dyn,
                                    w._losses, w._gains, w._straps, w._tool_index, plates, *self._world_args[9:])
        self._stepped = True
        if self.patient is not None:
            self.patient.seen_tool_m = self._out.pose("tool")[:3, 3].copy()
            # what paces its reach, read at its next control step (every 10 ms), so set only then
            if self.patient.cfg.comfortable_force_n > 0 and self.t + DT_S >= self.patient.next_control_s:
                sw = self._out.strap_wrench
                self.patient.felt_force_n = float(np.sqrt(sw[:, 0] ** 2 + sw[:, 1] ** 2 + sw[:, 2] ** 2).sum())
        self.t += DT_S
        self.steps += 1

    def _sample(self) -> Sample:
        w = self.world
        out = self._out
        if not self._stepped:  # nothing integrated yet: evaluate the present state once
            out = w.outputs(self._active(self._joint_torque_from_motors()))
        noise = self.rng.standard_normal(31)  # the sensors' (24) then the velocities' (7), in one draw
        wrenches, angle_motor, velocity_motor = np.empty((4, 6)), np.empty(7), np.empty(7)
        readout_kernel(out.strap_wrench, out.contact_force, out.device_frames, self._sensor_frames, self.sensor_bias,
                       self.sensor_noise, noise, self._position, w.q, w.v, _QUANTUM, VELOCITY_NOISE_RADPS, wrenches,
                       angle_motor, velocity_motor)
        if self.faults.nan_sensor is not None:
            wrenches[self.faults.nan_sensor] = np.nan
        if self.faults.saturate_sensor is not None:
            wrenches[self.faults.saturate_sensor] = 1e4
        if self.faults.drift_sensor is not None:  # a sensor lying slowly: no jump, no saturation for seconds
            wrenches[self.faults.drift_sensor, 2] += DRIFT_N_PER_S * (self.t - self.faults.drift_from_s)
        if self.faults.spike_sensor is not None and self.seq % 2:
            wrenches[self.faults.spike_sensor, 2] += SPIKE_N
        if self.faults.stuck is not None:
            wrenches = self.faults.stuck.copy()
        if self.faults.nan_angle is not None:
            angle_motor[self.faults.nan_angle] = np.nan
        self._last_wrench = wrenches
        status = _ENABLED_STATUS.copy()
        if self.commands_lost or self.faults.drive:
            for j in (range(7) if self.commands_lost else self.faults.drive):
                status[j] = DriveState.FAULT | DriveState.VOLTAGE_ENABLED
        chunks = self._emg_chunks
        emg = chunks[0] if len(chunks) == 1 else np.vstack(chunks) if chunks else _NO_EMG
        self._emg_chunks = []
        enable = self.enable_override if self.enable_override is not None else \
            bool(self.patient.enable) if self.patient is not None else False
        self.seq += 1
        return Sample(self.t, self.seq, angle_motor, velocity_motor, wrenches, emg, self._emg_rate, enable, status,
                      w.brakes)

    # ------------------------------------------------------------------ mock-only extras
    def perform(self, moves: list[Move]) -> float:
        """Give the patient a trial; returns the time (device clock, s) it plans to finish."""
        if self.patient is None:
            raise InputError("patient", "is None", "a mock device with a patient")
        return self.patient.perform(moves, self.t, self.world.qh.copy())

    @property
    def plates(self) -> list[Plate]:
        return self.world.plates

    def place_plates(self, holes) -> None:
        """Target plates, one per hole: (point on the face, unit insertion direction), world frame
        (what a protocol's runner sends before its first trial; replaces the plates there were)."""
        plates = []
        for i, hole in enumerate(holes):
            center, axis = hole
            axis = validate.vector(axis, f"holes[{i}].axis", 3)
            n = float(np.linalg.norm(axis))
            if not 0.99 < n < 1.01:
                raise InputError(f"holes[{i}].axis", f"has length {n:.3f}", "a unit vector")
            plates.append(Plate(center=validate.vector(center, f"holes[{i}].center", 3).copy(), axis=axis / n))
        self.world.plates = plates

    def hold_enable(self, held: bool | None) -> None:
        """The engineer's hand on the enable switch of a device with nobody strapped in (True: held,
        False: released; None: the patient's, as before)."""
        self.enable_override = None if held is None else bool(held)

    def inject(self, kind: str, index: int | None = None) -> None:
        """Fault injection: ``drive_fault`` (joint index), ``stale`` (feedback freezes),
        ``nan_wrench`` / ``saturated_wrench`` / ``drifting_wrench`` / ``spiking_wrench`` (sensor
        index; the drift is DRIFT_N_PER_S along the sensor's z axis from now, the spike SPIKE_N on
        every other sample), ``stuck_wrench`` (every sensor frozen at its reading now),
        ``nan_angle`` (joint index), ``clear``."""
        validate.choice(kind, "kind", ("drive_fault", "stale", "nan_wrench", "saturated_wrench", "drifting_wrench",
                                       "spiking_wrench", "stuck_wrench", "nan_angle", "clear"))
        if kind == "drive_fault":
            self.faults.drive.add(int(index))
            self.world.drive[8, int(index)] = 0.0  # its power stage off
        elif kind == "stale":
            self.faults.stale = True
        elif kind == "nan_wrench":
            self.faults.nan_sensor = int(index)
        elif kind == "saturated_wrench":
            self.faults.saturate_sensor = int(index)
        elif kind == "drifting_wrench":
            self.faults.drift_sensor, self.faults.drift_from_s = int(index), self.t
        elif kind == "spiking_wrench":
            self.faults.spike_sensor = int(index)
        elif kind == "stuck_wrench":
            self.faults.stuck = self._last_wrench.copy()
        elif kind == "nan_angle":
            self.faults.nan_angle = int(index)
        else:
            self.faults = _Faults(drive=set())
            self.world.drive[8] = 1.0

    def truth(self) -> dict:
        """Ground truth now: joint states of device and patient, activations, strap forces."""
        w = self.world
        out = self._out if self._stepped else None
        return {
            "t_s": self.t, "q_rad": w.qd.copy(), "v_radps": w.vd.copy(),
            "patient_q_rad": w.qh.copy() if self.patient else None,
            "activation": self.patient.activation.copy() if self.patient else None,
            "strap_force_n": {k: float(np.linalg.norm(out.strap_wrench[i, :3])) for i, k in enumerate(STRAPS)}
            if out is not None and self.patient is not None else {},
        }


_NO_EMG = np.zeros((0, 7))


@jit.kernel_fast
def patient_step_kernel(excitation, activation, dt_over_tau, act_delay, tau_delay, delay_at, tau_extra, q_eq, v_eq,
                        k_intrinsic, b_intrinsic, geometry, mid, work, mvc_v, hum_v, phase, rate_hz, baseline_v,
                        base, noise, emg_start, emg_out, q, v, drive, brakes, plates, dt, geom, parent, pose0, dyn,
                        losses, gains, straps, tool_index, gravity, links, frames, axes, jac, scratch, lin, tool, st,
                        work_w, obs, device_frames) -> int:
    """One millisecond of the mock with its patient, in one call: the patient's torques now
    (``patient_kernels.step_kernel``, into the drive table's row 9), the EMG of its activations
    (``emg.emg_kernel``), then the physics (``physics_kernels.world_step``; returns its substeps)."""
    step_kernel(excitation, activation, dt_over_tau, act_delay, tau_delay, delay_at, tau_extra, q_eq, v_eq,
                k_intrinsic, b_intrinsic, q[7:], v[7:], geometry, mid, work, drive[9])
    emg_kernel(mvc_v, activation, noise, hum_v, phase, emg_start, rate_hz, baseline_v, base, emg_out)
    return world_step(dt, q, v, drive, brakes, geom, parent, pose0, dyn, losses, gains, straps, tool_index, plates,
                      gravity, links, frames, axes, jac, scratch, lin, tool, st, work_w, obs, device_frames)


@jit.kernel
def readout_kernel(strap_wrench, contact_force, device_frames, frames, bias, noise_scale, noise, position, q, v,
                   quantum, velocity_noise, wrenches, angle, velocity) -> None:
    """``sensor_kernel`` and ``encoder_kernel`` in one call."""
    sensor_kernel(strap_wrench, contact_force, device_frames, frames, bias, noise_scale, noise, wrenches)
    encoder_kernel(position, q, v, quantum, velocity_noise, noise, angle, velocity)


@jit.kernel
def clip_kernel(x, limit, out) -> bool:
    """out = x clipped to +-limit; False if x holds a NaN or an infinity."""
    ok = True
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            ok = False
        out[i] = min(max(x[i], -limit[i]), limit[i])
    return ok


@jit.kernel
def sensor_kernel(strap_wrench, contact_force, device_frames, frames, bias, noise_scale, noise, out) -> None:
    """What the four force/torque sensors read (4, 6) [f; tau], each in its own frame: the
    cuffs' strap wrenches at the sensor origins, the grip's (which acts at the handle) and the
    plate's force (at the tool point) moved to their sensors' origins (tau += r x f), rotated by
    R^T, plus the bias and the noise (``noise[:24]``, unit normal). ``frames``: the indices of
    upper, forearm, handle and tip sensor, the handle and the tool in ``device_frames``."""
    for k in range(4):
        f0 = f1 = f2 = t0 = t1 = t2 = 0.0
        if k < 3:
            f0, f1, f2 = strap_wrench[k, 0], strap_wrench[k, 1], strap_wrench[k, 2]
            t0, t1, t2 = strap_wrench[k, 3], strap_wrench[k, 4], strap_wrench[k, 5]
        else:
            f0, f1, f2 = contact_force[0], contact_force[1], contact_force[2]
        if k >= 2:  # the force acts at the handle (grip) or the tool point (plate)
            at = device_frames[frames[4] if k == 2 else frames[5]]
            sen = device_frames[frames[k]]
            r0, r1, r2 = at[0, 3] - sen[0, 3], at[1, 3] - sen[1, 3], at[2, 3] - sen[2, 3]
            t0 += r1 * f2 - r2 * f1
            t1 += r2 * f0 - r0 * f2
            t2 += r0 * f1 - r1 * f0
        rot = device_frames[frames[k]]
        for a in range(3):
            fa = rot[0, a] * f0 + rot[1, a] * f1 + rot[2, a] * f2
            ta = rot[0, a] * t0 + rot[1, a] * t1 + rot[2, a] * t2
            out[k, a] = fa + (bias[k, a] + noise_scale[a] * noise[6 * k + a])
            out[k, 3 + a] = ta + (bias[k, 3 + a] + noise_scale[3 + a] * noise[6 * k + 3 + a])


@jit.kernel
def encoder_kernel(position, q, v, quantum, velocity_noise, noise, angle_out, velocity_out) -> None:
    """Motor angles theta_M = D^P theta_J quantised to the encoder's counts, and motor velocities
    with noise (``noise[24:31]``)."""
    for i in range(7):
        a = 0.0
        w = 0.0
        for j in range(7):
            a += position[i, j] * q[j]
            w += position[i, j] * v[j]
        angle_out[i] = np.rint(a / quantum) * quantum
        velocity_out[i] = w + velocity_noise * noise[24 + i]


def wall_clock_mock(**kwargs) -> MockDevice:
    """A mock that runs in real time (for demos): the same device on a ``WallClock``."""
    return MockDevice(clock=WallClock(), **kwargs)


__all__ += ["wall_clock_mock", "STRAPS"]


@jit.warms
def _warm() -> None:
    """Compile the mock's kernels (physics, patient, muscles, EMG, sensors) on a short run."""
    dev = MockDevice("p01_mild", clock=SimClock())
    dev.set_brakes(False)
    for _ in range(12):
        dev.clock.advance(DT_S)
        dev.write(np.zeros(7))
        dev.read()
