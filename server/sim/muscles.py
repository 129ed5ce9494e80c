"""The virtual patient's own muscles: seven rigid-tendon Hill muscles on the shoulder and elbow.

This is the mock patient's ground truth, deliberately simpler than (and different from) the
controller's chapter-6 model, so that fitting the controller's model to the patient's EMG and
torques is a real test (docs/mock-device.md, "Muscles"):

- Geometry: moment arms about the patient's joints 1-3 are constant, the projections of each
  muscle's anatomical moment arms (flexion about +x, abduction, internal rotation, right arm) on
  those joints' axes at q = 0; the elbow's is r4 = a + b sin(q4). Muscle-tendon length is their
  integral, L(q) = L_slack + L_opt - sum_j int r_j dq_j, measured from a mid-range posture, so
  length, velocity and moment arm obey virtual work exactly. Mirrored arms give the same joint
  moment arms, so the side needs no special case.
- Hill model with a rigid tendon: F = F_max (a f_l(l) f_v(v) + f_pe(l)), fibre length
  l = (L - L_slack) / L_opt; Thelen-style curves (gamma = 0.45, k_PE = 5, eps0 = 0.6).
"""

from __future__ import annotations

import math

import numpy as np

from server.sim.config import PatientConfig

N_MUSCLE_JOINTS = 4  # shoulder 1-3 and elbow
MID_POSTURE_RAD = np.radians([40.0, 10.0, 30.0, 50.0])
_GAMMA, _KPE, _EPS0 = 0.45, 5.0, 0.6


class MuscleSet:
    """Geometry and forces of the seven muscles of one patient."""

    def __init__(self, cfg: PatientConfig, right_axes: np.ndarray):
        self.names = tuple(m.name for m in cfg.muscles)
        n = len(self.names)
        anat = np.array([m.moment_arm_shoulder_m for m in cfg.muscles])  # (n, 3)
        # torque vector per unit force, right arm: flexion +x, abduction -y, internal rotation +z
        vec = np.column_stack([anat[:, 0], -anat[:, 1], anat[:, 2]])
        self.shoulder_arm_m = vec @ right_axes[:3].T  # (n, 3): r_mj for joints 1-3
        self.elbow_ab_m = np.array([m.elbow_moment_arm_m for m in cfg.muscles])  # (n, 2)
        self.f_max_n = np.array([m.f_max_n for m in cfg.muscles])
        self.l_opt_m = np.array([m.optimal_fiber_m for m in cfg.muscles])
        self.l_slack_m = np.array([m.tendon_slack_m for m in cfg.muscles])
        self.v_max_mps = np.array([m.v_max_per_s for m in cfg.muscles]) * self.l_opt_m
        self._mid = MID_POSTURE_RAD
        self.n = n

    def moment_arms(self, q: np.ndarray) -> np.ndarray:
        """(n, 4): r_mj = -dL_m/dq_j for joints 1-4."""
        r = np.empty((self.n, N_MUSCLE_JOINTS))
        r[:, :3] = self.shoulder_arm_m
        r[:, 3] = self.elbow_ab_m[:, 0] + self.elbow_ab_m[:, 1] * math.sin(q[3])
        return r

    def lengths(self, q: np.ndarray) -> np.ndarray:
        """Muscle-tendon lengths (m)."""
        dq = q[:3] - self._mid[:3]
        a, b = self.elbow_ab_m[:, 0], self.elbow_ab_m[:, 1]
        elbow = a * (q[3] - self._mid[3]) - b * (math.cos(q[3]) - math.cos(self._mid[3]))
        return self.l_slack_m + self.l_opt_m - self.shoulder_arm_m @ dq - elbow

    def curves(self, q: np.ndarray, qd: np.ndarray):
        """Active factor f_l f_v and passive factor f_pe per muscle, and the moment arms.

        Per-muscle scalar math (seven muscles: cheaper than a dozen numpy calls)."""
        r = self.moment_arms(q)
        fibres = ((self.lengths(q) - self.l_slack_m) / self.l_opt_m).tolist()
        speeds = (-(r @ qd[:4]) / self.v_max_mps).tolist()  # normalised fibre velocity, > 0 lengthening
        active, passive = [], []
        pe_scale = 1.0 / (math.exp(_KPE) - 1.0)
        for fibre, v in zip(fibres, speeds):
            f_l = math.exp(-((fibre - 1.0) ** 2) / _GAMMA)
            f_v = max(0.0, (1.0 + v) / (1.0 - v / 0.25)) if v <= 0.0 else 1.0 + 0.8 * v / (v + 0.18)
            active.append(f_l * f_v)
            passive.append((math.exp(_KPE * (fibre - 1.0) / _EPS0) - 1.0) * pe_scale if fibre > 1.0 else 0.0)
        return np.array(active), np.array(passive), r

    def forces(self, activation: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        active, passive, _ = self.curves(q, qd)
        return self.f_max_n * (activation * active + passive)

    def joint_torques(self, activation: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Torques on joints 1-4 (N m), eq. 6.11's sum of F_j b_ij for this model."""
        active, passive, r = self.curves(q, qd)
        return r.T @ (self.f_max_n * (activation * active + passive))

    def activations_for(self, torque_nm: np.ndarray, q: np.ndarray, qd: np.ndarray, upper: np.ndarray,
                        start: np.ndarray):
        """Static optimisation: activations in [0, upper] whose torque on joints 1-4 best matches
        ``torque_nm``, with a small penalty on sum(a^2). Returns (activations, unmet torque)."""
        active, passive, r = self.curves(q, qd)
        gain = r.T * (self.f_max_n * active)  # (4, n)
        target = torque_nm - r.T @ (self.f_max_n * passive)
        act = _box_least_squares(gain / 10.0, target / 10.0, 0.05, np.maximum(upper, 1e-6), start)
        return act, target - gain @ act


def _box_least_squares(a: np.ndarray, b: np.ndarray, reg: float, upper: np.ndarray, start: np.ndarray,
                       iterations: int = 60) -> np.ndarray:
    """min |a x - b|^2 + reg^2 |x|^2 over 0 <= x <= upper, by projected gradient from ``start``
    (the previous solution: excitations change little in 10 ms)."""
    h = a.T @ a + reg * reg * np.eye(a.shape[1])
    step = 1.0 / float(np.linalg.eigvalsh(h)[-1])
    # x - step (h x - a^T b) = m x + c, clipped to the box (ufuncs: np.clip costs twice as much)
    m = np.eye(a.shape[1]) - step * h
    c = step * (a.T @ b)
    x = np.minimum(np.maximum(start, 0.0), upper)
    for _ in range(iterations):
        x = np.minimum(np.maximum(m @ x + c, 0.0), upper)
    return x
