"""Task-space admittance (section 4.1.1): the four sensors' wrenches move the wrist's position,
the hand's orientation and the elbow's swivel, and the closed-form IK turns the target into
joint angles. One compiled step (``step_kernel``) over a state vector (``S_*``); vectors and
rotations are ``controller.vec3`` tuples. The choices against the printed equations are in
docs/admittance.md; in short:

- eq. 4.1 in any frame: the cuff force's radial part (along shoulder -> cuff) is resisted and
  dropped; the tangential part is carried to the wrist by the rotation that turns the cuff's
  radius onto the wrist's (``upper_force_at_wrist``);
- eq. 4.6 with per-sensor weights, or in the share ``P_STATICS`` the wrist force whose torques on
  joints 1-4 are the sensors' (``statics_force_at_wrist``): eq. 4.6's sum reads a push of the
  humerus's rotation against its own direction (the upper cuff's reaction outweighs the hand's);
  f_ref renders a virtual table top;
- eq. 4.7 as an integrator z' = k_i f_e whose lead over the wrist decays at ``decay`` and
  saturates at ``max_lead`` (anti-windup), plus the spring term k_p f_e and -k_d x';
- eq. 4.10 with the forearm cuff's moment about joint 5's axis added to the handle's and the
  tip's: the cuff rides on link 5, so the patient turns the hand through it (pronation);
- eq. 4.13-4.16 with the gain and the time step written out (a torque is not an angle):
  R_d <- exp(k_o tau_w dt) R_d, its lead over the hand's orientation decayed and saturated;
- eq. 4.24 the same integrator about the shoulder-wrist axis; with swivel support (eq. 5.45) its
  lead is over the predicted swivel and returns to it (``controller.admittance.swivel``);
- near a straight elbow the joint-space law takes over (``JOINT_BELOW_RAD``, a cross-fade);
- the lead's radial part limited to what turns the elbow by ``MAX_ELBOW_LEAD_RAD`` (near a straight
  elbow a centimetre of radial lead is radians of elbow); the wrist target kept in the shell with
  the elbow at least ``MIN_ELBOW_RAD`` flexed, the IK's
  answer clamped inside the joint limits and speed-limited; a refusal of the IK or an answer
  that would jump (a branch change) holds the last valid target and pulls the integrators back;
  ``REANCHOR_AFTER`` refusals in a row start the target again from the arm's pose (never a lock).
- variable gain (beyond the dissertation, its section 4.4 trade-off): k_i from ``gain_near`` at
  the target to k_i far from it or with a fast hand.
"""

from __future__ import annotations

import math

from controller import jit
from controller import vec3 as v3
from controller.admittance import (FOREARM, HANDLE, LIMIT_MARGIN_RAD, TIP, UPPER, clamp, filter_fraction, mat_at,
                                   origin, put_mat, put_vec, rotation_of, vec_at)
from controller.admittance.joint import torque_kernel
from controller.ik import OK, inverse_kernel

MIN_ELBOW_RAD = math.radians(5.0)  # the wrist target never asks for a straighter elbow (swivel undefined)
MAX_ELBOW_LEAD_RAD = 0.1  # the position lead never asks the elbow for more than this ahead of where it is
# Near a straight elbow (section 1.3's joint 3-5 singularity) the task-space law is ill-conditioned:
# the patient's rest posture (4-10 deg of elbow flexion on the mock) faulted it on joint 4's or 7's
# speed in most protocol runs. Below JOINT_BELOW_RAD of flexion the joint-space law (eq. 4.31)
# takes over, above TASK_ABOVE_RAD the task-space law again (hysteresis), each handover a
# cross-fade of HANDOVER_S with both laws running, the idle one kept at the current pose.
JOINT_BELOW_RAD, TASK_ABOVE_RAD, HANDOVER_S = math.radians(12.0), math.radians(18.0), 0.2
MAX_IK_STEP_RAD = 0.05  # a larger change of the IK's answer in one tick is a branch change: refused
# the target's joint speed (rad/s), under the supervisor's limits (2.5-5): near a straight elbow a
# small task-space step is a large joint step, and the PID would follow it into a velocity fault
TARGET_SPEED_RADPS = (1.8, 1.8, 2.2, 1.8, 3.0, 3.5, 3.5)
# The statics' damping: the task law moves joint 4 at k_i / (sigma^2 + lambda^2) rad/s per N m of elbow
# torque, sigma the wrist Jacobian's radial singular value (0 at a straight elbow). With lambda^2 =
# k_i / ELBOW_GAIN (the joint law's largest arm gain, 1.5 rad/(N m s)) it never asks more than the joint
# law can, at any assistance level (``statics_damping_m2``; tests/controller/test_admittance.py).
ELBOW_GAIN = 1.5


