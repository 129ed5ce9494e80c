"""Joint-space control: PID with gravity and friction compensation (section 1.5, 6.1).

tau_J = Kp (q_d - q) + Ki int(q_d - q) + Kd (qd_d - qd) + g_s G(q) + f_s F(qd_ref) + tau_ff

G is the gravity model (controller.gravity), F the friction model below, g_s and f_s the mode's
gravity-support and friction-compensation fractions. The integrator is clamped (anti-windup) and
can be preloaded so a mode switch starts from the torque already commanded (bumpless).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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


@dataclass
class PidState:
    integral_nm: np.ndarray = field(default_factory=lambda: np.zeros(N))


def pid_step(state: PidState, q_des, qd_des, q, qd, gains: PidGains, dt_s: float, scale: float = 1.0):
    """One PID step (the integral is kept in N m, clamped to ``integral_limit_nm``).

    Returns (state, torque). ``scale`` multiplies all three gains (a mode's stiffness setting)."""
    err = q_des - q
    ki = np.asarray(gains.ki_nm_per_rad_s) * scale
    lim = np.asarray(gains.integral_limit_nm)
    integral = np.clip(state.integral_nm + ki * err * dt_s, -lim, lim)
    tau = scale * (np.asarray(gains.kp_nm_per_rad) * err + np.asarray(gains.kd_nms_per_rad) * (qd_des - qd)) + integral
    return PidState(integral_nm=integral), tau
