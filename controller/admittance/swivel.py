"""Swivel-supported task-space admittance (section 5.4.2, eq. 5.45): the task-space law of
``controller.admittance.task`` whose swivel target is the predicted swivel phi_eq, moved by the
elbow's torque about the shoulder-wrist axis.

Eq. 5.45 writes it as a spring, phi = phi_eq + k_p tau_e. Taken literally it closes an algebraic
loop through the cuffs: the swivel's strap stiffness is ~120 N m/rad on the mock (3000 N/m at
~0.2 m), so k_p = 0.15 rad/(N m) makes a loop gain of ~18, and the target swung by 17 degrees
every few ticks until joint 6 faulted. Here the deviation from phi_eq is the task law's own swivel
integrator (eq. 4.24, gain k_s), leaking back to phi_eq at ``swivel_return`` r (1/s): the same
steady state phi - phi_eq = (k_s / r) tau_e (eq. 5.45's k_p = k_s / r), stable as eq. 4.24 is.

phi_eq is the mouth rule (eq. 5.22-5.24, ``controller.swivel.mouth``) at the wrist where it is, or
the patient's fitted predictor (``controller.swivel.predictor``, a "mouth" fit in the store),
kept in the valid interval of section 5.4.1 that holds the arm's current swivel
(``controller.swivel.limits``, refreshed every ``INTERVAL_EVERY`` ticks), and rate-limited: it
starts at the arm's own swivel at each press and never turns the target faster than the mode's
``swivel_rate`` (the rule's plane turns over where the mouth passes the shoulder-wrist line).
"""

from __future__ import annotations

import math

from controller import jit
from controller.swivel.predictor import predict_kernel

INTERVAL_EVERY = 200  # ticks between refreshes of the valid interval (~35-80 us each: 0.5 % of ticks, off the p99)


@jit.kernel
def guide_kernel(links, axes_world, model, lo, hi, rate_dt, phi_eq) -> float:
    """The next phi_eq (rad): toward the swivel the packed predictor ``model`` gives for the wrist
    of ``links`` (``controller.swivel.predictor.predict_kernel``: the mouth rule, or the patient's
    fitted predictor; joint 1's axis the reference), clamped into [lo, hi] (rad, a valid interval;
    NaN: none known), by at most ``rate_dt`` rad from ``phi_eq``."""
    pred = predict_kernel(model, links[0, 0, 3], links[0, 1, 3], links[0, 2, 3], links[4, 0, 3], links[4, 1, 3],
                          links[4, 2, 3], axes_world[0, 0], axes_world[0, 1], axes_world[0, 2])
    if not math.isfinite(pred):
        return phi_eq
    if math.isfinite(lo):
        two_pi = 2.0 * math.pi
        off = (pred - lo) % two_pi
        if off > hi - lo:  # outside: the nearer end
            pred = hi if off - (hi - lo) < two_pi - off else lo
    step = math.atan2(math.sin(pred - phi_eq), math.cos(pred - phi_eq))
    step = min(rate_dt, max(-rate_dt, step))
    nxt = phi_eq + step
    return math.atan2(math.sin(nxt), math.cos(nxt))
