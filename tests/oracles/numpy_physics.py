"""ORACLE, test-only: the mock's physics as it was in numpy and Pinocchio on 2026-12-21, before the
compiled kernels of ``server/sim/physics_kernels.py``. Kept verbatim (but this note) so that the kernels
are checked against it on random states (tests/server/test_physics_kernels.py); nothing outside
the tests imports it.

Rigid-body physics of the mock: the exoskeleton and the patient's arm, coupled by straps.

Both are chains of one Pinocchio model (articulated-body forward dynamics, ``pin.aba``): the
device from its exported URDF with the motors' reflected rotor inertia as armature, the patient
from its own arm (``patient.py``). Forces on the device: motor torques through the cables (the caller passes
D^tau tau_M), viscous and Coulomb joint friction (Coulomb smoothed by tanh over
``coulomb_eps_radps``, a few mrad/s), hard stops (spring-damper past each joint limit), the straps and the tip's
contact with a target plate. Brakes, when engaged, hold the device still.

Straps: the upper-arm and forearm cuffs and the handle grip are 6-D spring-dampers between a
frame on the device and one on the patient (a two-point spring: translation K (p_h - p_d) +
D (v_h - v_d) on the device's point and its opposite on the patient's; rotation
K_r vee(R - R^T) / 2 + D_r (w_h - w_d) with R = R_h R_d^T, the torque of the potential
K_r (3 - tr R) / 2, i.e. K_r sin(angle) about the axis); equal and opposite, so momentum is
conserved. Their wrenches on the device are what the force/torque sensors read.

Integration: classic RK4 with the strap and contact geometry linearised about the start of each
(sub)step (the geometry moves < 1e-6 m within one, the dynamics are evaluated exactly at every
stage), with the 1 ms step split into n substeps, n = ceil(max |v| dt / 0.01 rad)
(1 in ordinary motion, more when something spins fast): without friction and damping the free
device keeps its energy within 0.05 % over 10 s (tests/server/test_mock_device.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from controller.gravity import pinocchio_model
from controller.model import Arm
from server.sim.contact import Plate

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
STRAPS = ("upper_sensor", "forearm_sensor", "handle")
MAX_SUBSTEPS = 64
SUBSTEP_ANGLE_RAD = 0.01


@dataclass(frozen=True)
class DeviceParams:
    """The simulated exoskeleton's non-ideal parts (configuration; values are estimates)."""

    friction_viscous_nms: tuple = (0.10, 0.10, 0.05, 0.05, 0.02, 0.01, 0.01)
    friction_coulomb_nm: tuple = (0.40, 0.40, 0.20, 0.20, 0.08, 0.04, 0.04)
    # Coulomb friction is smoothed as c tanh(v / eps): below eps it acts like a stiff viscous
    # term (c / eps), which stands in for stiction; eps is as small as RK4 at 1 ms allows per joint.
    coulomb_eps_radps: tuple = (0.005, 0.005, 0.005, 0.005, 0.01, 0.02, 0.02)
    stop_stiffness_nm_per_rad: tuple = (2000.0, 2000.0, 800.0, 800.0, 300.0, 150.0, 150.0)
    stop_damping_nms_per_rad: tuple = (20.0, 20.0, 8.0, 8.0, 2.0, 0.5, 0.5)
    # Reflected rotor inertia (kg m^2): Maxon rotor inertia x (D^P column norm)^2, rounded.
    armature_kgm2: tuple = (2.0e-3, 2.0e-3, 1.2e-3, 2.5e-3, 1.0e-3, 3.0e-4, 3.0e-4)

    def without_losses(self) -> DeviceParams:
        """No friction and no damping anywhere: for the energy check."""
        zero = (0.0,) * 7
        return DeviceParams(friction_viscous_nms=zero, friction_coulomb_nm=zero,
                            coulomb_eps_radps=self.coulomb_eps_radps,
                            stop_stiffness_nm_per_rad=self.stop_stiffness_nm_per_rad,
                            stop_damping_nms_per_rad=zero, armature_kgm2=self.armature_kgm2)


