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

Integration: classic RK4 with the strap and contact geometry linearised about the start of each
(sub)step (the geometry moves < 1e-6 m within one, the dynamics are evaluated exactly at every
stage), with the 1 ms step split into n substeps, n = ceil(max |v| dt / 0.01 rad)
(1 in ordinary motion, more when something spins fast): without friction and damping the free
device keeps its energy within 0.05 % over 10 s (tests/server/test_mock_device.py).

The whole step is one compiled kernel (``world_step``): the frames of both chains
(``controller.frames``), the straps, the contact, the losses and the articulated-body forward
dynamics (Featherstone's ABA in world coordinates, ``server.sim.dynamics.aba_chain``; the plates'
contact is ``server.sim.contact``). Its oracles: Pinocchio's ``aba`` and ``rnea`` for the
chain dynamics, to 1e-9 on random states (tests/server/test_physics_kernels.py), and the mock's
reference trajectories recorded with the numpy form of this module as it was (its code kept in
tests/oracles/numpy_physics.py; tests/server/test_reference.py, 1e-9).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from controller import jit
from controller.frames import ArmConsts, frames_kernel, links_kernel
from controller.gravity import pinocchio_model
from controller.model import GRAVITY_MPS2, Arm
from server.sim.contact import Plate, plate_force
from server.sim.dynamics import SCRATCH, aba_chain, dynamics_table

STRAPS = ("upper_sensor", "forearm_sensor", "handle")
MAX_SUBSTEPS = 64
SUBSTEP_ANGLE_RAD = 0.01
N = 7  # joints per chain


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


@jit.kernel_fast
def _strap_geometry(frames, jac, straps, nt, lin, tool, tool_index) -> None:
    """The straps' coordinates x0 and their Jacobian at the present pose into ``lin`` (18, 1 + nt):
    per strap s and coordinate c (translation 3, rotation 3), x0 = [p_h - p_d; vee(R - R^T) / 2]
    with R = R_h R_d^T, and dx/dq = J_h - J_d (the patient's frame relative to the device's; the
    rotation part to first order), each expressed in the device's strap frame (its z along the
    limb: a cuff is softer along the limb than across it). The tool's position and Jacobian (device columns) into
    ``tool`` (4, 7). ``straps`` (2, 3): the frame indices on the device and on the patient."""
    for s in range(straps.shape[1]):
        d, h = frames[0, straps[0, s]], frames[1, straps[1, s]]
        jd, jh = jac[0, straps[0, s]], jac[1, straps[1, s]]
        for c in range(3):
            lin[6 * s + c, 0] = h[c, 3] - d[c, 3]
        # R = R_h R_d^T; vee(R - R^T) / 2 = (R21 - R12, R02 - R20, R10 - R01) / 2, R_ab = h_a . d_b
        r21 = h[2, 0] * d[1, 0] + h[2, 1] * d[1, 1] + h[2, 2] * d[1, 2]
        r12 = h[1, 0] * d[2, 0] + h[1, 1] * d[2, 1] + h[1, 2] * d[2, 2]
        r02 = h[0, 0] * d[2, 0] + h[0, 1] * d[2, 1] + h[0, 2] * d[2, 2]
        r20 = h[2, 0] * d[0, 0] + h[2, 1] * d[0, 1] + h[2, 2] * d[0, 2]
        r10 = h[1, 0] * d[0, 0] + h[1, 1] * d[0, 1] + h[1, 2] * d[0, 2]
        r01 = h[0, 0] * d[1, 0] + h[0, 1] * d[1, 1] + h[0, 2] * d[1, 2]
        lin[6 * s + 3, 0] = 0.5 * (r21 - r12)
        lin[6 * s + 4, 0] = 0.5 * (r02 - r20)
        lin[6 * s + 5, 0] = 0.5 * (r10 - r01)
        for c in range(6):
            for j in range(N):
                lin[6 * s + c, 1 + j] = -jd[c, j]
                lin[6 * s + c, 1 + N + j] = jh[c, j]
        for b in range(6 * s, 6 * s + 6, 3):  # world -> the device's strap frame: R_d^T x, R_d^T J
            for col in range(1 + nt):
                x, y, z = lin[b, col], lin[b + 1, col], lin[b + 2, col]
                for c in range(3):
                    lin[b + c, col] = d[0, c] * x + d[1, c] * y + d[2, c] * z
    t = frames[0, tool_index]
    for a in range(3):
        tool[0, a] = t[a, 3]
        for j in range(N):
            tool[1 + a, j] = jac[0, tool_index, a, j]


