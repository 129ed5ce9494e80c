"""The estimate stage of the tick (DESIGN.md, "One tick, as data"): from one arm's device sample
to everything a treatment mode reads, in a preallocated workspace (``Estimate``).

In order, for one arm:
- the sample, validated once here: motor angles and velocities finite, wrenches finite (the
  supervisor reads the flags instead of checking again);
- joint angles and velocities from the motor's through the cable coupling, theta_J = (D^P)^-1
  theta_M (eq. 3.1-3.9);
- every link and sensor frame and the sensors' Jacobians (``controller.frames``, eq. 2.4, 4.25-4.29);
- the tare: at each press of the enable switch, the offset becomes the mean raw reading of the
  still, braked device over the last ``REST_TAU_S`` (so a sensor's bias never enters a mode's
  integrators or a trial's metrics; ``auto_tare``);
- the wrenches minus the tare offset, in the sensor frames and rotated into the world frame,
  each about its sensor's origin (eq. 4.1-4.5: the sensors' rotations R_k from the frames);
- the gravity torque of the arm's model (``controller.gravity``, section 1.5.2);
- the measured swivel angle (eq. 1.10, ``controller.swivel``; NaN at a straight elbow);
- the EMG envelopes of the raw block (section 6.1.1 steps 1-5, ``controller.emg.activation``),
  whose filter state carries over from tick to tick;
- the enable switch and its edges (pressed, released this tick) and the brakes.

The estimator's state (the tare offset, the EMG filters) belongs to the estimate, not to a mode:
it survives mode and gain changes.
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
from controller.emg import activation as emg_activation
from controller.emg.activation import envelope_last_kernel
from controller.frames import FrameSet, frames_kernel
from controller.model import GRAVITY_MPS2, N_JOINTS, SENSOR_NAMES, Arm
from controller.gravity import gravity_torque
from controller.swivel import swivel_kernel

N_SENSORS = len(SENSOR_NAMES)
REST_TAU_S = 0.2  # the still device's mean reading: a running mean, then this time constant
REST_MIN_TICKS = 50  # fewer braked ticks before a press: no automatic tare (the last one stays)
_NO_EMG = np.zeros((0, 1))


@jit.kernel
def ingest_kernel(position_inv, angle_motor, velocity_motor, wrench_raw, tare, q, qd, wrench, rest, rest_alpha) -> int:
    """q = P^-1 theta_M, qd = P^-1 dtheta_M, wrench = raw - tare; with ``rest_alpha`` > 0 (the
    device braked, still) the raw wrench's running mean ``rest`` moves toward it by that
    fraction. Returns bit 1 if an angle or velocity is not finite, bit 2 if a wrench is not
    finite (then nothing is written)."""
    bad = 0
    for i in range(angle_motor.shape[0]):
        if not (math.isfinite(angle_motor[i]) and math.isfinite(velocity_motor[i])):
            bad |= 1
    for i in range(wrench_raw.shape[0]):
        for j in range(wrench_raw.shape[1]):
            if not math.isfinite(wrench_raw[i, j]):
                bad |= 2
    if bad & 1 == 0:
        n = q.shape[0]
        for i in range(n):
            a = 0.0
            v = 0.0
            for j in range(n):
                a += position_inv[i, j] * angle_motor[j]
                v += position_inv[i, j] * velocity_motor[j]
            q[i] = a
            qd[i] = v
    if bad & 2 == 0:
        for i in range(wrench_raw.shape[0]):
            for j in range(wrench_raw.shape[1]):
                wrench[i, j] = wrench_raw[i, j] - tare[i, j]
                if rest_alpha > 0.0:
                    rest[i, j] += rest_alpha * (wrench_raw[i, j] - rest[i, j])
    return bad


@jit.kernel
def world_kernel(links, frames, axes_world, sensor_index, tool_index, wrench, params, gravity, wrench_world,
                 tau_gravity, points) -> float:
    """Wrenches into the world frame (eq. 4.1-4.5), the gravity torque (section 1.5.2; as
    ``controller.gravity.gravity_kernel``), the elbow, wrist and tool points (3, 3); returns the
    swivel angle of eq. 1.10 with joint 1's axis as reference (NaN where undefined)."""
    for k in range(sensor_index.shape[0]):
        r = frames[sensor_index[k]]
        for i in range(3):
            wrench_world[k, i] = r[i, 0] * wrench[k, 0] + r[i, 1] * wrench[k, 1] + r[i, 2] * wrench[k, 2]
            wrench_world[k, 3 + i] = r[i, 0] * wrench[k, 3] + r[i, 1] * wrench[k, 4] + r[i, 2] * wrench[k, 5]
    gravity_torque(links, axes_world, params, gravity, tau_gravity)
    tool = frames[tool_index]
    for i in range(3):
        points[0, i] = links[3, i, 3]  # elbow: on joint 4's axis
        points[1, i] = links[4, i, 3]  # wrist: on joints 5-7's axes
        points[2, i] = tool[i, 3]
    return swivel_kernel(links[0, 0, 3], links[0, 1, 3], links[0, 2, 3], points[0, 0], points[0, 1], points[0, 2],
                         points[1, 0], points[1, 1], points[1, 2], axes_world[0, 0], axes_world[0, 1], axes_world[0, 2])


