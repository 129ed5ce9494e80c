"""The single-sensor baseline: admittance at the handle in the style of ros2_control's
``admittance_controller``, for comparison with the four-sensor modes. A mass-damper(-spring) in
task space, M v' = F_h - D v - K (x_d - x_0) (translation and rotation alike, world frame, at
the handle sensor, x_0 where the trial started), the joints from a damped least-squares inverse
of the handle's Jacobian: q_d = q + J^+ e (e the saturated 6-D error of x_d from the handle),
qd_d = J^+ v. The null space (the elbow's swivel) has no stiffness, its target follows the
measured joints; only the PID's damping acts on it."""

from __future__ import annotations

import math

from controller import jit
from controller import vec3 as v3
from controller.admittance import HANDLE, LIMIT_MARGIN_RAD, clamp, mat_at, origin, put_mat, put_vec, rotation_of, vec_at

MAX_ROTATION_LEAD_RAD = 0.3
DLS_DAMPING = 0.05  # m (and rad): J^+ = J^T (J J^T + mu^2 I)^-1
# the parameter vector: mass (kg), damping (N s/m), stiffness (N/m), inertia (kg m^2), rotational
# damping (N m s/rad), rotational stiffness (N m/rad), the largest lead (m)
P_M, P_D, P_K, P_I, P_DR, P_KR, P_MAXE = range(7)
N_PARAMS = 7
# the state vector: x_d (3), R_d (9), v (6: linear, angular), x_0 (3), R_0 (9)
S_X, S_R, S_V, S_X0, S_R0 = 0, 3, 12, 18, 21
N_STATE = 30
N_WORK = 36 + 24  # scratch: J J^T + mu^2 I (6, 6), two right-hand sides and solutions (4, 6)


@jit.kernel
def solve6_kernel(a, b, out) -> None:
    """Solve a x = b for a symmetric positive definite (6, 6) ``a`` by Cholesky (``a`` overwritten)."""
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
def step_kernel(p, dt, wrench, frames, jac, handle_index, q, lo, hi, s, work, q_des, qd_des) -> None:
    """One tick on the state ``s`` (N_STATE,); writes q_des, qd_des (7,); ``work`` (N_WORK,) scratch."""
    o = frames[handle_index]
    handle, r_handle = origin(o), rotation_of(o)
    rd = mat_at(s, S_R)
    spring = v3.log_rotation(v3.matmul_t(rd, mat_at(s, S_R0)))
    force, torque = (wrench[HANDLE, 0], wrench[HANDLE, 1], wrench[HANDLE, 2]), (wrench[HANDLE, 3], wrench[HANDLE, 4],
                                                                                 wrench[HANDLE, 5])
    v, w = vec_at(s, S_V), vec_at(s, S_V + 3)
    v = v3.add(v, v3.scale(dt / p[P_M], v3.sub(v3.sub(force, v3.scale(p[P_D], v)),
                                                v3.scale(p[P_K], v3.sub(vec_at(s, S_X), vec_at(s, S_X0))))))
    w = v3.add(w, v3.scale(dt / p[P_I], v3.sub(v3.sub(torque, v3.scale(p[P_DR], w)), v3.scale(p[P_KR], spring))))
    put_vec(s, S_V, v)
    put_vec(s, S_V + 3, w)
    # x_d integrated, its 6-D lead over the handle saturated (anti-windup)
    lead = v3.sub(v3.add(vec_at(s, S_X), v3.scale(dt, v)), handle)
    if v3.norm(lead) > p[P_MAXE]:
        lead = v3.scale(p[P_MAXE] / v3.norm(lead), lead)
    put_vec(s, S_X, v3.add(handle, lead))
    turn = v3.log_rotation(v3.matmul_t(v3.matmul(v3.exp_rotation(v3.scale(dt, w)), rd), r_handle))
    th = v3.norm(turn)
    if th > MAX_ROTATION_LEAD_RAD:
        turn = v3.scale(MAX_ROTATION_LEAD_RAD / th, turn)
    put_mat(s, S_R, v3.matmul(v3.exp_rotation(turn), r_handle))
    # the joints: J^+ on the lead (position) and on the velocity (rate)
    jh = jac[handle_index]
    a6, rhs, y = work[:36].reshape(6, 6), work[36:48].reshape(2, 6), work[48:60].reshape(2, 6)
    for i in range(3):
        rhs[0, i], rhs[0, 3 + i], rhs[1, i], rhs[1, 3 + i] = lead[i], turn[i], v[i], w[i]
    for r in range(2):
        for i in range(6):
            for j in range(6):
                t = DLS_DAMPING * DLS_DAMPING if i == j else 0.0
                for c in range(7):
                    t += jh[i, c] * jh[j, c]
                a6[i, j] = t
        solve6_kernel(a6, rhs[r], y[r])
    for c in range(7):
        dq, vq = 0.0, 0.0
        for i in range(6):
            dq += jh[i, c] * y[0, i]
            vq += jh[i, c] * y[1, i]
        q_des[c] = clamp(q[c] + dq, lo[c] + LIMIT_MARGIN_RAD, hi[c] - LIMIT_MARGIN_RAD)
        qd_des[c] = vq


@jit.kernel
def reset_kernel(s, handle_frame) -> None:
    s[:] = 0.0
    put_vec(s, S_X, origin(handle_frame))
    put_vec(s, S_X0, origin(handle_frame))
    put_mat(s, S_R, rotation_of(handle_frame))
    put_mat(s, S_R0, rotation_of(handle_frame))
