"""Multi-sensor admittance (chapter 4): the four force/torque sensors' readings into a desired
pose that moves the device the way the patient pushes it. Each law is one compiled step
(``*_step_kernel``) over state arrays it is given; ``controller.admittance_modes`` wraps them
as treatment modes. docs/admittance.md derives each choice; in short:

Task space (section 4.1.1), per tick with the wrenches in the world frame (eq. 4.2-4.5, the
estimator's rotations) and tared at the enable press:
- the upper-arm force (eq. 4.1, generalised): the cuff moves on a sphere about the shoulder, so
  its radial component is resisted and dropped; the tangential part is carried to the wrist by
  the rotation that turns the cuff's radius onto the wrist's (about their plane's normal, by the
  angle between them: eq. 4.1's "y rotated by alpha, x kept", in any frame);
- f_e = sum_k w_k f_k - f_ref (eq. 4.6 with per-sensor weights; f_ref renders a virtual table);
- the wrist position (eq. 4.7) as an integrator z' = k_i f_e whose lead over the wrist, z - x,
  decays at ``decay`` and saturates at ``max_error`` (anti-windup; the decay lets a force held
  against a still object fall back to zero), plus the spring (compliance) term k_p f_e and the
  force-rate term -k_d x' (eq. 4.8-4.9);
- the wrist orientation (eq. 4.10-4.16): the torque about the wrist from handle and tip,
  tau_w = sum (tau_k + r_k x f_k), integrated as R_d <- exp(k_o tau_w dt) R_d. Eq. 4.13 takes
  the torque itself as the rotation vector; a torque is not an angle, so the gain k_o and the
  time step are written out (the printed form is one tick of this with k_o dt = 1 rad/(N m));
- the swivel (eq. 4.21-4.24): the torque about the shoulder-wrist axis n from the cuffs, with
  the same integrator, decay and saturation as the position;
- the closed-form IK (``controller.ik``) of the target; the wrist target is kept inside the
  arm's shell with the elbow at least ``MIN_ELBOW_RAD`` flexed and the result is clamped into the
  joint limits and its speed limited (``TARGET_SPEED_RADPS``); when the IK refuses (singular
  reference, no intersection) or its answer would jump (a branch change), the last valid target is held and the integrators are pulled back
  to it: never a jump, never a fault.
Joint space (section 4.1.2): Gamma = sum_k w_k J_k^T F_k (eq. 4.25-4.30; the Jacobians at the
sensors' origins, world-aligned, matching the wrenches about those origins), then the same
integrator per joint (eq. 4.31) with the saturation and the joint limits as anti-windup.
The baseline: single-sensor admittance at the handle, in the style of ros2_control's
``admittance_controller``: a mass-damper(-spring) M a + D v + K e = F_handle in task space, the
joint motion from its velocity by a damped least-squares inverse of the handle's Jacobian, the
null space (the elbow) left free: it follows the measured joints.
Variable gain (beyond the dissertation, its section 4.4 trade-off): k_i scheduled between
``k_near`` and k_i on the tool's distance to the active target and the hand's speed.
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
from controller.ik import OK, inverse_kernel

UPPER, FOREARM, HANDLE, TIP = 0, 1, 2, 3
MIN_ELBOW_RAD = math.radians(5.0)  # the wrist target never asks for a straighter elbow (swivel undefined)
LIMIT_MARGIN_RAD = math.radians(1.0)  # targets stay this far inside the joint limits
MAX_IK_STEP_RAD = 0.05  # a larger change of the IK's answer in one tick is a branch change: refused
# the target's joint speed (rad/s), under the supervisor's limits (2.5-5): near a straight elbow a
# small task-space step is a large joint step, and the PID would follow it into a velocity fault
TARGET_SPEED_RADPS = (1.8, 1.8, 2.2, 1.8, 3.0, 3.5, 3.5)
FILTER_HZ = 20.0  # first-order low-pass of the force inputs (sensor noise would reach the PID through k_p)

# The task-space parameter vector (``task_params``): indices
(P_KI, P_KP, P_KD, P_MAXE, P_DECAY, P_KO, P_MAXO, P_KS, P_MAXS, P_W0, P_W1, P_W2, P_W3, P_TABLE_Z, P_TABLE_K,
 P_VG, P_KNEAR, P_DNEAR, P_DFAR, P_VFAST) = range(20)
N_TASK_PARAMS = 20
# the task-space state vector: z (3), R_d (9), phi_z, filtered f_e (3), tau_w (3), tau_n, the last valid
# q (7), the previous q_d (7), qd_d (7), valid target z (3), R (9), phi, flags: refused ticks, gain used
S_Z, S_R, S_PHI, S_F, S_TW, S_TN, S_QV, S_QP, S_QD, S_ZV, S_RV, S_PHIV, S_REFUSED, S_GAIN = (
    0, 3, 12, 13, 16, 19, 20, 27, 34, 41, 44, 53, 54, 55)
N_TASK_STATE = 56


@jit.kernel
def _exp_so3(rx, ry, rz, out) -> None:
    """Rodrigues' formula (eq. 4.13-4.15) for the rotation vector r into out (3, 3)."""
    th = math.sqrt(rx * rx + ry * ry + rz * rz)
    if th < 1e-12:
        x, y, z, s, v = 0.0, 0.0, 0.0, 0.0, 0.0
    else:
        x, y, z, s, v = rx / th, ry / th, rz / th, math.sin(th), 1.0 - math.cos(th)
    c = 1.0 - v
    out[0, 0], out[0, 1], out[0, 2] = c + x * x * v, x * y * v - z * s, x * z * v + y * s
    out[1, 0], out[1, 1], out[1, 2] = y * x * v + z * s, c + y * y * v, y * z * v - x * s
    out[2, 0], out[2, 1], out[2, 2] = z * x * v - y * s, z * y * v + x * s, c + z * z * v


