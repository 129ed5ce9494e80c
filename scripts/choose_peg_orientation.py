"""Choose the peg-in-hole plates' hole yaw and slot roll (protocols/builtin/peg-in-hole.toml).

For each of chapter 4's targets, search horizontal hole axes (yaw -60..60 deg, 10 deg steps)
and peg rolls (15 deg steps) for the one that keeps the wrist joints (5-7) nearest the middle of
their ranges, with a penalty when any joint uses more than 85 % of its half-range, for the
shipped right-arm patients' mouth-point swivel angles. Run: python scripts/choose_peg_orientation.py
"""

import math

import numpy as np

from controller import kinematics as K
from controller import model
from protocols import targets as T
from protocols.spec import load
from server.sim import config
from server.sim.patient import mouth_swivel


def main():
    a = model.arm("right")
    lo, hi = a.joint_limits_rad[:, 0], a.joint_limits_rad[:, 1]
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    mouths = [np.array(config.load(n).mouth_m) for n in config.shipped() if config.load(n).side == "right"]
    for target in load("peg-in-hole").targets:
        n = target.name
        p = T.relative_to_shoulder(target.position_floor_m, 0.86)
        best = None
        for yaw in range(-60, 61, 10):
            axis = T.hole_axis(yaw)
            for roll in range(-180, 180, 15):
                worst, score = 0.0, 0.0
                try:
                    for mouth in mouths:
                        pose = T.peg_pose(p - 0.03 * axis, axis, math.radians(roll))
                        g = pose @ np.linalg.inv(a.tool0)
                        q = K.inverse(a, pose, mouth_swivel(a, g[:3, :3] @ a.wrist0_m + g[:3, 3], mouth))
                        use = np.abs(q - mid) / half
                        worst, score = max(worst, float(use.max())), score + float(np.sum(use[4:] ** 2))
                except Exception:
                    continue
                score += 20 * max(0.0, worst - 0.85)
                if best is None or score < best[0]:
                    best = (score, yaw, roll, worst)
        print(f"target {n}: yaw {best[1]} deg, roll {best[2]} deg, worst joint use {best[3]:.2f} of half-range")


if __name__ == "__main__":
    main()
