"""The virtual patient's own muscles: seven rigid-tendon Hill muscles on the shoulder and elbow.

This is the mock patient's ground truth, deliberately simpler than (and different from) the
controller's chapter-6 model, so that fitting the controller's model to the patient's EMG and
torques is a real test (docs/mock-device.md, "Muscles"):

- Geometry: each muscle's length is a quadratic in the shoulder's joints 1-3 about a mid-range
  posture (``MID_POSTURE_RAD``), L(q) = L_slack + L_opt - r0 . dq - dq^T H dq / 2 - elbow(q4), so
  the moment arms about joints 1-3 are r(q) = r0 + H dq: r0 the projections of each muscle's
  anatomical moment arms (flexion about +x, abduction, internal rotation, right arm) on those
  joints' axes, H (symmetric) how they change with the posture (the deltoid's about joint 1
  changes sign with elevation); the elbow's is r4 = a + b sin(q4). Both are least-squares fits of
  the published anatomy's (DAS4) over the joint ranges, scaled to the patient
  (scripts/patient_moment_arms.py): the same anatomy as the fit's model to first order, not its
  paths. Length, velocity and moment arm obey virtual work exactly. Mirrored arms give the same
  joint moment arms, so the side needs no special case.
- Hill model with a rigid tendon: F = F_max (a f_l(l) f_v(v) + f_pe(l)), fibre length
  l = (L - L_slack) / L_opt; Thelen-style curves (gamma = 0.45, k_PE = 5, eps0 = 0.6).
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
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
        self.shoulder_gradient_m = np.array([_symmetric(m.shoulder_arm_gradient_m) for m in cfg.muscles])  # (n, 3, 3)
        self.elbow_ab_m = np.array([m.elbow_moment_arm_m for m in cfg.muscles])  # (n, 2)
        self.f_max_n = np.array([m.f_max_n for m in cfg.muscles])
        self.l_opt_m = np.array([m.optimal_fiber_m for m in cfg.muscles])
        self.l_slack_m = np.array([m.tendon_slack_m for m in cfg.muscles])
        self.v_max_mps = np.array([m.v_max_per_s for m in cfg.muscles]) * self.l_opt_m
        self._mid = jit.buffer(MID_POSTURE_RAD)
        self.n = n
        self._geometry = np.ascontiguousarray(np.column_stack([
            self.shoulder_arm_m, self.elbow_ab_m, self.f_max_n, self.l_opt_m, self.l_slack_m, self.v_max_mps,
            self.shoulder_gradient_m.reshape(n, 9)]))
        self._work = np.zeros((n, 6))

    def moment_arms(self, q: np.ndarray) -> np.ndarray:
        """(n, 4): r_mj = -dL_m/dq_j for joints 1-4."""
        r = np.empty((self.n, N_MUSCLE_JOINTS))
        r[:, :3] = self.shoulder_arm_m + self.shoulder_gradient_m @ (q[:3] - self._mid[:3])
        r[:, 3] = self.elbow_ab_m[:, 0] + self.elbow_ab_m[:, 1] * math.sin(q[3])
        return r

    def lengths(self, q: np.ndarray) -> np.ndarray:
        """Muscle-tendon lengths (m)."""
        dq = q[:3] - self._mid[:3]
        a, b = self.elbow_ab_m[:, 0], self.elbow_ab_m[:, 1]
        elbow = a * (q[3] - self._mid[3]) - b * (math.cos(q[3]) - math.cos(self._mid[3]))
        quadratic = 0.5 * np.einsum("j,mjk,k->m", dq, self.shoulder_gradient_m, dq)
        return self.l_slack_m + self.l_opt_m - self.shoulder_arm_m @ dq - quadratic - elbow

    def curves(self, q: np.ndarray, qd: np.ndarray):
        """Active factor f_l f_v and passive factor f_pe per muscle, and the moment arms."""
        active, passive, r = np.empty(self.n), np.empty(self.n), np.empty((self.n, N_MUSCLE_JOINTS))
        curves_kernel(self._geometry, self._mid, np.ascontiguousarray(q, dtype=np.float64),
                      np.ascontiguousarray(qd, dtype=np.float64), active, passive, r)
        return active, passive, r

    def forces(self, activation: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        active, passive, _ = self.curves(q, qd)
        return self.f_max_n * (activation * active + passive)

    def joint_torques(self, activation: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Torques on joints 1-4 (N m), eq. 6.11's sum of F_j b_ij for this model."""
        out = np.empty(N_MUSCLE_JOINTS)
        torques_kernel(self._geometry, self._mid, activation, q, qd, self._work, out)
        return out

    def activations_for(self, torque_nm: np.ndarray, q: np.ndarray, qd: np.ndarray, upper: np.ndarray,
                        start: np.ndarray):
        """Static optimisation: activations in [0, upper] whose torque on joints 1-4 best matches
        ``torque_nm``, with a small penalty on sum(a^2). Returns (activations, unmet torque)."""
        act, unmet = np.empty(self.n), np.empty(N_MUSCLE_JOINTS)
        static_optimisation_kernel(self._geometry, self._mid, np.ascontiguousarray(q[:4], dtype=np.float64),
                                   np.ascontiguousarray(qd[:4], dtype=np.float64),
                                   np.ascontiguousarray(torque_nm, dtype=np.float64), upper, start, self._work, act,
                                   unmet)
        return act, unmet