@jit.kernel_fast
def _chain_kinematics(geom, parent, pose0, q, links, frames, axes, jac) -> None:
    """Every frame and Jacobian of each chain at q."""
    for ch in range(geom.shape[0]):
        frames_kernel(geom[ch, 0], geom[ch, 1], parent[ch], pose0[ch], q[ch * N:(ch + 1) * N], links[ch], frames[ch],
                      axes[ch], jac[ch])


@jit.kernel_fast
def _chain_links(geom, q, links, axes) -> None:
    """Only the links and axes of each chain (what ABA needs at an RK4 stage)."""
    for ch in range(geom.shape[0]):
        links_kernel(geom[ch, 0], geom[ch, 1], q[ch * N:(ch + 1) * N], links[ch], axes[ch])


@jit.kernel_fast
def _accelerations(q, v, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                   gravity, links, frames, axes, jac, scratch, work, acc, obs, want_obs) -> None:
    """Joint accelerations at (q, v) (nt,) of both chains into ``acc``: friction and stops, the
    straps (linearised about q0, ``lin``), the plates' contact, then ABA per chain at q. ``obs``
    (if want_obs): strap wrenches (18, world frame), contact force (3), the patient's external
    torque (7). ``gains`` (18, 2): each strap coordinate's stiffness and damping, in the device's
    strap frame as ``lin`` is (``frames`` still those of q0 when ``want_obs``). ``work``: (6, nt)."""
    nt = q.shape[0]
    tau = work[0]
    dq = work[1]
    gen = work[2]
    for j in range(nt):  # friction (device), passive damping (patient) and the end stops
        pen = q[j] - min(max(q[j], losses[0, j]), losses[1, j])
        loss = losses[2, j] * v[j] + losses[3, j] * math.tanh(v[j] * losses[4, j])
        if pen != 0.0:
            loss += losses[5, j] * pen + losses[6, j] * v[j]
        tau[j] = tau_active[j] - loss
        dq[j] = q[j] - q0[j]
        gen[j] = 0.0
    for i in range(lin.shape[0]):  # straps: K (x0 + J dq) + D J v, and back through J^T
        k, d = gains[i, 0], gains[i, 1]
        w = k * lin[i, 0]
        for j in range(nt):
            w += (k * lin[i, 1 + j]) * dq[j]
        for j in range(nt):
            w += (d * lin[i, 1 + j]) * v[j]
        for j in range(nt):
            gen[j] += w * lin[i, 1 + j]
        if want_obs:
            obs[i] = w
    for j in range(nt):
        tau[j] -= gen[j]
    if want_obs:
        for s in range(straps.shape[1]):  # the wrenches back into the world frame: R_d w
            r = frames[0, straps[0, s]]
            for b in range(6 * s, 6 * s + 6, 3):
                x, y, z = obs[b], obs[b + 1], obs[b + 2]
                for c in range(3):
                    obs[b + c] = r[c, 0] * x + r[c, 1] * y + r[c, 2] * z
    fc = work[3]
    fc[0] = fc[1] = fc[2] = 0.0
    if plates.shape[0] > 0:
        tip, tip_v = work[4, :3], work[5, :3]
        for a in range(3):
            x, y = 0.0, 0.0
            for j in range(N):
                x += tool[1 + a, j] * dq[j]
                y += tool[1 + a, j] * v[j]
            tip[a], tip_v[a] = tool[0, a] + x, y
        plate_force(plates, tip, tip_v, fc)
        for j in range(N):
            tau[j] += tool[1, j] * fc[0] + tool[2, j] * fc[1] + tool[3, j] * fc[2]
    if want_obs:
        obs[18], obs[19], obs[20] = fc[0], fc[1], fc[2]
        if nt > N:
            for j in range(N):
                obs[21 + j] = -gen[N + j]
    _chain_links(geom, q, links, axes)
    for ch in range(geom.shape[0]):
        s, e = ch * N, (ch + 1) * N
        aba_chain(links[ch], axes[ch], dyn[ch], v[s:e], tau[s:e], gravity, acc[s:e], scratch[ch])
    if brakes:
        for j in range(N):
            acc[j] = 0.0