def plate_force(plate: Plate, tip: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Contact force on the peg tip (world frame, N) of one plate (the product's ``Plate`` holds
    its geometry; this is the force law written out in numpy, the compiled kernel's oracle)."""
    rel = tip - plate.center
    depth = float(rel @ plate.axis)
    if depth <= 0.0 or depth > plate.thickness_m:
        return np.zeros(3)
    radial = rel - depth * plate.axis
    r = math.sqrt(float(radial @ radial))
    if r > plate.half_size_m:
        return np.zeros(3)
    vn = float(velocity @ plate.axis)
    if r > plate.hole_radius_m:  # on the face: pushed back out
        return -(plate.stiffness_n_per_m * depth + plate.damping_ns_per_m * max(vn, 0.0)) * plate.axis
    f = np.zeros(3)
    if depth > plate.hole_depth_m:  # the bottom of the hole
        f -= (plate.stiffness_n_per_m * (depth - plate.hole_depth_m) + plate.damping_ns_per_m * max(vn, 0.0)) * plate.axis
    wall = plate.hole_radius_m * 0.6  # the peg's radius: the tip point meets the wall here
    if r > wall:
        f -= plate.stiffness_n_per_m * (r - wall) * radial / r
    return f


@dataclass
class Outputs:
    """Wrenches on the device (world frame, at each frame's origin) after a step."""

    strap_wrench: dict = field(default_factory=dict)  # name -> (6,) [f; tau]
    contact_force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    patient_external_nm: np.ndarray = field(default_factory=lambda: np.zeros(7))
    device_pose: dict = field(default_factory=dict)  # name -> 4x4 world pose of device frames


_VEE_PLUS = [7, 2, 3]  # (R21, R02, R10) of a flat 3x3: vee of a skew-symmetric matrix


@dataclass(frozen=True)
class PatientBody:
    """What the physics needs of the patient's arm: its Pinocchio model (frames named as the
    device's, prefixed ``patient_``), joint limits and passive joint properties, strap gains."""

    model: pin.Model
    limits_rad: np.ndarray  # (7, 2)
    damping_nms: np.ndarray  # (7,)
    limit_stiffness_nm_per_rad: float
    strap: dict  # strap name -> (K, D, K_rot, D_rot)


class World:
    """The device and, if given, the patient's arm, as one Pinocchio model with two chains (their
    mass matrix is block diagonal; they meet only through the straps), with its state and
    one-step integrator. State: q, v = [device joints 1-7, patient joints 1-7]."""

    def __init__(self, arm: Arm, params: DeviceParams, patient: PatientBody | None = None):
        self.arm = arm
        self.params = params
        dm = pinocchio_model(arm)
        dm.armature = np.array(params.armature_kgm2)
        names = STRAPS + ("tool", "handle_sensor", "tip_sensor")
        if patient is not None:
            m = pin.appendModel(dm, patient.model, 0, pin.SE3.Identity())
            m.armature = np.concatenate([params.armature_kgm2, np.zeros(7)])
            names = names + tuple("patient_" + s for s in STRAPS)
        else:
            m = dm
        m.gravity.linear = dm.gravity.linear
        self.model, self.data = m, m.createData()
        self.n = m.nv
        self.frame_names = names
        self.frame_ids = [m.getFrameId(f) for f in names]
        lo, hi = arm.joint_limits_rad[:, 0], arm.joint_limits_rad[:, 1]
        b, c = np.array(params.friction_viscous_nms), np.array(params.friction_coulomb_nm)
        k, d = np.array(params.stop_stiffness_nm_per_rad), np.array(params.stop_damping_nms_per_rad)
        if patient is not None:
            lo = np.concatenate([lo, patient.limits_rad[:, 0]])
            hi = np.concatenate([hi, patient.limits_rad[:, 1]])
            b = np.concatenate([b, patient.damping_nms])
            c = np.concatenate([c, np.zeros(7)])
            k = np.concatenate([k, np.full(7, patient.limit_stiffness_nm_per_rad)])
            d = np.concatenate([d, np.zeros(7)])
            gains = np.array([patient.strap[s] for s in STRAPS])  # (3, 6): K, D, K_rot, D_rot, K_along, K_rot_along
            # per strap: the stiffness in the device's strap frame, diagonal (x, y across the
            # limb, z along it), for translation then rotation; the damping is the same every way
            self._k_local = gains[:, [0, 0, 4, 2, 2, 5]]
            self._d18 = np.repeat(gains[:, [1, 3]], 3, axis=1).ravel()
        self.lo, self.hi, self.b, self.c, self.k_stop, self.d_stop = lo, hi, b, c, k, d
        inv_eps = 1.0 / np.array(params.coulomb_eps_radps)
        self._inv_eps = np.concatenate([inv_eps, np.ones(7)]) if patient is not None else inv_eps
        self.has_patient = patient is not None
        self.plates: list[Plate] = []
        self.q = np.zeros(self.n)
        self.v = np.zeros(self.n)
        self.brakes = True
        self.substeps = 1

    @property
    def qd(self):
        return self.q[:7]

    @property
    def vd(self):
        return self.v[:7]

    @property
    def qh(self):
        return self.q[7:]

    @property
    def vh(self):
        return self.v[7:]

    # ------------------------------------------------------------------ forces
    def joint_losses(self, q, v):
        """Friction (device), passive damping (patient) and end stops, for every joint."""
        pen = q - np.minimum(np.maximum(q, self.lo), self.hi)  # past a limit, else 0
        tau = self.b * v
        tau += self.c * np.tanh(v * self._inv_eps)
        if pen.any():
            tau += self.k_stop * pen + np.where(pen != 0.0, self.d_stop * v, 0.0)
        return -tau

    def _kinematics(self, q):
        """Strap and tool kinematics at q: what a step linearises about. (Frame placements one by
        one: indexing ``data.oMf`` from Python costs more than computing a placement.)"""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)
        ids = self.frame_ids
        poses = [pin.updateFramePlacement(m, d, i).homogeneous for i in ids]
        kin = {"q": q.copy(), "poses": poses}
        if self.has_patient:
            sel = (0, 1, 2, 6, 7, 8)  # the straps' frames on the device, then on the patient
            jac = np.array([pin.getFrameJacobian(m, d, ids[i], LWA) for i in sel])
            pose = np.array([poses[i] for i in sel])
            # x = [dp; vee(R - R^T) / 2] per strap, stacked (18,); dx/dq = J_h - J_d, the
            # patient's frame relative to the device's (the rotation part to first order)
            jrel = (jac[3:] - jac[:3]).reshape(18, self.n)
            rel = pose[3:, :3, :3] @ pose[:3, :3, :3].transpose(0, 2, 1)
            skew = (rel - rel.transpose(0, 2, 1)).reshape(3, 9)
            x0 = np.empty((3, 6))
            x0[:, :3] = pose[3:, :3, 3] - pose[:3, :3, 3]
            x0[:, 3:] = 0.5 * skew[:, _VEE_PLUS]
            # the stiffness in the world frame, block diagonal: R_d diag(k) R_d^T per 3 coordinates
            k18 = np.zeros((18, 18))
            for s in range(3):
                r = pose[s, :3, :3]
                for b in (0, 3):
                    i = 6 * s + b
                    k18[i:i + 3, i:i + 3] = r @ np.diag(self._k_local[s, b:b + 3]) @ r.T
            kin["jrel"] = jrel
            kin["w0"] = k18 @ x0.ravel()  # the straps' wrenches at q0 at rest
            kin["kj"] = k18 @ jrel
            kin["dj"] = self._d18[:, None] * jrel
        if self.plates:
            kin["tool_p"] = poses[3][:3, 3].copy()
            kin["tool_j"] = pin.getFrameJacobian(m, d, ids[3], LWA)[:3].copy()
        return kin

    def _accelerations(self, kin: dict, q, v, tau_active, out: Outputs | None = None) -> np.ndarray:
        """Joint accelerations at (q, v); strap and contact geometry from ``kin`` (taken at a
        nearby q0) to first order in q - q0, which within one 1 ms step is below 1e-6 m."""
        tau = tau_active + self.joint_losses(q, v)
        dq = q - kin["q"]
        if self.has_patient:
            # translation K (x0 + J dq) + D J v; rotation the same with K_rot, D_rot: the
            # rotational spring with potential k (3 - tr R) / 2 has torque k vee(R - R^T) / 2
            # (isotropic; with a softer axis, to first order in the angle)
            w = kin["w0"] + kin["kj"] @ dq + kin["dj"] @ v
            gen = w @ kin["jrel"]  # (J_h - J_d)^T w
            tau -= gen  # the strap pulls the device towards the patient and the patient back
        fc = None
        if self.plates:
            jt = kin["tool_j"]
            tip, tip_v = kin["tool_p"] + jt @ dq, jt @ v
            fc = np.zeros(3)
            for plate in self.plates:
                fc = fc + plate_force(plate, tip, tip_v)
            tau += jt.T @ fc
        acc = pin.aba(self.model, self.data, q, v, tau)
        if self.brakes:
            acc[:7] = 0.0
        if out is not None:
            out.contact_force = fc if fc is not None else np.zeros(3)
            if self.has_patient:
                out.strap_wrench = dict(zip(STRAPS, w.reshape(3, 6)))
                out.patient_external_nm = -gen[7:]
        return acc

    # ------------------------------------------------------------------ integration
    def step(self, dt: float, tau_active: np.ndarray, out: Outputs | None = None) -> None:
        """Advance the state by ``dt`` with the joint torques held (RK4, adaptive substeps).

        ``out``, if given, receives the wrenches and poses at the state the step starts from."""
        if self.brakes:
            self.v[:7] = 0.0
        n = min(MAX_SUBSTEPS, max(1, math.ceil(float(np.abs(self.v).max()) * dt / SUBSTEP_ANGLE_RAD)))
        h = dt / n
        for i in range(n):
            q, v = self.q, self.v
            kin = self._kinematics(q)
            if out is not None and i == 0:
                out.device_pose = dict(zip(self.frame_names[:6], kin["poses"][:6]))
            a1 = self._accelerations(kin, q, v, tau_active, out if i == 0 else None)
            a2 = self._accelerations(kin, q + 0.5 * h * v, v + 0.5 * h * a1, tau_active)
            a3 = self._accelerations(kin, q + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2, tau_active)
            a4 = self._accelerations(kin, q + h * (v + 0.5 * h * a2), v + h * a3, tau_active)
            self.q = q + h * v + (h * h / 6.0) * (a1 + a2 + a3)
            self.v = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        self.substeps = n

    def outputs(self, tau_active: np.ndarray) -> Outputs:
        """Wrenches and poses at the current state (one extra evaluation)."""
        out = Outputs()
        kin = self._kinematics(self.q)
        out.device_pose = dict(zip(self.frame_names[:6], kin["poses"][:6]))
        self._accelerations(kin, self.q, self.v, tau_active, out)
        return out

    # ------------------------------------------------------------------ energy (for checks)
    def energy(self) -> float:
        """Kinetic (with rotor inertia) + gravitational + end-stop and strap energy, J."""
        m, d = self.model, self.data
        mass = pin.crba(m, d, self.q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        pen = np.minimum(self.q - self.lo, 0.0) + np.maximum(self.q - self.hi, 0.0)
        stop = 0.5 * float(np.sum(self.k_stop * pen ** 2))
        return 0.5 * float(self.v @ mass @ self.v) + float(pin.computePotentialEnergy(m, d, self.q)) + stop

