"""Derive EXO-UL7 joint limits 1-3 from the anatomical shoulder ranges of daily living.

The UCLA Bionics Lab's test arm (jianwei-sun/gtfo, Core/Models/Mujoco/Samples/arms.xml, BSD-3)
chains abduction about -y (0..90 deg), flexion about +x (-10..90) and internal rotation about +z
(-15..70), extended to abduction -40 for cross-body reaching. EXO-UL7's joints 1 and 2 are combined axes, so each anatomical orientation of the
humerus is mapped to (q1, q2, q3) with the controller's own subproblems, and the limits are the
range of those angles plus a margin. Run: python scripts/derive_limits.py [--json]
"""

import json
import math
import sys

import numpy as np

from controller import kinematics as K
from controller import model
from controller import vec3 as v3

MARGIN_DEG = 5.0
# gtfo's abduction starts at 0: its arm never crosses the body's midline. The dissertation's own
# peg-in-hole targets 5 and 6 lie 0.325 m to the left of the right shoulder, so the range is
# extended by 40 degrees of adduction in front of the body (cross-body reaching).
ABDUCTION_DEG = (-40.0, 90.0)


def rot(axis, deg):
    axis = np.asarray(axis, float)
    t = math.radians(deg)
    k = K._skew(axis)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k


def shoulder_angles(a, r_humerus):
    c = K._consts(a)
    elbow = tuple(r_humerus @ a.elbow0_m)
    q1, q2 = K.subproblem_two(c.w[0], c.w[1], c.shoulder, c.elbow0, elbow, c.branch12)
    r12 = np.array(v3.matmul(v3.rotation(c.w[0], q1), v3.rotation(c.w[1], q2)))
    r3 = r12.T @ r_humerus
    q3 = math.atan2(r3[1, 0] * a.axes[2][2], r3[0, 0])  # rotation about +-z
    return q1, q2, q3


def main():
    a = model.arm("right")
    rows = []
    for abd in np.linspace(ABDUCTION_DEG[0], ABDUCTION_DEG[1], 27):
        for flx in np.linspace(-10, 90, 21):
            for rot_deg in np.linspace(-15, 70, 18):
                r_h = rot((0, -1, 0), abd) @ rot((1, 0, 0), flx) @ rot((0, 0, 1), rot_deg)
                rows.append(shoulder_angles(a, r_h))
    q = np.degrees(np.array(rows))
    lo, hi = q.min(axis=0), q.max(axis=0)
    limits = [(math.floor((l - MARGIN_DEG) / 5) * 5, math.ceil((h + MARGIN_DEG) / 5) * 5) for l, h in zip(lo, hi)]
    # Angles are reported in (-180, 180]: keep every limit 5 deg inside the wrap.
    limits = [(max(l, -175), min(h, 175)) for l, h in limits]
    # The joint 1-3 singularity must stay outside the box: smallest angle between axis 1 and
    # the upper arm over a grid of the box.
    worst = 180.0
    for q1 in np.linspace(*limits[0], 41):
        for q2 in np.linspace(*limits[1], 41):
            qq = np.zeros(7)
            qq[:2] = np.radians([q1, q2])
            worst = min(worst, math.degrees(K.singularity_distance(a, qq)[0]))
    out = {"anatomical_min_deg": lo.round(2).tolist(), "anatomical_max_deg": hi.round(2).tolist(),
           "limits_deg": limits, "margin_deg": MARGIN_DEG, "min_angle_axis1_to_upper_arm_deg": round(worst, 2)}
    print(json.dumps(out) if "--json" in sys.argv else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