def statics_damping_m2(gain):
    """lambda^2 (m^2) of ``statics_force_at_wrist`` for the task gain k_i (m/(N s)); from the gain
    set, not the soft start's ramp (which would take lambda to 0 at the press)."""
    return gain / ELBOW_GAIN

# the parameter vector (``controller.admittance.modes`` packs it)
(P_KI, P_KP, P_KD, P_MAXE, P_DECAY, P_KO, P_MAXO, P_KS, P_MAXS, P_W0, P_W1, P_W2, P_W3, P_TABLE_Z, P_TABLE_K,
 P_VG, P_KNEAR, P_DNEAR, P_DFAR, P_VFAST, P_KPS, P_STATICS, P_DAMP2) = range(23)
N_PARAMS = 23
# the state vector: z (3), R_d (9), phi_z, filtered f_e (3), tau_w (3), tau_n, the joint target q_d (7: the
# IK's last valid answer approached at TARGET_SPEED_RADPS), the previous q_d (7), qd_d (7), the valid z (3),
# R_d (9), phi_z, ticks refused, the IK's last valid answer (7), ticks refused in a row
S_Z, S_R, S_PHI, S_F, S_TW, S_TN, S_QV, S_QP, S_QD, S_ZV, S_RV, S_PHIV, S_REFUSED, S_QIK, S_RUN = (
    0, 3, 12, 13, 16, 19, 20, 27, 34, 41, 44, 53, 54, 55, 62)
N_STATE = 63
REANCHOR_AFTER = 50  # ticks refused in a row: the task target starts again from where the arm is
N_WORK = 32  # scratch: the IK's pose (16), its answer (7), its result (2), the sensors' joint torques (7)
W_GAMMA = 25  # where the joint torques start in it


@jit.inline
def _unit(a):
    return v3.scale(1.0 / v3.norm(a), a)


@jit.inline
def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


@jit.inline
def upper_force_at_wrist(f, sensor, shoulder, wrist):
    """Eq. 4.1 generalised: the cuff force ``f`` at ``sensor`` without its radial part, turned
    about the normal of the (shoulder, sensor, wrist) plane by the angle from the sensor's radius
    to the wrist's: tangent to the wrist's sphere about the shoulder."""
    u, w = _unit(v3.sub(sensor, shoulder)), _unit(v3.sub(wrist, shoulder))
    t = v3.reject(f, u)
    normal = v3.cross(u, w)
    s = v3.norm(normal)
    if s < 1e-9:  # radii aligned (a straight arm): nothing to turn
        return t
    return v3.matvec(v3.rotation(v3.scale(1.0 / s, normal), math.atan2(s, v3.dot(u, w))), t)


@jit.inline
def _moment(wrench, k, at, about):
    """Sensor k's torque about the point ``about``: tau_k + (at - about) x f_k (eq. 4.10, 4.21)."""
    f = (wrench[k, 0], wrench[k, 1], wrench[k, 2])
    return v3.add((wrench[k, 3], wrench[k, 4], wrench[k, 5]), v3.cross(v3.sub(at, about), f))