@jit.kernel
def _log_so3(r, out) -> None:
    """The rotation vector of r (3, 3) into out (3,) (angles below pi)."""
    c = min(1.0, max(-1.0, 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)))
    th = math.acos(c)
    k = 0.5 if th < 1e-9 else 0.5 * th / math.sin(th)
    out[0], out[1], out[2] = k * (r[2, 1] - r[1, 2]), k * (r[0, 2] - r[2, 0]), k * (r[1, 0] - r[0, 1])


@jit.kernel
def upper_force_at_wrist(f, sensor, shoulder, wrist, out) -> None:
    """Eq. 4.1 generalised: the cuff force ``f`` (3,) at ``sensor`` without its radial part,
    rotated about the normal of the (shoulder, sensor, wrist) plane by the angle from the
    sensor's radius to the wrist's; out (3,) is tangent to the wrist's sphere about the shoulder."""
    ux, uy, uz = sensor[0] - shoulder[0], sensor[1] - shoulder[1], sensor[2] - shoulder[2]
    wx, wy, wz = wrist[0] - shoulder[0], wrist[1] - shoulder[1], wrist[2] - shoulder[2]
    nu, nw = math.sqrt(ux * ux + uy * uy + uz * uz), math.sqrt(wx * wx + wy * wy + wz * wz)
    ux, uy, uz, wx, wy, wz = ux / nu, uy / nu, uz / nu, wx / nw, wy / nw, wz / nw
    k = f[0] * ux + f[1] * uy + f[2] * uz
    tx, ty, tz = f[0] - k * ux, f[1] - k * uy, f[2] - k * uz  # tangent to the cuff's sphere
    ax, ay, az = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx  # sin(angle) times the normal
    s = math.sqrt(ax * ax + ay * ay + az * az)
    c = ux * wx + uy * wy + uz * wz
    if s < 1e-9:  # radii aligned (a straight arm): no rotation
        out[0], out[1], out[2] = tx, ty, tz
        return
    ax, ay, az = ax / s, ay / s, az / s
    # Rodrigues about a by the angle (cos c, sin s): t c + (a x t) s + a (a . t)(1 - c)
    d = ax * tx + ay * ty + az * tz
    out[0] = tx * c + (ay * tz - az * ty) * s + ax * d * (1.0 - c)
    out[1] = ty * c + (az * tx - ax * tz) * s + ay * d * (1.0 - c)
    out[2] = tz * c + (ax * ty - ay * tx) * s + az * d * (1.0 - c)