@jit.kernel
def estimate_kernel(position_inv, angle_motor, velocity_motor, wrench_raw, tare, q, qd, wrench, axes, points,
                    frame_parent, frame_pose0, links, frames, axes_world, jac, sensor_index, tool_index, params,
                    gravity, wrench_world, tau_gravity, points_out, emg_block, emg_pre, emg_post, emg_zi_pre,
                    emg_zi_post, emg_inv_mvc, emg_last, rest, rest_alpha, result) -> None:
    """The stage in one call: ``ingest_kernel``, then (with finite angles) ``frames_kernel`` at q,
    then ``world_kernel``, then the EMG envelope of the block (``envelope_last_kernel``; a block
    with another number of channels is left out). result (2,): the finiteness bits, the swivel."""
    bad = ingest_kernel(position_inv, angle_motor, velocity_motor, wrench_raw, tare, q, qd, wrench, rest, rest_alpha)
    if bad & 1 == 0:
        frames_kernel(axes, points, frame_parent, frame_pose0, q, links, frames, axes_world, jac)
    result[0] = bad
    result[1] = world_kernel(links, frames, axes_world, sensor_index, tool_index, wrench, params, gravity,
                             wrench_world, tau_gravity, points_out)
    if emg_block.shape[0] > 0 and emg_block.shape[1] == emg_last.shape[0]:
        envelope_last_kernel(emg_pre, emg_post, emg_zi_pre, emg_zi_post, emg_block, emg_inv_mvc, emg_last)