@jit.inline
def inputs(wrench, frames, sensor_index, shoulder, wrist, forearm_axis, p):
    """Eq. 4.1-4.6, 4.10-4.12, 4.17-4.23 (wrenches in the world frame, about each sensor's origin):
    the force error at the wrist f_e, the torque about the wrist tau_w from handle and tip, and the
    torque about the swivel axis tau_n from the cuffs, each sensor weighed by p[P_W0 + k].
    tau_w also takes the forearm cuff's moment about ``forearm_axis`` (joint 5's, through the wrist):
    the cuff rides on link 5, so a patient turning the forearm turns the hand through it (eq. 4.10
    leaves it out: without it the cuff resisted every pronation, docs/admittance.md). f_e is eq.
    4.6's sum without f_ref (``table_force``)."""
    at = (origin(frames[sensor_index[UPPER]]), origin(frames[sensor_index[FOREARM]]),
          origin(frames[sensor_index[HANDLE]]), origin(frames[sensor_index[TIP]]))
    fu = (wrench[UPPER, 0], wrench[UPPER, 1], wrench[UPPER, 2])
    f_e = v3.scale(p[P_W0], upper_force_at_wrist(fu, at[UPPER], shoulder, wrist))
    for k in (FOREARM, HANDLE, TIP):
        f_e = v3.add(f_e, v3.scale(p[P_W0 + k], (wrench[k, 0], wrench[k, 1], wrench[k, 2])))
    tau_w = v3.add(v3.scale(p[P_W0 + HANDLE], _moment(wrench, HANDLE, at[HANDLE], wrist)),
                   v3.scale(p[P_W0 + TIP], _moment(wrench, TIP, at[TIP], wrist)))
    turn = p[P_W0 + FOREARM] * v3.dot(_moment(wrench, FOREARM, at[FOREARM], wrist), forearm_axis)
    tau_w = v3.add(tau_w, v3.scale(turn, forearm_axis))
    n = _unit(v3.sub(wrist, shoulder))
    tau_n = (p[P_W0 + UPPER] * v3.dot(_moment(wrench, UPPER, at[UPPER], shoulder), n)
             + p[P_W0 + FOREARM] * v3.dot(_moment(wrench, FOREARM, at[FOREARM], shoulder), n))
    return f_e, tau_w, tau_n


@jit.inline
def table_force(p, tool_z):
    """f_ref (section 1.5.3): a table top at z = p[P_TABLE_Z], stiffness p[P_TABLE_K] N/m, under the
    tool point at height ``tool_z``; f_e = f - f_ref, f_ref = -K depth z (the patient pushes K depth
    down to hold it)."""
    depth = p[P_TABLE_Z] - tool_z
    return (0.0, 0.0, p[P_TABLE_K] * depth if depth > 0.0 else 0.0)


@jit.inline
def statics_force_at_wrist(gamma, links, axes_world, wrist, lam2):
    """The wrist force f whose torques on joints 1-4 best match ``gamma`` (7,), the sensors' joint
    torques of eq. 4.25-4.30: f = (J J^T + lambda^2 I)^-1 J gamma[:4], J (3 x 4) the wrist's
    Jacobian of joints 1-4 (the damped least squares of J^T f = gamma[:4]; ``lam2`` lambda^2, m^2,
    ``statics_damping_m2``). What joints 1-4 feel along the swivel, which moves no wrist, is eq.
    4.21-4.23's tau_n."""
    b = (0.0, 0.0, 0.0)
    m = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    for j in range(4):
        c = v3.cross(vec_at(axes_world[j], 0), v3.sub(wrist, origin(links[j])))
        b = v3.add(b, v3.scale(gamma[j], c))
        for r in range(3):
            for k in range(3):
                m[r][k] += c[r] * c[k]
    r0, r1, r2 = (m[0][0] + lam2, m[0][1], m[0][2]), (m[1][0], m[1][1] + lam2, m[1][2]), (m[2][0], m[2][1], m[2][2] + lam2)
    i0, i1, i2 = v3.cross(r1, r2), v3.cross(r2, r0), v3.cross(r0, r1)  # the symmetric inverse's rows, times det
    det = v3.dot(r0, i0)
    return (v3.dot(i0, b) / det, v3.dot(i1, b) / det, v3.dot(i2, b) / det)


