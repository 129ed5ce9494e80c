"""Choose the peg-in-hole plates' hole yaw and slot roll (protocols/builtin/peg-in-hole.toml).

For each of chapter 4's targets, search horizontal hole axes (yaw -60..60 deg, 10 deg steps)
and peg rolls (15 deg steps) for the one that keeps the wrist joints (5-7) nearest the middle of
their ranges, with a penalty when any joint uses more than 85 % of its half-range, for every
shipped patient (both sides) in the posture its own swivel habit takes (``VirtualPatient._ik``).
Run: python scripts/choose_peg_orientation.py [PROTOCOL] (default peg-in-hole; swivel-reach for
chapter 5's touch plates).
"""

import math

import numpy as np

from controller import kinematics as K
from controller import model
from protocols import targets as T
from protocols.spec import load
from server.sim import config
from server.sim.patient import REST_Q_RAD, VirtualPatient


def main(protocol: str = "peg-in-hole"):
    prot = load(protocol)
    standoff = 0.03 if prot.kind == "peg" else 0.0
    patients = []
    for name in config.shipped():  # each with its own arm, swivel habit and side
        cfg = config.load(name)
        dev = model.arm(cfg.side)
        lo, hi = dev.joint_limits_rad[:, 0], dev.joint_limits_rad[:, 1]
        patients.append((cfg, VirtualPatient(cfg, dev, np.random.default_rng(0)), (lo + hi) / 2, (hi - lo) / 2))
    for target in prot.targets:
        best = None
        for yaw in range(-60, 61, 10):
            for roll in range(-180, 180, 15):
                worst, score = 0.0, 0.0
                for cfg, vp, mid, half in patients:
                    p = T.relative_to_shoulder(target.position_floor_m, cfg.device_height_m, cfg.side)
                    axis = T.hole_axis(yaw, cfg.side)
                    pose = T.peg_pose(p - standoff * axis, axis, math.radians(roll), cfg.side)
                    q = vp._ik(pose, REST_Q_RAD)
                    if np.linalg.norm(K.forward(vp.arm, q).tool[:3, 3] - pose[:3, 3]) > 1e-6:
                        worst = math.inf  # out of this patient's reach
                        break
                    use = np.abs(q - mid) / half
                    worst, score = max(worst, float(use.max())), score + float(np.sum(use[4:] ** 2))
                if not math.isfinite(worst):
                    continue
                score += 20 * max(0.0, worst - 0.85)
                if best is None or score < best[0]:
                    best = (score, yaw, roll, worst)
        print(f"target {target.name}: yaw {best[1]} deg, roll {best[2]} deg, worst joint use {best[3]:.2f} of half-range")


if __name__ == "__main__":
    import sys

    main(*sys.argv[1:2])
