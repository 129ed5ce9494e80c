"""The compiled kernels of the mock's physics (``server.sim.physics``, whose ``World`` owns their
arrays): the straps' geometry, the coupled chains' accelerations and the step.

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

from controller import jit
from controller.frames import frames_kernel, links_kernel
from server.sim.contact import plate_force
from server.sim.dynamics import aba_chain

MAX_SUBSTEPS = 64
SUBSTEP_ANGLE_RAD = 0.01
N = 7  # joints per chain


@jit.kernel_fast
def strap_geometry(frames, jac, straps, nt, lin, tool, tool_index) -> None:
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
def chain_kinematics(geom, parent, pose0, q, links, frames, axes, jac) -> None:
    """Every frame and Jacobian of each chain at q."""
    for ch in range(geom.shape[0]):
        frames_kernel(geom[ch, 0], geom[ch, 1], parent[ch], pose0[ch], q[ch * N:(ch + 1) * N], links[ch], frames[ch],
                      axes[ch], jac[ch])


@jit.kernel_fast
def chain_links(geom, q, links, axes) -> None:
    """Only the links and axes of each chain (what ABA needs at an RK4 stage)."""
    for ch in range(geom.shape[0]):
        links_kernel(geom[ch, 0], geom[ch, 1], q[ch * N:(ch + 1) * N], links[ch], axes[ch])


@jit.kernel_fast
def accelerations(q, v, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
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
    chain_links(geom, q, links, axes)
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
        chain_kinematics(geom, parent, pose0, q, links, frames, axes, jac)
        if i == 0:
            for f in range(device_frames.shape[0]):
                for a in range(4):
                    for b in range(4):
                        device_frames[f, a, b] = frames[0, f, a, b]
        if lin.shape[0] > 0 or plates.shape[0] > 0:
            strap_geometry(frames, jac, straps, nt, lin, tool, tool_index)
        accelerations(q, v, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                       gravity, links, frames, axes, jac, scratch, work, a1, obs, i == 0)
        for j in range(nt):
            qs[j] = q[j] + 0.5 * h * v[j]
            vs[j] = v[j] + 0.5 * h * a1[j]
        accelerations(qs, vs, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                       gravity, links, frames, axes, jac, scratch, work, a2, obs, False)
        for j in range(nt):
            qs[j] = q[j] + 0.5 * h * (v[j] + 0.5 * h * a1[j])
            vs[j] = v[j] + 0.5 * h * a2[j]
        accelerations(qs, vs, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                       gravity, links, frames, axes, jac, scratch, work, a3, obs, False)
        for j in range(nt):
            qs[j] = q[j] + h * (v[j] + 0.5 * h * a2[j])
            vs[j] = v[j] + h * a3[j]
        accelerations(qs, vs, tau_active, q0, geom, parent, pose0, dyn, losses, lin, gains, straps, tool, plates, brakes,
                       gravity, links, frames, axes, jac, scratch, work, a4, obs, False)
        for j in range(nt):
            q[j] = q[j] + h * v[j] + (h * h / 6.0) * (a1[j] + a2[j] + a3[j])
            v[j] = v[j] + (h / 6.0) * (a1[j] + 2.0 * a2[j] + 2.0 * a3[j] + a4[j])
    return n