@jit.kernel
def curves_kernel(geometry, mid, q, qd, active, passive, r) -> None:
    """Per muscle: the moment arms r (n, 4), the active factor f_l f_v and the passive f_pe.
    ``geometry`` (n, 18): shoulder moment arms r0 (3), elbow a, b, F_max, l_opt, l_slack, v_max,
    the shoulder's gradient H (3 x 3, row-major)."""
    pe_scale = 1.0 / (math.exp(_KPE) - 1.0)
    d0, d1, d2 = q[0] - mid[0], q[1] - mid[1], q[2] - mid[2]
    for m in range(geometry.shape[0]):
        g = geometry[m]
        a, b = g[3], g[4]
        r[m, 0] = g[0] + g[9] * d0 + g[10] * d1 + g[11] * d2
        r[m, 1] = g[1] + g[12] * d0 + g[13] * d1 + g[14] * d2
        r[m, 2] = g[2] + g[15] * d0 + g[16] * d1 + g[17] * d2
        r[m, 3] = a + b * math.sin(q[3])
        elbow = a * (q[3] - mid[3]) - b * (math.cos(q[3]) - math.cos(mid[3]))
        # r . dq - dq^T H dq / 2 = (r0 + H dq / 2) . dq: the quadratic length's shoulder part
        shoulder = (g[0] + r[m, 0]) * 0.5 * d0 + (g[1] + r[m, 1]) * 0.5 * d1 + (g[2] + r[m, 2]) * 0.5 * d2
        length = g[7] + g[6] - shoulder - elbow
        fibre = (length - g[7]) / g[6]
        v = -(r[m, 0] * qd[0] + r[m, 1] * qd[1] + r[m, 2] * qd[2] + r[m, 3] * qd[3]) / g[8]
        f_l = math.exp(-((fibre - 1.0) ** 2) / _GAMMA)
        f_v = max(0.0, (1.0 + v) / (1.0 - v / 0.25)) if v <= 0.0 else 1.0 + 0.8 * v / (v + 0.18)
        active[m] = f_l * f_v
        passive[m] = (math.exp(_KPE * (fibre - 1.0) / _EPS0) - 1.0) * pe_scale if fibre > 1.0 else 0.0


@jit.kernel
def torques_kernel(geometry, mid, activation, q, qd, work, out) -> None:
    """Joint torques (4,) = r^T F_max (a f_l f_v + f_pe). ``work``: (n, 6) scratch."""
    n = geometry.shape[0]
    active, passive, r = work[:, 0], work[:, 1], work[:, 2:6]
    curves_kernel(geometry, mid, q, qd, active, passive, r)
    for j in range(4):
        out[j] = 0.0
    for m in range(n):
        f = geometry[m, 5] * (activation[m] * active[m] + passive[m])
        for j in range(4):
            out[j] += r[m, j] * f


@jit.kernel
def static_optimisation_kernel(geometry, mid, q, qd, torque, upper, start, work, act, unmet) -> None:
    """``MuscleSet.activations_for``: with G = r^T diag(F_max f_l f_v) (4 x n) and the passive
    torque subtracted from the target, min |G a - b|^2 + reg^2 |a|^2 over 0 <= a <= upper by
    projected gradient (``_box_least_squares``, scaled by 1/10 as it was); unmet = b - G a."""
    n = geometry.shape[0]
    active, passive, r = work[:, 0], work[:, 1], work[:, 2:6]
    curves_kernel(geometry, mid, q, qd, active, passive, r)
    gain = np.empty((4, n))
    target = np.empty(4)
    for j in range(4):
        acc = 0.0
        for m in range(n):
            gain[j, m] = r[m, j] * (geometry[m, 5] * active[m])
            acc += r[m, j] * (geometry[m, 5] * passive[m])
        target[j] = torque[j] - acc
    up = np.empty(n)
    for m in range(n):
        up[m] = max(upper[m], 1e-6)
    box_least_squares(gain / 10.0, target / 10.0, 0.05, up, start, 60, act)
    for j in range(4):
        acc = 0.0
        for m in range(n):
            acc += gain[j, m] * act[m]
        unmet[j] = target[j] - acc


