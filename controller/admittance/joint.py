"""Joint-space admittance (section 4.1.2): each sensor's wrench becomes joint torques through its
Jacobian (eq. 4.25-4.30), and the torques drive an integrator per joint (eq. 4.31), its lead over
the joint decayed and saturated and the joint limits as anti-windup."""

from __future__ import annotations

from controller import jit
from controller.admittance import LIMIT_MARGIN_RAD, clamp, filter_fraction

# the parameter vector: k_i of joints 1-4, of joints 5-7 (rad/(N m s)), k_p (rad/(N m)), k_d (s),
# the largest lead (rad), the decay (1/s), the sensors' weights (4)
P_KI_ARM, P_KI_WRIST, P_KP, P_KD, P_MAXE, P_DECAY, P_W0 = range(7)
N_PARAMS = 11
# the state vector: z (7), filtered Gamma (7), the previous q_d (7), qd_d (7)
S_Z, S_G, S_QP, S_QD = 0, 7, 14, 21
N_STATE = 28


@jit.kernel
def torque_kernel(wrench, jac, sensor_index, weights, out) -> None:
    """Eq. 4.25-4.30: Gamma (7,) = sum_k w_k J_k^T F_k, each Jacobian (6 x 7, zero columns beyond
    its link: the "appended zeros" of eq. 4.30) at its sensor's origin, world-aligned, as the
    wrenches are (about each sensor's origin); ``weights`` (4,) the w_k."""
    for j in range(7):
        t = 0.0
        for k in range(4):
            jk = jac[sensor_index[k]]
            tk = 0.0
            for i in range(6):
                tk += jk[i, j] * wrench[k, i]
            t += weights[k] * tk
        out[j] = t


@jit.kernel
def step_kernel(p, dt, wrench, jac, sensor_index, extra, q, qd, lo, hi, s, q_des, qd_des) -> None:
    """One tick (eq. 4.31): z' = k_i Gamma per joint, its lead over q decayed and saturated at
    p[P_MAXE], z inside the joint limits; q_des = z + k_p Gamma - k_d qd, inside the limits;
    qd_des its low-passed rate. Gamma is the sensors' torque plus ``extra`` (7,), a torque from
    elsewhere (the EMG mode's prediction, eq. 6.12); ``q_des`` receives Gamma before it is overwritten."""
    torque_kernel(wrench, jac, sensor_index, p[P_W0:P_W0 + 4], q_des)
    for j in range(7):
        q_des[j] += extra[j]
    a = filter_fraction(dt)
    keep = 1.0 - p[P_DECAY] * dt
    for j in range(7):
        lo_j, hi_j = lo[j] + LIMIT_MARGIN_RAD, hi[j] - LIMIT_MARGIN_RAD
        s[S_G + j] += a * (q_des[j] - s[S_G + j])
        g = s[S_G + j]
        k_i = p[P_KI_ARM] if j < 4 else p[P_KI_WRIST]
        lead = clamp((s[S_Z + j] + dt * k_i * g - q[j]) * keep, -p[P_MAXE], p[P_MAXE])
        s[S_Z + j] = clamp(q[j] + lead, lo_j, hi_j)
        target = clamp(s[S_Z + j] + p[P_KP] * g - p[P_KD] * qd[j], lo_j, hi_j)
        q_des[j] = target
        s[S_QD + j] += a * ((target - s[S_QP + j]) / dt - s[S_QD + j])
        s[S_QP + j] = target
        qd_des[j] = s[S_QD + j]


@jit.kernel
def reset_kernel(s, q) -> None:
    s[:] = 0.0
    s[S_Z:S_Z + 7] = q
    s[S_QP:S_QP + 7] = q