@jit.kernel_fast
def world_step(dt, q, v, drive, brakes, geom, parent, pose0, dyn, losses, gains, straps, tool_index, plates,
               gravity, links, frames, axes, jac, scratch, lin, tool, st, work, obs, device_frames) -> int:
    """One step of ``dt`` (RK4, adaptive substeps), q and v (nt,) advanced in place with the
    torques held. ``drive`` (10, 7): the cable coupling D^tau (rows 0-6), the motor torques
    (row 7), 1 for each drive whose power stage is on (row 8) and the patient's joint torques
    (row 9): the active joint torques are D^tau (on * tau_M) for the device and the patient's
    own. ``obs`` and ``device_frames`` receive the wrenches and the device's frame poses at the
    state the step starts from. Returns the number of substeps."""
    nt = q.shape[0]
    tau_active = st[7]
    for i in range(N):
        acc = 0.0
        for k in range(N):
            acc += drive[i, k] * (drive[7, k] * drive[8, k])
        tau_active[i] = acc
    for j in range(N, nt):
        tau_active[j] = drive[9, j - N]
    if brakes:
        for j in range(N):
            v[j] = 0.0
    vmax = 0.0
    for j in range(nt):
        vmax = max(vmax, abs(v[j]))
    n = min(MAX_SUBSTEPS, max(1, int(math.ceil(vmax * dt / SUBSTEP_ANGLE_RAD))))
    h = dt / n
    a1, a2, a3, a4, qs, vs, q0 = st[0], st[1], st[2], st[3], st[4], st[5], st[6]
    for i in range(n):
        for j in range(nt):
            q0[j] = q[j]
        _chain_kinematics(geom, parent, pose0, q, links, frames, axes, jac)
        if i == 0:
            for f in range(device_frames.shape[0]):
                for a in range(4):
                    for b in range(4):
                        device_frames[f, a, b] = frames[0, f, a, b]
        if lin.shape[0] > 0 or plates.shape[0] > 0:
            _strap_geometry(frames, jac, straps, nt, lin, tool, tool_index)
        _accelerations(q, v, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                       gravity, links, frames, axes, jac, scratch, work, a1, obs, i == 0)
        for j in range(nt):
            qs[j] = q[j] + 0.5 * h * v[j]
            vs[j] = v[j] + 0.5 * h * a1[j]
        _accelerations(qs, vs, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                       gravity, links, frames, axes, jac, scratch, work, a2, obs, False)
        for j in range(nt):
            qs[j] = q[j] + 0.5 * h * (v[j] + 0.5 * h * a1[j])
            vs[j] = v[j] + 0.5 * h * a2[j]
        _accelerations(qs, vs, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                       gravity, links, frames, axes, jac, scratch, work, a3, obs, False)
        for j in range(nt):
            qs[j] = q[j] + h * (v[j] + 0.5 * h * a2[j])
            vs[j] = v[j] + h * a3[j]
        _accelerations(qs, vs, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                       gravity, links, frames, axes, jac, scratch, work, a4, obs, False)
        for j in range(nt):
            q[j] = q[j] + h * v[j] + (h * h / 6.0) * (a1[j] + a2[j] + a3[j])
            v[j] = v[j] + (h / 6.0) * (a1[j] + 2.0 * a2[j] + 2.0 * a3[j] + a4[j])
    return n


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
        self.substeps = world_step(dt, self.q, self.v, drive, self.brakes, self._geom, self._parent, self._pose0,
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
        _chain_kinematics(self._geom, self._parent, self._pose0, q, self._links, self._frames, self._axes, self._jac)
        self._dev_frames[:] = self._frames[0]
        if self.has_patient or len(plates):
            _strap_geometry(self._frames, self._jac, self._straps, self.n, self._lin, self._tool, self._tool_index)
        acc = np.zeros(self.n)
        _accelerations(q, v, np.ascontiguousarray(tau_active, dtype=np.float64), q, self._geom, self._parent,
                       self._pose0, self._dyn, self._losses, self._lin, self._gains, self._straps, self._tool, plates, brakes,
                       self._gravity, self._links, self._frames, self._axes, self._jac, self._scratch, self._work,
                       acc, self._obs, True)
        self._fill(out)
        return out

    def accelerations(self, tau_active: np.ndarray) -> np.ndarray:
        """The joint accelerations at the current state (the first RK4 stage), for tests."""
        q, v = self.q.copy(), self.v.copy()
        _chain_kinematics(self._geom, self._parent, self._pose0, q, self._links, self._frames, self._axes, self._jac)
        if self.has_patient or self.plates:
            _strap_geometry(self._frames, self._jac, self._straps, self.n, self._lin, self._tool, self._tool_index)
        acc = np.zeros(self.n)
        _accelerations(q, v, np.ascontiguousarray(tau_active, dtype=np.float64), q, self._geom, self._parent,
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
