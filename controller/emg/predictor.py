"""The dynamic module, section 6.1.4: muscle forces through their moment arms into joint torques.

Eq. 6.11: tau_i = sum_j F_j b_ij, with b_ij the moment arm of muscle j about joint i
(``controller.emg.paths``, eq. 6.1) and F_j the Hill model's force (``controller.emg.hill``).
The fit (``controller.emg.fitting``) and the EMG mode run this same computation.
"""

from __future__ import annotations

import numpy as np

from controller.emg import hill

N_MODEL_JOINTS = 4  # shoulder 1-3 and the elbow: the joints the fit and the EMG mode drive (section 6.2.1)


def joint_torques(force_n: np.ndarray, moment_arms_m: np.ndarray) -> np.ndarray:
    """Eq. 6.11: (N, J) torques (N m) from forces (N, M) and moment arms (N, M, J)."""
    return np.einsum("nm,nmj->nj", force_n, moment_arms_m)


def predict_torques(params: np.ndarray, lengths_m: np.ndarray, moment_arms_m: np.ndarray, activation: np.ndarray,
                    dt_s: float, bisections: int = hill.BISECTIONS, restart=None) -> np.ndarray:
    """Activations (N, M) along a trajectory of muscle-tendon lengths (N, M) -> joint torques
    (N, J): the Hill model per muscle (``params`` (M, 10), ``hill.PARAMS`` then v_max) and eq. 6.11."""
    force, _ = hill.forces(params, lengths_m, activation, dt_s, bisections, restart)
    return joint_torques(force, moment_arms_m)
