"""The mock patients' muscle moment arms from the published anatomy (DAS4, controller/emg/paths.py).

The mock patient's muscles (server/sim/muscles.py) have moment arms about the shoulder's joints
1-3 that change linearly with those joints' angles about a mid posture, r(q) = r0 + H dq (r0 an
anatomical vector projected on joints 1-3's axes at q = 0, H symmetric), and r4 = a + b sin(q4) at
the elbow. This prints, per muscle, the values of that simpler form that best match DAS4's moment
arms (least squares) over postures within the device's joint limits, scaled to a patient's
upper-arm and forearm lengths, and the RMS error of the constant and of the linear form against
DAS4; the shipped patients' TOML files carry them. Run:

    python scripts/patient_moment_arms.py 0.295 0.27     # upper arm, forearm (m)
"""

from __future__ import annotations

import sys

import numpy as np

from controller import model
from controller.emg import paths
from server.sim.muscles import MID_POSTURE_RAD

DAS4_UPPER_ARM_M = 0.2908  # glenohumeral centre to the elbow's axis in DAS4 (the "hu" offset)
DAS4_FOREARM_M = 0.2430  # elbow to wrist (DAS4's radiocarpal offset from the radius' origin)


_UPPER = {(0, 0): 0, (0, 1): 1, (0, 2): 2, (1, 1): 3, (1, 2): 4, (2, 2): 5}  # H's upper triangle


def shoulder_design(dq: np.ndarray) -> np.ndarray:
    """(3 n, 9): r_j(q) = r0_j + sum_k H_jk dq_k for j = 1..3 stacked, unknowns r0 (3) and H's
    upper triangle (6), so that H is symmetric (the length is then one function of q)."""
    n = len(dq)
    x = np.zeros((3 * n, 9))
    for j in range(3):
        x[j * n:(j + 1) * n, j] = 1.0
        for k in range(3):
            x[j * n:(j + 1) * n, 3 + _UPPER[tuple(sorted((j, k)))]] += dq[:, k]
    return x


def fitted_arms(n: int = 3000, seed: int = 0) -> dict:
    """Per muscle, fitted to DAS4 over ``n`` random postures within the joint limits: the
    anatomical shoulder vector [flexion +x, abduction, internal rotation] (M, 3) at the mid posture,
    the gradient's upper triangle (M, 6, m/rad), the elbow's (a, b) (M, 2), and the RMS errors of
    the constant (mean) and linear shoulder forms (M,)."""
    arm = model.arm("right")
    q = model.random_configurations(arm, n, np.random.default_rng(seed))
    _, r = paths.lengths_and_moment_arms(q)
    x = shoulder_design(q[:, :3] - MID_POSTURE_RAD[:3])
    axes0 = arm.axes[:3]
    r0, grad, rms_constant, rms_linear = [], [], [], []
    for m in range(r.shape[1]):
        y = r[:, m, :3].T.ravel()
        c, *_ = np.linalg.lstsq(x, y, rcond=None)
        r0.append(c[:3]), grad.append(c[3:])
        rms_linear.append(float(np.sqrt(np.mean((y - x @ c) ** 2))))
        rms_constant.append(float(np.sqrt(np.mean((r[:, m, :3] - r[:, m, :3].mean(axis=0)) ** 2))))
    shoulder = np.linalg.lstsq(axes0, np.array(r0).T, rcond=None)[0].T  # r0_j = vec . axis_j(0)
    anat = np.column_stack([shoulder[:, 0], -shoulder[:, 1], shoulder[:, 2]])
    design = np.column_stack([np.ones(n), np.sin(q[:, 3])])
    elbow = np.linalg.lstsq(design, r[:, :, 3], rcond=None)[0].T
    return {"anat": anat, "gradient": np.array(grad), "elbow": elbow, "rms_constant": np.array(rms_constant),
            "rms_linear": np.array(rms_linear)}


def main(upper_m: float, fore_m: float) -> None:
    f = fitted_arms()
    up, fore = upper_m / DAS4_UPPER_ARM_M, fore_m / DAS4_FOREARM_M
    for k, name in enumerate(paths.MUSCLES):
        a, g, e = f["anat"][k] * up, f["gradient"][k] * up, f["elbow"][k] * fore
        print(f"[muscles.{name}]  # DAS4's shoulder moment arms: RMS error {f['rms_constant'][k] * 1e3:.1f} mm "
              f"constant, {f['rms_linear'][k] * 1e3:.1f} mm linear\n"
              f"moment_arm_shoulder_m = [{a[0]:.4f}, {a[1]:.4f}, {a[2]:.4f}]\n"
              f"shoulder_arm_gradient_m = [{', '.join(f'{v:.4f}' for v in g)}]\n"
              f"elbow_moment_arm_m = [{e[0]:.4f}, {e[1]:.4f}]")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 0.2908, float(sys.argv[2]) if len(sys.argv) > 2 else 0.2430)