@jit.kernel
def largest_eigenvalue(h) -> float:
    """The largest eigenvalue of the symmetric matrix h, by cyclic Jacobi rotations to machine
    precision (a LAPACK call costs ~40 us on a 7 x 7 here; this ~1 us on a 4 x 4; equal to
    1e-15 relative, tests)."""
    n = h.shape[0]
    a = h.copy()
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale += a[i, j] * a[i, j]
    for _ in range(50):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += a[i, j] * a[i, j]
        if off <= 1e-32 * scale:
            break
        for p in range(n):
            for q in range(p + 1, n):
                if a[p, q] == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * a[p, q])
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # A <- J^T A J on rows/columns p, q
                    akp, akq = a[k, p], a[k, q]
                    a[k, p], a[k, q] = c * akp - s * akq, s * akp + c * akq
                for k in range(n):
                    apk, aqk = a[p, k], a[q, k]
                    a[p, k], a[q, k] = c * apk - s * aqk, s * apk + c * aqk
    best = a[0, 0]
    for i in range(1, n):
        best = max(best, a[i, i])
    return best


@jit.kernel
def box_least_squares(a, b, reg, upper, start, iterations, x) -> None:
    """min |a x - b|^2 + reg^2 |x|^2 over 0 <= x <= upper, by projected gradient from ``start``
    (the previous solution: excitations change little in 10 ms): x <- clip(x - s (H x - a^T b))
    with H = a^T a + reg^2 1 and the step s = 1 / (the largest eigenvalue of H), which is that of
    a a^T (the smaller matrix) plus reg^2. The result into x."""
    m, n = a.shape
    g = np.empty((m, m))
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for k in range(n):
                acc += a[i, k] * a[j, k]
            g[i, j] = acc
    step = 1.0 / (largest_eigenvalue(g) + reg * reg)
    mat = np.empty((n, n))  # 1 - s H
    c = np.empty(n)  # s a^T b
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc += a[k, i] * b[k]
        c[i] = step * acc
        for j in range(n):
            h = 0.0
            for k in range(m):
                h += a[k, i] * a[k, j]
            if i == j:
                h += reg * reg
            mat[i, j] = (1.0 if i == j else 0.0) - step * h
    for i in range(n):
        x[i] = min(max(start[i], 0.0), upper[i])
    y = np.empty(n)
    for _ in range(iterations):
        for i in range(n):
            acc = c[i]
            for j in range(n):
                acc += mat[i, j] * x[j]
            y[i] = acc
        for i in range(n):
            x[i] = min(max(y[i], 0.0), upper[i])


@jit.warms
def _warm() -> None:
    g = np.ones((2, 18))
    z = np.zeros(4)
    torques_kernel(g, z, np.zeros(2), z, z, np.zeros((2, 6)), np.zeros(4))
    curves_kernel(g, z, z, z, np.zeros(2), np.zeros(2), np.zeros((2, 4)))
    static_optimisation_kernel(g, z, z, z, z, np.ones(2), np.zeros(2), np.zeros((2, 6)), np.zeros(2), np.zeros(4))


def ceiling_torques(cfg: PatientConfig, q_rad: np.ndarray, qd_radps: np.ndarray, envelope_v: np.ndarray) -> np.ndarray:
    """The most of the joint torque the seven muscles can explain from the EMG: this patient's
    own muscles (its true geometry and parameters) driven by the activations its EMG envelopes
    give (``envelope_v`` (N, 7), section 6.1.1's filter, in volts, normalised by the patient's
    true MVC: mean |EMG| at full activation is mvc_v sqrt(2 / pi)), at the device's joint
    angles (N, >= 4); (N, 4) torques on joints 1-4. The scoring's ceiling for a fitted model."""
    muscles = MuscleSet(cfg, model_axes_right())
    full = np.array([m.emg_mvc_v for m in cfg.muscles]) * math.sqrt(2.0 / math.pi)
    act = np.clip(np.asarray(envelope_v) / full, 0.0, 1.0)
    q = np.ascontiguousarray(q_rad, dtype=np.float64)
    qd = np.ascontiguousarray(qd_radps, dtype=np.float64)
    return np.array([muscles.joint_torques(act[i], q[i, :4], qd[i, :4]) for i in range(len(q))])


def _symmetric(upper: tuple) -> np.ndarray:
    """The 3 x 3 symmetric matrix from its upper triangle (H11 H12 H13 H22 H23 H33)."""
    h11, h12, h13, h22, h23, h33 = upper
    return np.array([[h11, h12, h13], [h12, h22, h23], [h13, h23, h33]])


def model_axes_right() -> np.ndarray:
    from controller import model

    return model.arm("right").axes
