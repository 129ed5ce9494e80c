"""The mock patients' muscle moment arms from the published anatomy (DAS4, controller/emg/paths.py).

The mock patient's muscles (server/sim/muscles.py) have constant moment arms about the shoulder's
joints (an anatomical vector projected on joints 1-3's axes at q = 0) and r4 = a + b sin(q4) at the
elbow. This prints, per muscle, the values of that simpler form that best match DAS4's moment arms
(least squares) over postures within the device's joint limits, scaled to a patient's upper-arm
and forearm lengths; the shipped patients' TOML files carry them. Run:

    python scripts/patient_moment_arms.py 0.295 0.27     # upper arm, forearm (m)
"""

from __future__ import annotations

import sys

import numpy as np

from controller import model
from controller.emg import paths

DAS4_UPPER_ARM_M = 0.2908  # glenohumeral centre to the elbow's axis in DAS4 (the "hu" offset)
DAS4_FOREARM_M = 0.2430  # elbow to wrist (DAS4's radiocarpal offset from the radius' origin)


def constant_arms(n: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) anatomical shoulder vectors [flexion +x, abduction, internal rotation] and (M, 2)
    elbow (a, b), fitted to DAS4 over ``n`` random postures within the joint limits."""
    arm = model.arm("right")
    q = model.random_configurations(arm, n, np.random.default_rng(seed))
    _, r = paths.lengths_and_moment_arms(q)
    axes0 = arm.axes[:3]
    shoulder = np.linalg.lstsq(axes0, r[:, :, :3].mean(axis=0).T, rcond=None)[0].T  # r_j = vec . axis_j(0)
    anat = np.column_stack([shoulder[:, 0], -shoulder[:, 1], shoulder[:, 2]])
    design = np.column_stack([np.ones(n), np.sin(q[:, 3])])
    elbow = np.linalg.lstsq(design, r[:, :, 3], rcond=None)[0].T
    return anat, elbow


def main(upper_m: float, fore_m: float) -> None:
    anat, elbow = constant_arms()
    for name, a, e in zip(paths.MUSCLES, anat * upper_m / DAS4_UPPER_ARM_M, elbow * fore_m / DAS4_FOREARM_M):
        print(f"[muscles.{name}]\nmoment_arm_shoulder_m = [{a[0]:.4f}, {a[1]:.4f}, {a[2]:.4f}]\n"
              f"elbow_moment_arm_m = [{e[0]:.4f}, {e[1]:.4f}]")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 0.2908, float(sys.argv[2]) if len(sys.argv) > 2 else 0.2430)