@jit.kernel
def task_inputs_kernel(wrench_world, frames, sensor_index, shoulder, wrist, tool_z, p, f_e, tau_w) -> float:
    """Eq. 4.1-4.6, 4.10-4.12 and 4.17-4.23: the force error at the wrist f_e (3,), the torque
    about the wrist tau_w (3,) from handle and tip, and returns the torque about the swivel axis
    tau_n from the cuffs; each sensor weighed by p[P_W0 + k]. f_ref: a table top at z =
    p[P_TABLE_Z] of stiffness p[P_TABLE_K] (N/m) under the tool point at height ``tool_z``."""
    fu = np.empty(3)
    upper_force_at_wrist(wrench_world[UPPER, :3], frames[sensor_index[UPPER], :3, 3], shoulder, wrist, fu)
    for i in range(3):
        f_e[i] = p[P_W0] * fu[i]
        tau_w[i] = 0.0
    for k in (FOREARM, HANDLE, TIP):
        for i in range(3):
            f_e[i] += p[P_W0 + k] * wrench_world[k, i]
    depth = p[P_TABLE_Z] - tool_z
    if depth > 0.0 and p[P_TABLE_K] > 0.0:
        f_e[2] += p[P_TABLE_K] * depth  # f_e = f - f_ref, f_ref = -K depth z: the patient must push K depth down
    for k in (HANDLE, TIP):
        o = frames[sensor_index[k]]
        rx, ry, rz = o[0, 3] - wrist[0], o[1, 3] - wrist[1], o[2, 3] - wrist[2]
        fx, fy, fz = wrench_world[k, 0], wrench_world[k, 1], wrench_world[k, 2]
        w = p[P_W0 + k]
        tau_w[0] += w * (wrench_world[k, 3] + ry * fz - rz * fy)
        tau_w[1] += w * (wrench_world[k, 4] + rz * fx - rx * fz)
        tau_w[2] += w * (wrench_world[k, 5] + rx * fy - ry * fx)
    nx, ny, nz = wrist[0] - shoulder[0], wrist[1] - shoulder[1], wrist[2] - shoulder[2]
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    tau_n = 0.0
    for k in (UPPER, FOREARM):
        o = frames[sensor_index[k]]
        rx, ry, rz = o[0, 3] - shoulder[0], o[1, 3] - shoulder[1], o[2, 3] - shoulder[2]
        fx, fy, fz = wrench_world[k, 0], wrench_world[k, 1], wrench_world[k, 2]
        tx = wrench_world[k, 3] + ry * fz - rz * fy
        ty = wrench_world[k, 4] + rz * fx - rx * fz
        tz = wrench_world[k, 5] + rx * fy - ry * fx
        tau_n += p[P_W0 + k] * (tx * nx + ty * ny + tz * nz) / nn
    return tau_n


