"""Rigid-body physics of the mock: the exoskeleton and the patient's arm, coupled by straps.

Two chains of seven revolute joints (the device from its exported URDF with the motors'
reflected rotor inertia as armature, the patient from its own arm, ``patient.py``); they meet
only through the straps. Forces on the device: motor torques through the cables (the caller passes
D^tau tau_M), viscous and Coulomb joint friction (Coulomb smoothed by tanh over
``coulomb_eps_radps``, a few mrad/s), hard stops (spring-damper past each joint limit), the straps and the tip's
contact with a target plate. Brakes, when engaged, hold the device still.

Straps: the upper-arm and forearm cuffs and the handle grip are 6-D spring-dampers between a
frame on the device and one on the patient (a two-point spring: translation K (p_h - p_d) +
D (v_h - v_d) on the device's point and its opposite on the patient's; rotation
K_r vee(R - R^T) / 2 + D_r (w_h - w_d) with R = R_h R_d^T, the torque of the potential
K_r (3 - tr R) / 2, i.e. K_r sin(angle) about the axis); equal and opposite, so momentum is
conserved. Their wrenches on the device are what the force/torque sensors read.

The step itself (RK4 with adaptive substeps), the straps' geometry and the coupled chains'
accelerations are the compiled kernels of ``server.sim.physics_kernels`` (their integration and
oracles are in its docstring); ``World`` here owns their arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from controller import jit
from controller.frames import ArmConsts
from controller.gravity import pinocchio_model
from controller.model import GRAVITY_MPS2, Arm
from server.sim.contact import Plate
from server.sim.dynamics import SCRATCH, dynamics_table
from server.sim import physics_kernels as K
from server.sim.physics_kernels import N

STRAPS = ("upper_sensor", "forearm_sensor", "handle")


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

    def without_losses(self) -> "DeviceParams":
        """No friction and no damping anywhere: for the energy check."""
        zero = (0.0,) * 7
        return DeviceParams(friction_viscous_nms=zero, friction_coulomb_nm=zero,
                            coulomb_eps_radps=self.coulomb_eps_radps,
                            stop_stiffness_nm_per_rad=self.stop_stiffness_nm_per_rad,
                            stop_damping_nms_per_rad=zero, armature_kgm2=self.armature_kgm2)




@dataclass
class Outputs:
    """Wrenches on the device (world frame, at each frame's origin) at the start of a step."""

    strap_wrench: np.ndarray = field(default_factory=lambda: np.zeros((3, 6)))  # STRAPS order, [f; tau]
    contact_force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    patient_external_nm: np.ndarray = field(default_factory=lambda: np.zeros(7))
    device_frames: np.ndarray = field(default_factory=lambda: np.zeros((6, 4, 4)))  # the device arm's frames0 order
    frame_index: dict = field(default_factory=dict)

    def pose(self, name: str) -> np.ndarray:
        return self.device_frames[self.frame_index[name]]


@dataclass(frozen=True)
class PatientBody:
    """What the physics needs of the patient's arm: its ``Arm`` (frames named as the device's) and
    Pinocchio model (from the same URDF), joint limits and passive joint properties, strap gains."""

    arm: Arm
    model: pin.Model
    limits_rad: np.ndarray  # (7, 2)
    damping_nms: np.ndarray  # (7,)
    limit_stiffness_nm_per_rad: float
    strap: dict  # strap name -> (K, D, K_rot, D_rot, K_along, K_rot_along), along = the strap frame's z


class World:
    """The device and, if given, the patient's arm, with their state and one-step integrator.
    State: q, v = [device joints 1-7, patient joints 1-7]."""

    def __init__(self, arm: Arm, params: DeviceParams, patient: PatientBody | None = None):
        self.arm = arm
        self.params = params
        dm = pinocchio_model(arm)
        dm.armature = np.array(params.armature_kgm2)
        chains = [(arm, dm, np.array(params.armature_kgm2))]
        if patient is not None:
            chains.append((patient.arm, patient.model, np.zeros(N)))
            m = pin.appendModel(dm, patient.model, 0, pin.SE3.Identity())  # for energy(): the oracle's model
            m.armature = np.concatenate([params.armature_kgm2, np.zeros(7)])
            m.gravity.linear = dm.gravity.linear
        else:
            m = dm
        self.model, self.data = m, m.createData()
        consts = [ArmConsts(a) for a, _, _ in chains]
        self._names = consts[0].names
        nch, nf = len(chains), len(self._names)
        self.n = N * nch
        self._geom = np.ascontiguousarray([np.stack([c.axes, c.points]) for c in consts])  # (nch, 2, 7, 3)
        self._parent = np.ascontiguousarray([c.parent for c in consts])
        self._pose0 = np.ascontiguousarray([c.pose0 for c in consts])
        self._dyn = np.ascontiguousarray([dynamics_table(mod, arma) for _, mod, arma in chains])
        self._gravity = np.array([0.0, 0.0, -GRAVITY_MPS2])
        lo, hi = arm.joint_limits_rad[:, 0], arm.joint_limits_rad[:, 1]
        b, c = np.array(params.friction_viscous_nms), np.array(params.friction_coulomb_nm)
        k, d = np.array(params.stop_stiffness_nm_per_rad), np.array(params.stop_damping_nms_per_rad)
        inv_eps = 1.0 / np.array(params.coulomb_eps_radps)
        if patient is not None:
            lo = np.concatenate([lo, patient.limits_rad[:, 0]])
            hi = np.concatenate([hi, patient.limits_rad[:, 1]])
            b = np.concatenate([b, patient.damping_nms])
            c = np.concatenate([c, np.zeros(7)])
            k = np.concatenate([k, np.full(7, patient.limit_stiffness_nm_per_rad)])
            d = np.concatenate([d, np.zeros(7)])
            inv_eps = np.concatenate([inv_eps, np.ones(7)])
            g = np.array([patient.strap[s] for s in STRAPS])  # (3, 6): K, D, K_rot, D_rot, K_along, K_rot_along
            stiff = g[:, [0, 0, 4, 2, 2, 5]]  # per strap frame coordinate: x, y across, z along; rotations the same
            damp = np.repeat(g[:, [1, 3]], 3, axis=1)
            self._gains = np.ascontiguousarray(np.stack([stiff.ravel(), damp.ravel()], axis=1))
            pnames = consts[1].names
            self._straps = np.array([[self._names.index(s) for s in STRAPS], [pnames.index(s) for s in STRAPS]],
                                    dtype=np.int64)
            self._lin = np.zeros((18, 1 + self.n))
        else:
            self._gains = np.zeros((0, 2))
            self._straps = np.zeros((2, 0), dtype=np.int64)
            self._lin = np.zeros((0, 1 + self.n))
        self._losses = np.ascontiguousarray(np.stack([lo, hi, b, c, inv_eps, k, d]))
        self.lo, self.hi, self.b, self.c, self.k_stop, self.d_stop = lo, hi, b, c, k, d
        self._tool_index = self._names.index("tool")
        self.frame_index = {name: i for i, name in enumerate(self._names)}
        self._links = np.zeros((nch, N, 4, 4))
        self._frames = np.zeros((nch, nf, 4, 4))
        self._axes = np.zeros((nch, N, 3))
        self._jac = np.zeros((nch, nf, 6, N))
        self._scratch = np.zeros((nch, N, SCRATCH))
        self._dev_frames = np.zeros((nf, 4, 4))
        self._tool = np.zeros((4, N))
        self._st = np.zeros((8, self.n))
        self.drive = np.zeros((10, N))  # D^tau, the motor torques, the drives' power stages, the patient's torques
        self.drive[8] = 1.0
        self._work = np.zeros((6, self.n))
        self._obs = np.zeros(28)
        self.has_patient = patient is not None
        self._plate_list: list[Plate] = []
        self._plates_key: tuple = ()
        self._plates = np.zeros((0, 12))
        self._plates_n = 0
        self.q = np.zeros(self.n)
        self.v = np.zeros(self.n)
        self.brakes = True
        self.substeps = 1

    @property
    def plates(self) -> list:
        """The target plates (append to the list, or assign a new one)."""
        return self._plate_list

    @plates.setter
    def plates(self, plates) -> None:
        self._plate_list = list(plates)
        self._plates_n = -1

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

    def _packed_plates(self) -> np.ndarray:
        """The plates as one array (repacked when the list changes length; replace the list, or
        append to it, to change the plates)."""
        key = tuple(id(p) for p in self.plates)
        if key != self._plates_key:
            self._plates = np.ascontiguousarray([p.packed() for p in self.plates]) if self.plates else np.zeros((0, 12))
            self._plates_key = key
        self._plates_n = len(self.plates)
        return self._plates

    # ------------------------------------------------------------------ integration
    def step(self, dt: float, tau_active: np.ndarray | None = None, out: Outputs | None = None) -> None:
        """Advance the state by ``dt`` with the joint torques held (RK4, adaptive substeps).

        The torques are ``drive``'s (the mock's motors through the cables and the patient's), or
        ``tau_active`` (n,) joint torques if given. ``out``, if given, receives the wrenches and
        poses at the state the step starts from."""
        drive = self.drive
        if tau_active is not None:
            drive = self._joint_drive(tau_active)
        plates = self._plates if len(self.plates) == self._plates_n else self._packed_plates()
        self.substeps = K.world_step(dt, self.q, self.v, drive, self.brakes, self._geom, self._parent, self._pose0,
                                   self._dyn, self._losses, self._gains, self._straps, self._tool_index, plates,
                                   self._gravity, self._links, self._frames, self._axes, self._jac, self._scratch,
                                   self._lin, self._tool, self._st, self._work, self._obs, self._dev_frames)
        if out is not None:
            self._fill(out)

    def _joint_drive(self, tau_active) -> np.ndarray:
        """A ``drive`` table that applies the joint torques ``tau_active`` as they are."""
        d = np.zeros((10, N))
        d[:N] = np.eye(N)
        d[7], d[8] = tau_active[:N], 1.0
        if self.has_patient:
            d[9] = tau_active[N:]
        return d

    def outputs_view(self) -> Outputs:
        """The step's observations as views of the world's own buffers (the mock reads them after
        each step without a copy)."""
        o = self._obs
        return Outputs(strap_wrench=o[:18].reshape(3, 6), contact_force=o[18:21], patient_external_nm=o[21:28],
                       device_frames=self._dev_frames, frame_index=self.frame_index)

    def _fill(self, out: Outputs) -> None:
        obs = self._obs
        out.strap_wrench[:] = obs[:18].reshape(3, 6) if self.has_patient else 0.0
        out.contact_force[:] = obs[18:21]
        out.patient_external_nm[:] = obs[21:28] if self.has_patient else 0.0
        out.device_frames[:] = self._dev_frames
        out.frame_index = self.frame_index

    def outputs(self, tau_active: np.ndarray) -> Outputs:
        """Wrenches and poses at the current state (one evaluation, the state unchanged)."""
        out = Outputs()
        q, v = self.q.copy(), self.v.copy()
        plates, brakes = self._packed_plates(), bool(self.brakes)
        K.chain_kinematics(self._geom, self._parent, self._pose0, q, self._links, self._frames, self._axes, self._jac)
        self._dev_frames[:] = self._frames[0]
        if self.has_patient or len(plates):
            K.strap_geometry(self._frames, self._jac, self._straps, self.n, self._lin, self._tool, self._tool_index)
        acc = np.zeros(self.n)
        K.accelerations(q, v, np.ascontiguousarray(tau_active, dtype=np.float64), q, self._geom, self._parent,
                       self._pose0, self._dyn, self._losses, self._lin, self._gains, self._straps, self._tool, plates, brakes,
                       self._gravity, self._links, self._frames, self._axes, self._jac, self._scratch, self._work,
                       acc, self._obs, True)
        self._fill(out)
        return out

    def accelerations(self, tau_active: np.ndarray) -> np.ndarray:
        """The joint accelerations at the current state (the first RK4 stage), for tests."""
        q, v = self.q.copy(), self.v.copy()
        K.chain_kinematics(self._geom, self._parent, self._pose0, q, self._links, self._frames, self._axes, self._jac)
        if self.has_patient or self.plates:
            K.strap_geometry(self._frames, self._jac, self._straps, self.n, self._lin, self._tool, self._tool_index)
        acc = np.zeros(self.n)
        K.accelerations(q, v, np.ascontiguousarray(tau_active, dtype=np.float64), q, self._geom, self._parent,
                       self._pose0, self._dyn, self._losses, self._lin, self._gains, self._straps, self._tool, self._packed_plates(),
                       bool(self.brakes), self._gravity, self._links, self._frames, self._axes, self._jac,
                       self._scratch, self._work, acc, self._obs, False)
        return acc

    # ------------------------------------------------------------------ energy (for checks)
    def energy(self) -> float:
        """Kinetic (with rotor inertia) + gravitational + end-stop energy, J (Pinocchio)."""
        m, d = self.model, self.data
        mass = pin.crba(m, d, self.q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        pen = np.minimum(self.q - self.lo, 0.0) + np.maximum(self.q - self.hi, 0.0)
        stop = 0.5 * float(np.sum(self.k_stop * pen ** 2))
        return 0.5 * float(self.v @ mass @ self.v) + float(pin.computePotentialEnergy(m, d, self.q)) + stop


@jit.warms
def _warm() -> None:
    from controller.model import arm

    w = World(arm("right"), DeviceParams())
    w.brakes = False
    w.plates.append(Plate(center=np.array([0.0, 0.3, -0.3]), axis=np.array([0.0, 1.0, 0.0])))
    w.step(0.001, np.zeros(7), Outputs())
    w.step(0.001)
    w.accelerations(np.zeros(7))