class Estimate:
    """One arm's estimate at the current tick (read by the mode, the joint control, the safety
    supervisor and the record). Arrays are owned here and overwritten each tick; a mode reads them
    and keeps copies of what it needs beyond the tick."""

    def __init__(self, a: Arm, gravity_params: np.ndarray, position_inv: np.ndarray, emg_channels: int = 7,
                 emg_rate_hz: float = 2000.0, buffers: dict | None = None, auto_tare: bool = True):
        """``buffers``: arrays to use for q, qd (7,), wrench_sensor (4, 6) and points (3, 3)
        instead of its own (the loop passes views of its record row)."""
        b = buffers or {}
        self.arm = a
        self.frames = FrameSet(a)
        self.sensor_index = np.array([self.frames.c.index[n] for n in SENSOR_NAMES], dtype=np.int64)
        self.tool_index = self.frames.c.index["tool"]
        self.gravity_params = jit.buffer(gravity_params)
        self.gravity_vector = np.array([0.0, 0.0, -GRAVITY_MPS2])
        self.position_inv = jit.buffer(position_inv)
        self.t_s = 0.0
        self.dt_s = 0.001
        self.q = b.get("q", np.zeros(N_JOINTS))
        self.qd = b.get("qd", np.zeros(N_JOINTS))
        self.wrench_sensor = b.get("wrench_sensor", np.zeros((N_SENSORS, 6)))  # tared, each sensor's frame [f; tau]
        self.wrench_world = np.zeros((N_SENSORS, 6))  # the same, world frame, about each sensor's origin
        self.tare = np.zeros((N_SENSORS, 6))
        self.auto_tare = auto_tare
        self.rest = np.zeros((N_SENSORS, 6))  # the braked device's mean raw reading
        self._rest_ticks = 0
        self.tared = False  # the tare was taken at this tick's press
        self.tau_gravity = np.zeros(N_JOINTS)
        self.points = b.get("points", np.zeros((3, 3)))  # elbow, wrist, tool (m, world)
        for name, arr in (("q", self.q), ("qd", self.qd), ("wrench_sensor", self.wrench_sensor), ("points", self.points)):
            if not arr.flags.c_contiguous or arr.dtype != np.float64:
                raise ValueError(f"Estimate buffer {name}: a C-contiguous float64 array is needed")
            arr[...] = 0.0
        self.swivel_rad = math.nan
        self.angles_finite = True
        self.wrenches_finite = True
        self.enable = False
        self.pressed = False  # the enable switch went down this tick
        self.released = False
        self.brakes = True
        self.emg = emg_activation.Envelope(emg_rate_hz, emg_channels)
        self._result = np.zeros(2)
        # on a two-arm device (set by the loop's core): the other arm's estimate of the same tick,
        # whether this is the patient's affected arm, and this arm's shoulder in the trunk frame
        self.peer: Estimate | None = None
        self.affected = True
        self.shoulder_in_trunk_m = np.zeros(3)

    @property
    def elbow(self) -> np.ndarray:
        return self.points[0]

    @property
    def wrist(self) -> np.ndarray:
        return self.points[1]

    @property
    def tool(self) -> np.ndarray:
        return self.points[2]

    def jacobian(self, sensor: str) -> np.ndarray:
        """The 6 x 7 Jacobian of a sensor (or the handle, the tool) origin, world frame."""
        return self.frames.jacobian(sensor)

    def update(self, sample, dt_s: float) -> None:
        """The whole stage for one sample (``server.devices.base.Sample``)."""
        self.t_s, self.dt_s = sample.t_s, dt_s
        if sample.angle_motor_rad.shape != (N_JOINTS,) or sample.wrenches_in_sensor.shape != (N_SENSORS, 6):
            raise ValueError(f"a device sample has angles {sample.angle_motor_rad.shape} and wrenches "
                             f"{sample.wrenches_in_sensor.shape}: (7,) and (4, 6) are needed")
        fs, c, r, e = self.frames, self.frames.c, self._result, self.emg
        block = sample.emg_v
        if block.ndim != 2:
            block = _NO_EMG
        enable = bool(sample.enable)
        pressed = enable and not self.enable
        self.tared = pressed and self.auto_tare and self._rest_ticks >= REST_MIN_TICKS
        if self.tared:
            self.tare[:] = self.rest
        braked = self.brakes and bool(sample.brakes_engaged) and not enable
        self._rest_ticks = self._rest_ticks + 1 if braked else 0
        alpha = max(1.0 / self._rest_ticks, dt_s / REST_TAU_S) if braked else 0.0
        estimate_kernel(self.position_inv, sample.angle_motor_rad, sample.velocity_motor_radps,
                        sample.wrenches_in_sensor, self.tare, self.q, self.qd, self.wrench_sensor, c.axes, c.points,
                        c.parent, c.pose0, fs.links, fs.frames, fs.axes, fs.jac, self.sensor_index, self.tool_index,
                        self.gravity_params, self.gravity_vector, self.wrench_world, self.tau_gravity, self.points,
                        block, e.pre, e.post, e.zi_pre, e.zi_post, e.inv_mvc, e.last, self.rest, alpha, r)
        bad = int(r[0])
        self.angles_finite, self.wrenches_finite = not bad & 1, not bad & 2
        if bad & 2:
            self._rest_ticks = 0  # a reading that is not finite spoils the mean: start it again
        self.swivel_rad = r[1]
        self.pressed, self.released = pressed, self.enable and not enable
        self.enable, self.brakes = enable, bool(sample.brakes_engaged)

    def set_tare(self, wrench_raw: np.ndarray) -> None:
        """The raw reading of a still, untouched device becomes the offset (finite only)."""
        self.tare[:] = wrench_raw


@jit.warms
def _warm() -> None:
    from types import SimpleNamespace

    from controller.decoupling import Decoupler
    from controller.gravity import table_parameters
    from controller.model import arm

    a = arm("right")
    est = Estimate(a, table_parameters(a), Decoupler(a).position_inv)
    z = np.zeros(N_JOINTS)
    est.update(SimpleNamespace(t_s=0.0, angle_motor_rad=z, velocity_motor_radps=z, enable=False, brakes_engaged=True,
                               wrenches_in_sensor=np.zeros((N_SENSORS, 6)), emg_v=np.zeros((2, 7))), 0.001)