@jit.kernel
def _wrap(a) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@jit.kernel
def task_step_kernel(p, dt, wrench_world, frames, sensor_index, tool_index, links, axes_world, q, qd, phi_meas,
                     target, ik_w, ik_pts, ik_tool0_inv, ik_branch, ik_lengths, lo, hi, s, q_des, qd_des) -> bool:
    """One tick of task-space admittance (eq. 4.1-4.24, then the IK) on the state ``s``
    (N_TASK_STATE,); writes q_des, qd_des (7,). Returns False when the IK refused this tick (the
    last valid target held). ``target`` (3,): the active target's position (NaN: none)."""
    shoulder = links[0, :3, 3]
    wrist = links[4, :3, 3]
    tool = frames[tool_index]
    f_e, tau_w = np.empty(3), np.empty(3)
    tau_n = task_inputs_kernel(wrench_world, frames, sensor_index, shoulder, wrist, tool[2, 3], p, f_e, tau_w)
    a = dt / (dt + 1.0 / (2.0 * math.pi * FILTER_HZ))
    for i in range(3):
        s[S_F + i] += a * (f_e[i] - s[S_F + i])
        s[S_TW + i] += a * (tau_w[i] - s[S_TW + i])
    s[S_TN] += a * (tau_n - s[S_TN])
    # the wrist's velocity (joints 1-4 move it)
    v = np.zeros(3)
    for j in range(4):
        ax, ay, az = axes_world[j, 0], axes_world[j, 1], axes_world[j, 2]
        dx, dy, dz = wrist[0] - links[j, 0, 3], wrist[1] - links[j, 1, 3], wrist[2] - links[j, 2, 3]
        v[0] += (ay * dz - az * dy) * qd[j]
        v[1] += (az * dx - ax * dz) * qd[j]
        v[2] += (ax * dy - ay * dx) * qd[j]
    # the gain: fixed, or scheduled on the distance to the target and the hand's speed (variable gain)
    k_i = p[P_KI]
    if p[P_VG] > 0.0:
        sigma = 1.0
        if math.isfinite(target[0]):
            d = math.sqrt((tool[0, 3] - target[0]) ** 2 + (tool[1, 3] - target[1]) ** 2 + (tool[2, 3] - target[2]) ** 2)
            sigma = min(1.0, max(0.0, (d - p[P_DNEAR]) / (p[P_DFAR] - p[P_DNEAR])))
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        sigma = max(sigma, min(1.0, speed / p[P_VFAST]))  # a fast hand is in free space, even near the target
        k_i = p[P_KNEAR] + (p[P_KI] - p[P_KNEAR]) * sigma
    s[S_GAIN] = k_i
    keep = 1.0 - p[P_DECAY] * dt
    # position (eq. 4.7): integrate, decay and saturate the lead over the wrist
    e2 = 0.0
    for i in range(3):
        s[S_Z + i] += dt * k_i * s[S_F + i]
        e = (s[S_Z + i] - wrist[i]) * keep
        s[S_Z + i] = wrist[i] + e
        e2 += e * e
    if e2 > p[P_MAXE] * p[P_MAXE]:
        k = p[P_MAXE] / math.sqrt(e2)
        for i in range(3):
            s[S_Z + i] = wrist[i] + k * (s[S_Z + i] - wrist[i])
    xd = np.empty(3)
    for i in range(3):
        xd[i] = s[S_Z + i] + p[P_KP] * s[S_F + i] - p[P_KD] * v[i]
    # keep the wrist target in the shell, the elbow at least MIN_ELBOW_RAD flexed
    up, lw = ik_lengths[0], ik_lengths[1]
    r_max = math.sqrt(up * up + lw * lw + 2.0 * up * lw * math.cos(MIN_ELBOW_RAD))
    r_min = abs(up - lw) + 0.01
    rx, ry, rz = xd[0] - shoulder[0], xd[1] - shoulder[1], xd[2] - shoulder[2]
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    if r > r_max or r < r_min:
        k = (r_max if r > r_max else r_min) / max(r, 1e-9)
        xd[0], xd[1], xd[2] = shoulder[0] + k * rx, shoulder[1] + k * ry, shoulder[2] + k * rz
    # orientation (eq. 4.10-4.16): R_d <- exp(k_o tau dt) R_d, its error to the tool decayed and saturated
    rd = s[S_R:S_R + 9].reshape(3, 3)
    inc, tmp, err = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    g = p[P_KO] * dt
    _exp_so3(g * s[S_TW], g * s[S_TW + 1], g * s[S_TW + 2], inc)
    for i in range(3):
        for j in range(3):
            tmp[i, j] = inc[i, 0] * rd[0, j] + inc[i, 1] * rd[1, j] + inc[i, 2] * rd[2, j]
    rt = tool[:3, :3]
    for i in range(3):  # tmp rt^T: the error rotation
        for j in range(3):
            inc[i, j] = tmp[i, 0] * rt[j, 0] + tmp[i, 1] * rt[j, 1] + tmp[i, 2] * rt[j, 2]
    _log_so3(inc, err)
    th = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
    k = keep if th * keep <= p[P_MAXO] else p[P_MAXO] / th
    _exp_so3(k * err[0], k * err[1], k * err[2], inc)
    for i in range(3):
        for j in range(3):
            rd[i, j] = inc[i, 0] * rt[0, j] + inc[i, 1] * rt[1, j] + inc[i, 2] * rt[2, j]
    # swivel (eq. 4.21-4.24): the same integrator about the shoulder-wrist axis
    phi_ref = phi_meas if math.isfinite(phi_meas) else s[S_PHI]
    e = _wrap(s[S_PHI] + dt * p[P_KS] * s[S_TN] - phi_ref) * keep
    e = min(max(e, -p[P_MAXS]), p[P_MAXS])
    s[S_PHI] = _wrap(phi_ref + e)
    # the target's tool pose: rotation R_d, placed so that its wrist lands on xd
    pose = np.empty((4, 4))
    wl = ik_pts[2]  # the wrist at q = 0, in the tool's frame via tool0_inv
    for i in range(3):
        for j in range(3):
            pose[i, j] = rd[i, j]
    # tool0_inv maps the tool's frame at q = 0 to the world at q = 0: wrist in the tool frame
    bx = ik_tool0_inv[0, 0] * wl[0] + ik_tool0_inv[0, 1] * wl[1] + ik_tool0_inv[0, 2] * wl[2] + ik_tool0_inv[0, 3]
    by = ik_tool0_inv[1, 0] * wl[0] + ik_tool0_inv[1, 1] * wl[1] + ik_tool0_inv[1, 2] * wl[2] + ik_tool0_inv[1, 3]
    bz = ik_tool0_inv[2, 0] * wl[0] + ik_tool0_inv[2, 1] * wl[1] + ik_tool0_inv[2, 2] * wl[2] + ik_tool0_inv[2, 3]
    for i in range(3):
        pose[i, 3] = xd[i] - (rd[i, 0] * bx + rd[i, 1] * by + rd[i, 2] * bz)
    pose[3, 0], pose[3, 1], pose[3, 2], pose[3, 3] = 0.0, 0.0, 0.0, 1.0
    q_new, res = np.empty(7), np.zeros(2)
    inverse_kernel(ik_w, ik_pts, ik_tool0_inv, ik_branch, ik_lengths, pose, s[S_PHI], q_new, res)
    ok = res[0] == OK
    if ok:
        for j in range(7):
            q_new[j] = min(max(q_new[j], lo[j] + LIMIT_MARGIN_RAD), hi[j] - LIMIT_MARGIN_RAD)
            if abs(q_new[j] - s[S_QV + j]) > MAX_IK_STEP_RAD:
                ok = False
    if ok:
        for j in range(7):
            step = TARGET_SPEED_RADPS[j] * dt
            s[S_QV + j] = min(max(q_new[j], s[S_QV + j] - step), s[S_QV + j] + step)
        for i in range(3):
            s[S_ZV + i] = s[S_Z + i]
        for i in range(9):
            s[S_RV + i] = s[S_R + i]
        s[S_PHIV] = s[S_PHI]
    else:  # hold the last valid target; the integrators go back to it (no windup beyond it)
        s[S_REFUSED] += 1.0
        for i in range(3):
            s[S_Z + i] = s[S_ZV + i]
        for i in range(9):
            s[S_R + i] = s[S_RV + i]
        s[S_PHI] = s[S_PHIV]
    _output(s, dt, q_des, qd_des)
    return ok