@jit.inline
def _gain(p, tool, target, speed):
    """k_i: fixed, or (variable gain) ``gain_near`` within ``near`` of the target, k_i beyond ``far``
    or once the hand is faster than ``fast`` (a fast hand is in free space, even near the target)."""
    if p[P_VG] <= 0.0:
        return p[P_KI]
    sigma = 1.0
    if math.isfinite(target[0]):
        d = v3.norm(v3.sub(tool, (target[0], target[1], target[2])))
        sigma = clamp((d - p[P_DNEAR]) / (p[P_DFAR] - p[P_DNEAR]), 0.0, 1.0)
    sigma = max(sigma, min(1.0, speed / p[P_VFAST]))
    return p[P_KNEAR] + (p[P_KI] - p[P_KNEAR]) * sigma


@jit.inline
def _elbow_limited(lead, shoulder, wrist, upper, lower):
    """The lead's radial part (along shoulder -> wrist) limited to what turns the elbow by at most
    MAX_ELBOW_LEAD_RAD: d(d)/d(theta_4) = U L sin(theta_4) / d (the cosine law), which vanishes at
    a straight elbow, where a centimetre of radial lead would ask for radians of elbow."""
    r = v3.sub(wrist, shoulder)
    d = v3.norm(r)
    n = v3.scale(1.0 / d, r)
    cos_e = clamp((upper * upper + lower * lower - d * d) / (2.0 * upper * lower), -1.0, 1.0)
    most = MAX_ELBOW_LEAD_RAD * upper * lower * math.sqrt(1.0 - cos_e * cos_e) / d
    radial = v3.dot(lead, n)
    return v3.add(v3.reject(lead, n), v3.scale(clamp(radial, -most, most), n))


@jit.inline
def _in_shell(x, shoulder, upper, lower):
    """``x`` moved along its radius from the shoulder into [|U - L| + 1 cm, the reach with the
    elbow flexed MIN_ELBOW_RAD]."""
    r_max = math.sqrt(upper * upper + lower * lower + 2.0 * upper * lower * math.cos(MIN_ELBOW_RAD))
    r_min = abs(upper - lower) + 0.01
    d = v3.sub(x, shoulder)
    r = v3.norm(d)
    if r_min <= r <= r_max:
        return x
    return v3.add(shoulder, v3.scale(clamp(r, r_min, r_max) / max(r, 1e-9), d))


