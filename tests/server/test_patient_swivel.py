"""The virtual patient's swivel habits come from ``controller.swivel`` and differ by patient
(chapter 5), inside the swivels the device's joint limits allow."""

import math

import numpy as np
import pytest

from controller import kinematics as K
from controller import model
from controller.swivel import limits as L
from controller.swivel import mouth_rule, wrap
from controller.trial import Move
from protocols import spec
from server.sim import config
from server.sim.habit import habit_swivel
from server.sim.patient import REST_Q_RAD, VirtualPatient


def _patient(name):
    cfg = config.load(name)
    return cfg, VirtualPatient(cfg, model.arm(cfg.side), np.random.default_rng(0))


def test_the_mouth_habit_is_the_mouth_rule_and_puts_the_mouth_in_the_arms_plane():
    cfg, vp = _patient("p01_mild")
    rng = np.random.default_rng(2)
    for _ in range(200):
        d = rng.normal(size=3)
        wrist = vp.arm.shoulder_m + rng.uniform(0.15, 0.5) * d / np.linalg.norm(d)  # in reach
        phi = habit_swivel("mouth", vp.arm, wrist, vp.mouth_m, 0.0)
        assert phi == pytest.approx(float(mouth_rule(vp.arm.shoulder_m, wrist, vp.mouth_m, vp.arm.axes[0])[0]), abs=1e-12)
        e = np.array(K.elbow_circle(vp.arm, wrist).elbow(phi))
        normal = np.cross(e - vp.arm.shoulder_m, wrist - vp.arm.shoulder_m)
        assert abs((vp.mouth_m - vp.arm.shoulder_m) @ normal) / np.linalg.norm(normal) < 1e-9
    assert cfg.swivel_habit == "mouth" and abs(abs(vp.swivel_rad) - math.radians(4)) < 1e-12  # the personal offset


def test_every_patient_plans_each_trial_at_one_swivel_inside_the_limits_and_the_habits_differ():
    prot = spec.load("peg-in-hole")
    seen = {}
    for name in ("p01_mild", "p04_constant_swivel", "p05_elbow_low", "p03_left_small"):
        cfg, vp = _patient(name)
        dev = model.arm(cfg.side)
        swivels = []
        for t in prot.targets:
            pre, deep = t.pose(cfg.device_height_m, cfg.side, prot.standoff_m), t.pose(cfg.device_height_m, cfg.side,
                                                                                        -prot.insert_depth_m)
            vp.perform([Move(pre), Move(deep), Move(pre), Move(None)], 0.0, REST_Q_RAD)
            ends = [s.end for s in vp.segments[:3]]
            phis = [K.swivel_angle(vp.arm, q) for q in ends]
            allowed, _ = vp.habit.trial_intervals([pre, deep])
            if not allowed:  # no one swivel serves the whole insertion: each pose at its own
                continue
            assert max(abs(wrap(p - phis[0])) for p in phis) < 1e-6  # one elbow posture for the insertion
            for q, pose in zip(ends, (pre, deep, pre)):
                assert model.within_limits(dev, q, margin_rad=-1e-9)  # never planned into a stop
                assert np.linalg.norm(K.forward(vp.arm, q).tool[:3, 3] - pose[:3, 3]) < 1e-6
            swivels.append(phis[0])
            habit = habit_swivel(cfg.swivel_habit, vp.arm, K.forward(vp.arm, ends[0]).wrist, vp.mouth_m, vp.swivel_rad)
            if L.contains(allowed, habit):  # where the habit's own swivel is allowed, it is the one taken
                assert abs(wrap(phis[0] - habit)) < 1e-9
            else:  # else the allowed swivel nearest to it
                assert min(abs(wrap(phis[0] - e)) for iv in allowed for e in iv) < 1e-9
        seen[name] = np.degrees(swivels)
    assert np.ptp(seen["p04_constant_swivel"]) < np.ptp(seen["p01_mild"])  # the constant habit varies less
    assert np.max(np.abs(seen["p04_constant_swivel"] - seen["p01_mild"])) > 10  # the habits differ


def test_intervals_intersect_across_the_seam():
    a = [(-1.0, 1.0), (3.0, 3.6)]
    b = [(0.5, 3.2)]
    got = L.intersect(a, b)
    assert got == [(0.5, 1.0), (3.0, 3.2)]
    (lo, hi), = L.intersect([(3.0, 3.6)], [(-3.2, -2.9)])  # the second is (3.08, 3.38) a turn on
    assert lo == pytest.approx(2 * math.pi - 3.2) and hi == pytest.approx(2 * math.pi - 2.9)
    assert L.intersect([(0.0, 1.0)], [(2.0, 3.0)]) == []