@jit.kernel
def _output(s, dt, q_des, qd_des) -> None:
    """q_des = the last valid target; qd_des its low-passed rate (the PID's velocity reference)."""
    a = dt / (dt + 1.0 / (2.0 * math.pi * FILTER_HZ))
    for j in range(7):
        q_des[j] = s[S_QV + j]
        s[S_QD + j] += a * ((s[S_QV + j] - s[S_QP + j]) / dt - s[S_QD + j])
        s[S_QP + j] = s[S_QV + j]
        qd_des[j] = s[S_QD + j]


@jit.kernel
def task_reset_kernel(s, links, tool_rotation, phi_meas, q) -> None:
    """The state at the current pose: no lead, no filtered force, the target where the arm is."""
    for i in range(N_TASK_STATE):
        s[i] = 0.0
    for i in range(3):
        s[S_Z + i] = links[4, i, 3]
        s[S_ZV + i] = links[4, i, 3]
        for j in range(3):
            s[S_R + 3 * i + j] = tool_rotation[i, j]
            s[S_RV + 3 * i + j] = tool_rotation[i, j]
    s[S_PHI] = phi_meas if math.isfinite(phi_meas) else 0.0
    s[S_PHIV] = s[S_PHI]
    for j in range(7):
        s[S_QV + j] = q[j]
        s[S_QP + j] = q[j]


# ------------------------------------------------------------------ joint space (section 4.1.2)
# parameters: k_i shoulder/elbow, k_i wrist (rad/(N m s)), k_p (rad/(N m)), k_d (s), max error (rad),
# decay (1/s), weights (4)
(J_KI_ARM, J_KI_WRIST, J_KP, J_KD, J_MAXE, J_DECAY, J_W0) = range(7)
N_JOINT_PARAMS = 11
# state: z (7), filtered Gamma (7), previous q_d (7), qd_d (7), the last q_d as the valid target (7)
N_JOINT_STATE = 35