@jit.kernel
def step_kernel(p, dt, wrench, jac, frames, sensor_index, tool_index, links, axes_world, q, qd, phi_meas, target, phi_eq,
                ik_w, ik_pts, ik_tool0_inv, ik_branch, ik_lengths, wrist_in_tool, lo, hi, s, work, q_des, qd_des) -> bool:
    """One tick on the state ``s`` (N_STATE,); writes q_des, qd_des (7,). Returns False when the IK
    refused (the last valid target held). ``jac``: the frames' Jacobians (the statics' joint torques);
    ``target`` (3,): the active target (NaN: none);
    ``phi_eq``: the predicted swivel of eq. 5.45 (NaN: the swivel integrator of eq. 4.24 instead);
    ``wrist_in_tool`` (3,): the wrist point in the tool's frame; ``work`` (N_WORK,): scratch."""
    shoulder, wrist, tool = origin(links[0]), origin(links[4]), frames[tool_index]
    f_e, tau_w, tau_n = inputs(wrench, frames, sensor_index, shoulder, wrist, vec_at(axes_world[4], 0), p)
    share = p[P_STATICS]  # of the force error read from the joint torques; the rest eq. 4.6's sum
    if share > 0.0:
        gamma = work[W_GAMMA:W_GAMMA + 7]
        torque_kernel(wrench, jac, sensor_index, p[P_W0:P_W0 + 4], gamma)
        f_e = v3.add(v3.scale(1.0 - share, f_e), v3.scale(share, statics_force_at_wrist(gamma, links, axes_world, wrist,
                                                                                  p[P_DAMP2])))
    f_e = v3.add(f_e, table_force(p, tool[2, 3]))
    a = filter_fraction(dt)
    f = v3.add(vec_at(s, S_F), v3.scale(a, v3.sub(f_e, vec_at(s, S_F))))
    tw = v3.add(vec_at(s, S_TW), v3.scale(a, v3.sub(tau_w, vec_at(s, S_TW))))
    put_vec(s, S_F, f)
    put_vec(s, S_TW, tw)
    s[S_TN] += a * (tau_n - s[S_TN])
    v = (0.0, 0.0, 0.0)  # the wrist's velocity: joints 1-4 move it
    for j in range(4):
        v = v3.add(v, v3.scale(qd[j], v3.cross(vec_at(axes_world[j], 0), v3.sub(wrist, origin(links[j])))))
    keep = 1.0 - p[P_DECAY] * dt
    # position (eq. 4.7): integrate, decay and saturate the lead over the wrist
    lead = v3.scale(keep, v3.sub(v3.add(vec_at(s, S_Z), v3.scale(dt * _gain(p, origin(tool), target, v3.norm(v)), f)),
                                 wrist))
    if v3.norm(lead) > p[P_MAXE]:
        lead = v3.scale(p[P_MAXE] / v3.norm(lead), lead)
    lead = _elbow_limited(lead, shoulder, wrist, ik_lengths[0], ik_lengths[1])
    z = v3.add(wrist, lead)
    put_vec(s, S_Z, z)
    xd = _in_shell(v3.sub(v3.add(z, v3.scale(p[P_KP], f)), v3.scale(p[P_KD], v)), shoulder, ik_lengths[0],
                   ik_lengths[1])
    # orientation (eq. 4.10-4.16): its lead over the hand's orientation decayed and saturated
    rt = rotation_of(tool)
    err = v3.log_rotation(v3.matmul_t(v3.matmul(v3.exp_rotation(v3.scale(p[P_KO] * dt, tw)), mat_at(s, S_R)), rt))
    th = v3.norm(err)
    rd = v3.matmul(v3.exp_rotation(v3.scale(keep if th * keep <= p[P_MAXO] else p[P_MAXO] / th, err)), rt)
    put_mat(s, S_R, rd)
    # swivel (eq. 4.21-4.24): the same integrator about the shoulder-wrist axis; or (eq. 5.45) its
    # lead over the predicted swivel phi_eq instead of the arm's, returning to phi_eq at p[P_KPS] /s
    phi_ref = phi_meas if math.isfinite(phi_meas) else s[S_PHI]
    if math.isfinite(phi_eq):
        lead_phi = _wrap(s[S_PHI] + dt * p[P_KS] * s[S_TN] - phi_eq) * (1.0 - p[P_KPS] * dt)
        s[S_PHI] = _wrap(phi_eq + clamp(lead_phi, -p[P_MAXS], p[P_MAXS]))
    else:
        lead_phi = clamp(_wrap(s[S_PHI] + dt * p[P_KS] * s[S_TN] - phi_ref) * keep, -p[P_MAXS], p[P_MAXS])
        s[S_PHI] = _wrap(phi_ref + lead_phi)
    # the target's tool pose: rotation R_d, placed so that its wrist lands on xd; then the IK
    pose, q_new, res = work[:16].reshape(4, 4), work[16:23], work[23:25]
    t = v3.sub(xd, v3.matvec(rd, (wrist_in_tool[0], wrist_in_tool[1], wrist_in_tool[2])))
    for i in range(3):
        pose[i, 0], pose[i, 1], pose[i, 2], pose[i, 3] = rd[i][0], rd[i][1], rd[i][2], t[i]
    pose[3, 0], pose[3, 1], pose[3, 2], pose[3, 3] = 0.0, 0.0, 0.0, 1.0
    inverse_kernel(ik_w, ik_pts, ik_tool0_inv, ik_branch, ik_lengths, pose, s[S_PHI], q_new, res)
    ok = res[0] == OK
    if ok:  # a jump from the IK's last answer is a branch change
        for j in range(7):
            q_new[j] = clamp(q_new[j], lo[j] + LIMIT_MARGIN_RAD, hi[j] - LIMIT_MARGIN_RAD)
            ok = ok and abs(q_new[j] - s[S_QIK + j]) <= MAX_IK_STEP_RAD
    if ok:
        s[S_QIK:S_QIK + 7] = q_new
        s[S_ZV:S_PHIV + 1] = s[S_Z:S_PHI + 1]
        s[S_RUN] = 0.0
    else:  # hold the last valid answer; the integrators go back to it (no windup beyond it)
        s[S_REFUSED] += 1.0
        s[S_RUN] += 1.0
        s[S_Z:S_PHI + 1] = s[S_ZV:S_PHIV + 1]
        if s[S_RUN] >= REANCHOR_AFTER:  # never a lock: start again from the arm's pose (q_d goes there
            put_vec(s, S_Z, wrist)     # at its speed limit)
            put_mat(s, S_R, rt)
            s[S_PHI] = phi_ref
            s[S_ZV:S_PHIV + 1] = s[S_Z:S_PHI + 1]
            s[S_QIK:S_QIK + 7] = q
            s[S_RUN] = 0.0
    # out: the joint target approaching the valid answer at TARGET_SPEED_RADPS, its low-passed rate
    # as the PID's velocity reference
    for j in range(7):
        step = TARGET_SPEED_RADPS[j] * dt
        s[S_QV + j] = clamp(s[S_QIK + j], s[S_QV + j] - step, s[S_QV + j] + step)
        q_des[j] = s[S_QV + j]
        s[S_QD + j] += a * ((s[S_QV + j] - s[S_QP + j]) / dt - s[S_QD + j])
        s[S_QP + j] = s[S_QV + j]
        qd_des[j] = s[S_QD + j]
    return ok


