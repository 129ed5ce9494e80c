"""Joint-space control: PID with gravity and friction compensation (section 1.5, 6.1).

tau_J = s (Kp (q_d - q) + Kd (qd_d - qd)) + I + g_s G(q) + f_s F(qd_ref) + tau_ff,
dI/dt = s Ki (q_d - q), |I| <= I_max

G is the gravity model (``controller.gravity``), F the friction model below, g_s and f_s the
mode's gravity-support and friction-compensation fractions, s its stiffness scale. The integral
is clamped (anti-windup), reset when the enable switch is pressed and frozen while the device is
braked or disabled (it must not wind up against the brakes and then jump at the next press).
qd_d defaults to zero for the PID and F's reference qd_ref to the measured velocity when the mode
gives no desired velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller import jit

N = 7


@dataclass(frozen=True)
class PidGains:
    """Joint PID gains (per joint). Defaults tuned on the mock device at 1 kHz."""

    kp_nm_per_rad: tuple = (200.0, 200.0, 100.0, 100.0, 20.0, 10.0, 10.0)
    ki_nm_per_rad_s: tuple = (100.0, 100.0, 50.0, 50.0, 10.0, 5.0, 5.0)
    kd_nms_per_rad: tuple = (10.0, 10.0, 5.0, 5.0, 0.5, 0.3, 0.3)
    integral_limit_nm: tuple = (5.0, 5.0, 3.0, 3.0, 1.0, 0.5, 0.5)


@dataclass(frozen=True)
class FrictionModel:
    """Joint friction as the controller believes it: viscous b qd + Coulomb c tanh(qd / eps).

    Estimates, deliberately not the mock's own values (a model is never exact)."""

    viscous_nms: tuple = (0.08, 0.08, 0.04, 0.04, 0.015, 0.008, 0.008)
    coulomb_nm: tuple = (0.35, 0.35, 0.18, 0.18, 0.07, 0.035, 0.035)
    eps_radps: float = 0.05

    def torque(self, qd: np.ndarray) -> np.ndarray:
        return np.asarray(self.viscous_nms) * qd + np.asarray(self.coulomb_nm) * np.tanh(qd / self.eps_radps)


def gain_table(gains: PidGains, friction: FrictionModel) -> np.ndarray:
    """(6, 7): kp, ki, kd, integral limit, viscous, Coulomb, for ``joint_torque_kernel``."""
    return np.array([gains.kp_nm_per_rad, gains.ki_nm_per_rad_s, gains.kd_nms_per_rad, gains.integral_limit_nm,
                     friction.viscous_nms, friction.coulomb_nm], dtype=np.float64)


@jit.kernel
def joint_torque_kernel(q_des, qd_des, tau_ff, has_q_des, has_qd_des, gravity_support, friction_comp, scale,
                        q, qd, tau_gravity, table, eps_radps, integral, dt_s, integrate, out, q_des_out) -> None:
    """The module's law for one tick into ``out`` (7,); ``integral`` (7,) is the PID's state,
    advanced only when ``integrate``. ``table``: ``gain_table``. ``q_des_out`` (7,) receives the
    desired angles (NaN without; a zero-length array: not wanted). ``tau_ff`` is zeroed after use
    (the command's next tick starts from no feed-forward)."""
    for j in range(q_des_out.shape[0]):
        q_des_out[j] = q_des[j] if has_q_des else math.nan
    for j in range(q.shape[0]):
        t = tau_ff[j] + gravity_support * tau_gravity[j]
        if friction_comp != 0.0:
            ref = qd_des[j] if has_qd_des else qd[j]
            t += friction_comp * (table[4, j] * ref + table[5, j] * math.tanh(ref / eps_radps))
        if has_q_des:
            err = q_des[j] - q[j]
            if integrate:
                lim = table[3, j]
                integral[j] = min(max(integral[j] + table[1, j] * scale * err * dt_s, -lim), lim)
            vd = qd_des[j] if has_qd_des else 0.0
            t += scale * (table[0, j] * err + table[2, j] * (vd - qd[j])) + integral[j]
        out[j] = t
        tau_ff[j] = 0.0


@dataclass
class PidState:
    integral_nm: np.ndarray = field(default_factory=lambda: np.zeros(N))


def pid_step(state: PidState, q_des, qd_des, q, qd, gains: PidGains, dt_s: float, scale: float = 1.0):
    """One PID step (the integral kept in N m, clamped to ``integral_limit_nm``), in numpy: for
    callers outside the loop. Returns (state, torque)."""
    err = q_des - q
    ki = np.asarray(gains.ki_nm_per_rad_s) * scale
    lim = np.asarray(gains.integral_limit_nm)
    integral = np.clip(state.integral_nm + ki * err * dt_s, -lim, lim)
    tau = scale * (np.asarray(gains.kp_nm_per_rad) * err + np.asarray(gains.kd_nms_per_rad) * (qd_des - qd)) + integral
    return PidState(integral_nm=integral), tau


@jit.warms
def _warm() -> None:
    z = np.zeros(N)
    joint_torque_kernel(z, z, np.zeros(N), True, False, 1.0, 0.5, 1.0, z, z, z, gain_table(PidGains(), FrictionModel()),
                        0.05, np.zeros(N), 0.001, True, np.zeros(N), np.zeros(N))