@jit.kernel
def joint_torque_kernel(wrench_world, jac, sensor_index, p, out) -> None:
    """Eq. 4.25-4.30: Gamma (7,) = sum_k w_k J_k^T F_k, each Jacobian (6 x 7, zero columns beyond
    its link: the "appended zeros" of eq. 4.30) at its sensor's origin, world-aligned."""
    for j in range(7):
        out[j] = 0.0
    for k in range(4):
        jk = jac[sensor_index[k]]
        w = p[J_W0 + k]
        for j in range(7):
            t = 0.0
            for i in range(6):
                t += jk[i, j] * wrench_world[k, i]
            out[j] += w * t


@jit.kernel
def joint_step_kernel(p, dt, wrench_world, jac, sensor_index, q, qd, lo, hi, s, q_des, qd_des) -> None:
    """One tick of joint-space admittance (eq. 4.25-4.31): z' = k_i Gamma per joint, its lead over
    q decayed and saturated at p[J_MAXE], z kept inside the joint limits (anti-windup);
    q_des = z + k_p Gamma - k_d qd, clamped into the limits; qd_des its low-passed rate."""
    gam = np.empty(7)
    joint_torque_kernel(wrench_world, jac, sensor_index, p, gam)
    a = dt / (dt + 1.0 / (2.0 * math.pi * FILTER_HZ))
    keep = 1.0 - p[J_DECAY] * dt
    for j in range(7):
        s[7 + j] += a * (gam[j] - s[7 + j])
        g = s[7 + j]
        k_i = p[J_KI_ARM] if j < 4 else p[J_KI_WRIST]
        e = (s[j] + dt * k_i * g - q[j]) * keep
        e = min(max(e, -p[J_MAXE]), p[J_MAXE])
        z = min(max(q[j] + e, lo[j] + LIMIT_MARGIN_RAD), hi[j] - LIMIT_MARGIN_RAD)
        s[j] = z
        qd_j = min(max(z + p[J_KP] * g - p[J_KD] * qd[j], lo[j] + LIMIT_MARGIN_RAD), hi[j] - LIMIT_MARGIN_RAD)
        s[28 + j] = qd_j
        q_des[j] = qd_j
        s[21 + j] += a * ((qd_j - s[14 + j]) / dt - s[21 + j])
        s[14 + j] = qd_j
        qd_des[j] = s[21 + j]


@jit.kernel
def joint_reset_kernel(s, q) -> None:
    for i in range(N_JOINT_STATE):
        s[i] = 0.0
    for j in range(7):
        s[j] = q[j]
        s[14 + j] = q[j]
        s[28 + j] = q[j]


# ------------------------------------------------------------------ the baseline: admittance at the handle
# parameters: mass (kg), damping (N s/m), stiffness (N/m), inertia (kg m^2), rotational damping (N m s/rad),
# rotational stiffness (N m/rad), max error (m; rad for the rotation), DLS damping (m)
(H_M, H_D, H_K, H_I, H_DR, H_KR, H_MAXE, H_DLS) = range(8)
N_HANDLE_PARAMS = 8
# state: x_d (3), R_d (9), v (6), anchor position (3), anchor R (9), q_d (7)
N_HANDLE_STATE = 37
MAX_ROTATION_LEAD_RAD = 0.3


@jit.kernel
def _solve6(a, b, out) -> None:
    """Solve a x = b for a symmetric positive definite (6, 6) a by Cholesky (a is overwritten)."""
    n = 6
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= a[j, k] * a[j, k]
        d = math.sqrt(max(d, 1e-300))
        a[j, j] = d
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= a[i, k] * a[j, k]
            a[i, j] = t / d
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= a[i, k] * out[k]
        out[i] = t / a[i, i]
    for i in range(n - 1, -1, -1):
        t = out[i]
        for k in range(i + 1, n):
            t -= a[k, i] * out[k]
        out[i] = t / a[i, i]


