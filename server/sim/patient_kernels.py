"""The virtual patient's compiled kernels (``server.sim.patient``, whose ``VirtualPatient`` owns
their arrays): one millisecond of its muscles' output, which the mock runs every tick, and its
controller's inverse dynamics and muscle sharing for a planned state."""

from __future__ import annotations

import numpy as np

from controller import jit
from controller.frames import links_kernel
from server.sim.dynamics import rnea_chain
from server.sim.muscles import static_optimisation_kernel, torques_kernel


@jit.kernel
def step_kernel(excitation, activation, dt_over_tau, act_delay, tau_delay, delay_at, tau_extra, q_eq, v_eq,
                k_intrinsic, b_intrinsic, q, qd, geometry, mid, work, out) -> None:
    """One millisecond of the patient's output: activation follows excitation (first order);
    the force of the activation one EMD ago through the muscles, the delayed residual and wrist
    torques, and the muscles' intrinsic impedance about the commanded posture, at once."""
    for m in range(activation.shape[0]):
        activation[m] += (excitation[m] - activation[m]) * dt_over_tau
    i = delay_at[0]
    delayed_a = np.empty(activation.shape[0])  # the oldest entries, due now, before they are overwritten
    for m in range(activation.shape[0]):
        delayed_a[m] = act_delay[i, m]
        act_delay[i, m] = activation[m]
    for j in range(7):
        out[j] = tau_delay[i, j] + k_intrinsic[j] * (q_eq[j] - q[j]) + b_intrinsic[j] * (v_eq[j] - qd[j])
        tau_delay[i, j] = tau_extra[j]
    delay_at[0] = (i + 1) % act_delay.shape[0]
    muscle = np.empty(4)
    torques_kernel(geometry, mid, delayed_a, q, qd, work, muscle)
    for j in range(4):
        out[j] += muscle[j]


@jit.kernel
def control_kernel(q0, q1, q2, q, qd, h, emd, axes, points, dyn, gravity, gains, max_torque, residual_fraction,
                   integral, geometry, mid, work, u_max, excitation, links, axes_world, scratch, v_plan, u, extra,
                   unmet) -> None:
    """The numeric part of ``VirtualPatient.control``: the planned velocity and acceleration
    from three samples of the plan (q0, q1, q2, h apart), its inverse dynamics (``rnea_chain``),
    PD on the state predicted one EMD ahead plus the leaky integral (clamped to what the strength
    allows), the torque clamped to the strength, the muscles' share by static optimisation (at that
    predicted posture and the plan's velocity) and
    what is left to "other muscles" (at most ``residual_fraction`` of each joint's strength).
    ``gains`` (4, 7): KP, KD, KI, the integral's leak rate in row 3, column 0."""
    a_plan = np.empty(7)
    for j in range(7):
        v_plan[j] = (q2[j] - q0[j]) / (2 * h)
        a_plan[j] = (q2[j] - 2 * q1[j] + q0[j]) / (h * h)
    links_kernel(axes, points, q1, links, axes_world)
    tau = np.empty(7)
    rnea_chain(links, axes_world, dyn, v_plan, a_plan, gravity, tau, scratch)
    leak = gains[3, 0]
    q_ahead = np.empty(7)  # the state predicted one EMD ahead: the PD's and the muscles' share's posture
    for j in range(7):
        q_ahead[j] = q[j] + qd[j] * emd
        err = q1[j] - q_ahead[j]
        integral[j] += (err - leak * integral[j]) * h
        lim = max_torque[j] / gains[2, j]
        integral[j] = min(max(integral[j], -lim), lim)
        t = tau[j] + gains[0, j] * err + gains[1, j] * (v_plan[j] - qd[j]) + gains[2, j] * integral[j]
        tau[j] = min(max(t, -max_torque[j]), max_torque[j])
    # shared at the state the force will act in: the predicted posture, the plan's velocity (the
    # measured one in f_v is a delayed positive feedback; docs/decisions.md)
    static_optimisation_kernel(geometry, mid, q_ahead[:4], v_plan[:4], tau[:4], u_max, excitation, work, u, unmet[:4])
    for j in range(7):
        extra[j] = tau[j]
    for j in range(4):
        r = residual_fraction[j] * max_torque[j]
        extra[j] = min(max(unmet[j], -r), r)
        unmet[j] = unmet[j] - extra[j]
    for j in range(4, 7):
        unmet[j] = 0.0