@jit.kernel
def blend_kernel(share, q_task, qd_task, q_joint, qd_joint, q_out, qd_out, damping, qd, tau_ff) -> None:
    """The target: ``share`` of the task-space law's and the rest of the joint-space law's; and
    ``damping`` (7,) N m s/rad against the target's rate added to the feed-forward ``tau_ff``
    (joint 5's: ``controller.admittance.modes.JOINT5_DAMPING_NMS``)."""
    for j in range(7):
        q_out[j] = share * q_task[j] + (1.0 - share) * q_joint[j]
        qd_out[j] = share * qd_task[j] + (1.0 - share) * qd_joint[j]
        tau_ff[j] += damping[j] * (qd_out[j] - qd[j])


@jit.kernel
def reset_kernel(s, links, tool_frame, phi_meas, q) -> None:
    """The state at the current pose: no lead, no filtered force, the target where the arm is."""
    s[:] = 0.0
    put_vec(s, S_Z, origin(links[4]))
    put_mat(s, S_R, rotation_of(tool_frame))
    s[S_PHI] = phi_meas if math.isfinite(phi_meas) else 0.0
    s[S_ZV:S_PHIV + 1] = s[S_Z:S_PHI + 1]
    s[S_QV:S_QV + 7] = q
    s[S_QP:S_QP + 7] = q
    s[S_QIK:S_QIK + 7] = q