@jit.kernel
def handle_step_kernel(p, dt, wrench_world, frames, jac, handle_index, q, qd, lo, hi, s, q_des, qd_des) -> None:
    """One tick of the single-sensor baseline: M v' = F_h - D v - K (x_d - anchor) (translation and
    rotation alike, world frame, at the handle sensor), x_d integrated from v; the joints
    q_d = q + J^+ e (e: the 6-D error of x_d from the handle, saturated), qd_d = J^+ v, J^+ the
    damped least-squares inverse of the handle's Jacobian: the null space (the elbow) has no
    stiffness (its target follows the measured joints), only the PID's damping."""
    fh = wrench_world[HANDLE]
    o = frames[handle_index]
    rd = s[3:12].reshape(3, 3)
    ra = s[21:30].reshape(3, 3)
    err, tmp = np.empty(3), np.empty((3, 3))
    # the spring's rotation error: R_d R_anchor^T
    for i in range(3):
        for j in range(3):
            tmp[i, j] = rd[i, 0] * ra[j, 0] + rd[i, 1] * ra[j, 1] + rd[i, 2] * ra[j, 2]
    _log_so3(tmp, err)
    for i in range(3):
        acc = (fh[i] - p[H_D] * s[12 + i] - p[H_K] * (s[i] - s[18 + i])) / p[H_M]
        s[12 + i] += dt * acc
        acc = (fh[3 + i] - p[H_DR] * s[15 + i] - p[H_KR] * err[i]) / p[H_I]
        s[15 + i] += dt * acc
        s[i] += dt * s[12 + i]
    inc = np.empty((3, 3))
    _exp_so3(dt * s[15], dt * s[16], dt * s[17], inc)
    for i in range(3):
        for j in range(3):
            tmp[i, j] = inc[i, 0] * rd[0, j] + inc[i, 1] * rd[1, j] + inc[i, 2] * rd[2, j]
    # the 6-D error of the target from the handle, saturated (anti-windup): position, then rotation
    e6 = np.empty(6)
    e2 = 0.0
    for i in range(3):
        e6[i] = s[i] - o[i, 3]
        e2 += e6[i] * e6[i]
    if e2 > p[H_MAXE] * p[H_MAXE]:
        k = p[H_MAXE] / math.sqrt(e2)
        for i in range(3):
            e6[i] *= k
            s[i] = o[i, 3] + e6[i]
    for i in range(3):
        for j in range(3):
            inc[i, j] = tmp[i, 0] * o[j, 0] + tmp[i, 1] * o[j, 1] + tmp[i, 2] * o[j, 2]
    _log_so3(inc, err)
    th = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
    k = MAX_ROTATION_LEAD_RAD / th if th > MAX_ROTATION_LEAD_RAD else 1.0
    for i in range(3):
        e6[3 + i] = k * err[i]
    _exp_so3(k * err[0], k * err[1], k * err[2], inc)
    for i in range(3):
        for j in range(3):
            rd[i, j] = inc[i, 0] * o[0, j] + inc[i, 1] * o[1, j] + inc[i, 2] * o[2, j]
    # J^+ = J^T (J J^T + mu^2 I)^-1 on the error and on the velocity
    jh = jac[handle_index]
    a6, rhs, y = np.empty((6, 6)), np.empty((2, 6)), np.empty((2, 6))
    for i in range(6):
        rhs[0, i] = e6[i]
        rhs[1, i] = s[12 + i]
    mu2 = p[H_DLS] * p[H_DLS]
    for r in range(2):
        for i in range(6):
            for j in range(6):
                t = mu2 if i == j else 0.0
                for c in range(7):
                    t += jh[i, c] * jh[j, c]
                a6[i, j] = t
        _solve6(a6, rhs[r], y[r])
    for c in range(7):
        dq, vq = 0.0, 0.0
        for i in range(6):
            dq += jh[i, c] * y[0, i]
            vq += jh[i, c] * y[1, i]
        qd_c = min(max(q[c] + dq, lo[c] + LIMIT_MARGIN_RAD), hi[c] - LIMIT_MARGIN_RAD)
        s[30 + c] = qd_c
        q_des[c] = qd_c
        qd_des[c] = vq


@jit.kernel
def handle_reset_kernel(s, frames, handle_index, q) -> None:
    for i in range(N_HANDLE_STATE):
        s[i] = 0.0
    o = frames[handle_index]
    for i in range(3):
        s[i] = o[i, 3]
        s[18 + i] = o[i, 3]
        for j in range(3):
            s[3 + 3 * i + j] = o[i, j]
            s[21 + 3 * i + j] = o[i, j]
    for j in range(7):
        s[30 + j] = q[j]
