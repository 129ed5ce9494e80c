"""The mock device: a simulated EXO-UL7 with a virtual patient strapped in (docs/mock-device.md).

It implements the ``Device`` protocol on simulated or wall time: each ``read`` integrates the
physics up to the clock's present in 1 ms steps, holding the last motor torques written.
Everything the real device would report comes out in the real device's units and frames: motor
angles through the cable coupling and encoder quantisation, wrenches in the sensor frames with
noise and bias, raw EMG volts, the patient's enable switch, CiA 402 statuswords.

Mock-only extras, for tests and demos: ``perform`` (give the patient a trial to do),
``plates`` (target plates the tip can touch), ``inject`` (faults), ``truth`` (ground truth).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller import model, validate
from controller.decoupling import Decoupler
from controller.errors import InputError
from server.devices.clock import SimClock, WallClock
from server.devices.base import DriveState, Sample
from server.sim import config as patient_config
from server.sim.emg import EmgSynth
from server.sim.patient import GIVE_UP_AFTER_S, REST_Q_RAD, Move, VirtualPatient
from server.sim.physics import STRAPS, DeviceParams, Outputs, Plate, World

MOTOR_TORQUE_LIMIT_NM = np.array([2.5, 2.5, 1.5, 1.0, 0.15, 0.1, 0.1])
ENCODER_COUNTS_PER_REV = 4096  # 1024-line encoder, quadrature
VELOCITY_NOISE_RADPS = 0.002
DT_S = 0.001
_ENABLED_STATUS = np.full(7, DriveState.ENABLED_WORD, dtype=np.uint16)

__all__ = ["MockDevice", "Move", "Plate", "DeviceParams", "MOTOR_TORQUE_LIMIT_NM"]


@dataclass
class _Faults:
    drive: set
    stale: bool = False
    nan_sensor: int | None = None
    saturate_sensor: int | None = None


class MockDevice:
    """Simulated EXO-UL7. ``patient``: a shipped name (``p01_mild``), a TOML path, a
    ``PatientConfig``, or None for the device alone. ``clock``: SimClock (default) or WallClock."""

    def __init__(self, patient="p01_mild", side: str | None = None, clock=None, seed: int | None = None,
                 params: DeviceParams | None = None, start_q=None, arm: model.Arm | None = None):
        cfg = patient_config.load(patient) if isinstance(patient, str) else patient
        if cfg is not None and side is not None and side != cfg.side:
            raise InputError("side", f"is {side!r} but patient {cfg.id} uses the {cfg.side} arm", repr(cfg.side))
        side = cfg.side if cfg is not None else (side or "right")
        self.side = side
        self.arm = arm or model.arm(side)
        self.decoupler = Decoupler(self.arm)
        self.clock = clock if clock is not None else SimClock()
        self.params = params or DeviceParams()
        self.rng = np.random.default_rng(seed if seed is not None else (cfg.seed if cfg else 0))
        self.cfg = cfg
        self.patient = VirtualPatient(cfg, self.arm, self.rng) if cfg is not None else None
        strap = None
        if cfg is not None:
            cuff = (cfg.strap_stiffness_n_per_m, cfg.strap_damping_ns_per_m, cfg.strap_rot_stiffness_nm_per_rad,
                    cfg.strap_rot_damping_nms_per_rad)
            grip = (cfg.grip_stiffness_n_per_m, cfg.strap_damping_ns_per_m, cfg.grip_rot_stiffness_nm_per_rad,
                    cfg.strap_rot_damping_nms_per_rad)
            strap = {"upper_sensor": cuff, "forearm_sensor": cuff, "handle": grip}
        self.world = World(self.arm, self.params, self.patient.body(strap) if self.patient else None)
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
        self._last: Sample | None = None
        self._last_outputs: Outputs | None = None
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
        tau = validate.vector(torque_motor_nm, "torque_motor_nm", 7)
        if not self.commands_lost:  # latched drives refuse torque until reset
            self.tau_motor = np.clip(tau, -MOTOR_TORQUE_LIMIT_NM, MOTOR_TORQUE_LIMIT_NM)

    def set_brakes(self, engaged: bool) -> None:
        self.world.brakes = bool(engaged) or self.commands_lost

    def close(self) -> None:
        self.tau_motor = np.zeros(7)
        self.world.brakes = True
        self.closed = True

    def command_lost(self) -> None:
        """The drives lost their command stream: zero torque, brakes on, every drive faulted
        until ``reset`` (what a CiA 402 drive does on an RPDO deadline, 0x6007)."""
        self.tau_motor = np.zeros(7)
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
        w = self.world
        tau_joint = self._joint_torque_from_motors()
        if self.patient is not None:
            pt = self.patient
            if pt.enable and w.brakes and pt.segments:
                self._braked_s += DT_S
                if self._braked_s >= GIVE_UP_AFTER_S:
                    pt.give_up(self.t)
            else:
                self._braked_s = 0.0
            self.tau_patient = pt.step(self.t, DT_S, w.qh.copy(), w.vh.copy())
            k = int(round(self.emg.rate_hz * DT_S))
            self._emg_chunks.append(self.emg.samples(self.patient.activation, k))
        out = Outputs()
        w.step(DT_S, self._active(tau_joint), out)
        self._last_outputs = out
        if self.patient is not None:
            self.patient.seen_tool_m = out.device_pose["tool"][:3, 3]
        self.t += DT_S
        self.steps += 1

    def _sample(self) -> Sample:
        w = self.world
        out = self._last_outputs
        if out is None:  # nothing integrated yet: evaluate the present state once
            out = w.outputs(self._active(self._joint_torque_from_motors()))
            self._last_outputs = out
        # world-frame force and torque at each sensor's origin, then into the sensor frames
        pose = out.device_pose
        fw = np.zeros((4, 3, 2))  # [sensor, axis, force | torque]
        for k, strap in ((0, "upper_sensor"), (1, "forearm_sensor"), (2, "handle")):
            wr = out.strap_wrench.get(strap)
            if wr is not None:
                fw[k, :, 0], fw[k, :, 1] = wr[:3], wr[3:]
        fw[3, :, 0] = out.contact_force
        # the handle's grip wrench acts at the handle, the plate's force at the tool point
        fw[2, :, 1] += _cross3(pose["handle"][:3, 3] - pose["handle_sensor"][:3, 3], fw[2, :, 0])
        fw[3, :, 1] = _cross3(pose["tool"][:3, 3] - pose["tip_sensor"][:3, 3], fw[3, :, 0])
        rot_t = np.array([pose[name][:3, :3].T for name in model.SENSOR_NAMES])
        wrenches = (rot_t @ fw).transpose(0, 2, 1).reshape(4, 6)
        wrenches += self.sensor_bias + self.sensor_noise * self.rng.standard_normal((4, 6))
        if self.faults.nan_sensor is not None:
            wrenches[self.faults.nan_sensor] = np.nan
        if self.faults.saturate_sensor is not None:
            wrenches[self.faults.saturate_sensor] = 1e4
        angle_motor = self.decoupler.position @ w.qd
        quantum = 2 * math.pi / ENCODER_COUNTS_PER_REV
        angle_motor = np.round(angle_motor / quantum) * quantum
        velocity_motor = self.decoupler.position @ w.vd + VELOCITY_NOISE_RADPS * self.rng.standard_normal(7)
        status = _ENABLED_STATUS.copy()
        for j in (range(7) if self.commands_lost else self.faults.drive):
            status[j] = DriveState.FAULT | DriveState.VOLTAGE_ENABLED
        chunks = self._emg_chunks
        emg = chunks[0] if len(chunks) == 1 else np.vstack(chunks) if chunks else np.zeros((0, 7))
        self._emg_chunks = []
        enable = self.enable_override if self.enable_override is not None else \
            bool(self.patient.enable) if self.patient is not None else False
        self.seq += 1
        return Sample(t_s=self.t, seq=self.seq, angle_motor_rad=angle_motor, velocity_motor_radps=velocity_motor,
                      wrenches_in_sensor=wrenches, emg_v=emg, emg_rate_hz=self.emg.rate_hz if self.patient else 0.0,
                      enable=enable, drive_status=status, brakes_engaged=w.brakes)

    # ------------------------------------------------------------------ mock-only extras
    def perform(self, moves: list[Move]) -> float:
        """Give the patient a trial; returns the time (device clock, s) it plans to finish."""
        if self.patient is None:
            raise InputError("patient", "is None", "a mock device with a patient")
        return self.patient.perform(moves, self.t, self.world.qh.copy())

    @property
    def plates(self) -> list[Plate]:
        return self.world.plates

    def inject(self, kind: str, index: int | None = None) -> None:
        """Fault injection: ``drive_fault`` (joint index), ``stale`` (feedback freezes),
        ``nan_wrench`` / ``saturated_wrench`` (sensor index), ``clear``."""
        validate.choice(kind, "kind", ("drive_fault", "stale", "nan_wrench", "saturated_wrench", "clear"))
        if kind == "drive_fault":
            self.faults.drive.add(int(index))
        elif kind == "stale":
            self.faults.stale = True
        elif kind == "nan_wrench":
            self.faults.nan_sensor = int(index)
        elif kind == "saturated_wrench":
            self.faults.saturate_sensor = int(index)
        else:
            self.faults = _Faults(drive=set())

    def truth(self) -> dict:
        """Ground truth now: joint states of device and patient, activations, strap forces."""
        w = self.world
        out = self._last_outputs
        return {
            "t_s": self.t, "q_rad": w.qd.copy(), "v_radps": w.vd.copy(),
            "patient_q_rad": w.qh.copy() if self.patient else None,
            "activation": self.patient.activation.copy() if self.patient else None,
            "strap_force_n": {k: float(np.linalg.norm(v[:3])) for k, v in out.strap_wrench.items()} if out else {},
        }


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def wall_clock_mock(**kwargs) -> MockDevice:
    """A mock that runs in real time (for demos): the same device on a ``WallClock``."""
    return MockDevice(clock=WallClock(), **kwargs)


__all__ += ["wall_clock_mock", "STRAPS"]
