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


PATIENTS = ("p01_mild", "p03_left_small", "p04_constant_swivel", "p05_elbow_low")


def _swivel(arm, q) -> float:
    return float(K.swivel_angle(arm, q))


@pytest.mark.parametrize("name", PATIENTS)
def test_a_hand_free_touch_puts_the_tip_on_the_target_at_the_habits_swivel_with_its_own_hand(name):
    """Chapter 5's touch (``Move.hand_free``): the tip at the plate's point (1e-9 m), the wrist's
    joints at the patient's rest, the swivel its habit's wherever the pose's allowed swivels hold
    it (else an end of the interval it is clamped to), every joint inside the device's stops."""
    from server.sim.habit import touch_posture

    cfg, vp = _patient(name)
    lo, hi = np.array(vp.arm.joint_limits_rad).T
    at_habit = 0
    for t in spec.load("swivel-reach").targets:
        pose = t.pose(cfg.device_height_m, cfg.side)
        q = touch_posture(vp.habit, pose[:3, 3], REST_Q_RAD[4:7], REST_Q_RAD, pose[:3, :3])
        fk = K.forward(vp.arm, q)
        assert np.linalg.norm(fk.tool[:3, 3] - pose[:3, 3]) < 1e-9
        assert np.array_equal(q[4:7], REST_Q_RAD[4:7])
        assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
        want = habit_swivel(vp.habit.habit, vp.arm, fk.wrist, vp.habit.mouth_m, vp.habit.swivel_rad)
        intervals = vp.habit.trial_intervals([fk.tool])[0]
        inside = any(a <= want <= b or a <= want + 2 * math.pi <= b or a <= want - 2 * math.pi <= b
                     for a, b in intervals)
        got = _swivel(vp.arm, q)
        if inside:
            assert abs(wrap(got - want)) < 1e-6
            at_habit += 1
        else:
            assert min(min(abs(wrap(got - a)), abs(wrap(got - b))) for a, b in intervals) < 1e-6
    assert at_habit >= 2  # (p01 and p04: 2 of 3, T1's interval clamps them; p03, p05: 3 of 3)


@pytest.mark.parametrize("name", PATIENTS)
def test_a_hand_free_reach_keeps_the_habit_along_the_way_inside_the_stops_without_a_flip(name):
    """``habit_path``: at every point the tool keeps the joint-space line's pose (a self-motion of
    the elbow, 1e-9 m), every joint 3 degrees inside the stops, no joint turning more than
    ``PATH_STEP_RAD`` per point; and the elbow is nearer the habit's swivel than the line's."""
    from server.sim.habit import PATH_SAMPLES, PATH_STEP_RAD, habit_path, path_weight, touch_posture

    cfg, vp = _patient(name)
    lo, hi = vp.habit.plan_arms[-1][1].joint_limits_rad.T
    nearer = closer = 0
    for t in spec.load("swivel-reach").targets:
        pose = t.pose(cfg.device_height_m, cfg.side)
        q_to = touch_posture(vp.habit, pose[:3, 3], REST_Q_RAD[4:7], REST_Q_RAD, pose[:3, :3])
        for a, b in ((REST_Q_RAD, q_to), (q_to, REST_Q_RAD)):
            x, offsets = habit_path(vp.habit, a, b)
            assert x[0] == 0.0 and x[-1] == 1.0 and np.all(np.diff(x) > 0) and not offsets[[0, -1]].any()
            full = offsets / np.maximum(path_weight(x), 1e-12)[:, None]
            prev, x_prev = np.array(a), 0.0
            for xk, dk in zip(x[1:-1], full[1:-1]):
                line = a + (b - a) * xk
                q = line + dk
                assert np.linalg.norm(K.forward(vp.arm, q).tool[:3, 3] - K.forward(vp.arm, line).tool[:3, 3]) < 1e-9
                assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
                points = round((xk - x_prev) * (PATH_SAMPLES - 1))  # since the last point taken
                assert np.abs(q - prev).max() <= PATH_STEP_RAD * points + 1e-9
                prev, x_prev = q, xk
                fk = K.forward(vp.arm, line)
                want = habit_swivel(vp.habit.habit, vp.arm, fk.wrist, vp.habit.mouth_m, vp.habit.swivel_rad)
                nearer += abs(wrap(_swivel(vp.arm, q) - want)) <= abs(wrap(_swivel(vp.arm, line) - want)) + 1e-9
                closer += 1
    assert nearer == closer and closer >= 3 * 2 * 5  # every point taken; at least 5 of 11 per reach


def _reach_swivel_error(name: str, hand_free: bool) -> tuple[float, float]:
    """One reach to the swivel protocol's T2 and back in gravity mode: the device's swivel against
    the patient's habit at each recorded wrist point while the elbow is bent (degrees: mean |error|
    and the swivel at the target)."""
    from server.devices.clock import SimClock
    from server.realtime.loop import LoopConfig, LoopCore
    from server.realtime.runners import SimRunner
    from server.sim import MockDevice

    clock = SimClock()
    dev = MockDevice(patient=name, clock=clock)
    dev.enable_override = True
    runner = SimRunner(LoopCore(dev.arm, LoopConfig(initial_mode="gravity")), dev, clock)
    runner.run(0.3)
    pose = spec.load("swivel-reach").target("T2").pose(dev.cfg.device_height_m, dev.cfg.side)
    end = dev.perform([Move(pose, dwell_s=0.5, hand_free=hand_free), Move(None, hand_free=hand_free)])
    runner.run(end - clock.now() + 0.5)
    rows, _, events = runner.drain()
    assert not [e for e in events if e["kind"] == "fault"], events
    sl, vp = runner.core.layout.slices, dev.patient
    errors, at_target = [], None
    for row in rows[::20]:
        q = row[sl["q_rad"]]
        if q[3] < math.radians(40):
            continue
        fk = K.forward(vp.arm, q)
        want = habit_swivel(vp.habit.habit, vp.arm, fk.wrist, vp.habit.mouth_m, vp.habit.swivel_rad)
        errors.append(abs(math.degrees(wrap(float(row[sl["swivel_rad"]]) - want))))
    tip = rows[:, sl["tool_m"]]
    closest = int(np.argmin(np.linalg.norm(tip - pose[:3, 3], axis=1)))
    at_target = math.degrees(float(rows[closest, sl["swivel_rad"]]))
    return float(np.mean(errors)), at_target


def test_in_the_closed_loop_a_hand_free_reach_follows_the_habit_and_the_habits_part():
    """On the mock in gravity mode: the mouth-rule patient's elbow is nearer its habit along a
    hand-free reach than along the same reach with the plate's hand orientation and a joint-space
    path; at the target the mouth-rule and the constant-swivel patients' elbows part."""
    free_err, free_p01 = _reach_swivel_error("p01_mild", True)
    fixed_err, _ = _reach_swivel_error("p01_mild", False)
    _, free_p04 = _reach_swivel_error("p04_constant_swivel", True)
    print(f"p01 mean |swivel - habit|: hand free {free_err:.1f} deg, plate's hand {fixed_err:.1f} deg; "
          f"at T2: p01 {free_p01:.1f}, p04 {free_p04:.1f} deg")
    assert free_err < 0.6 * fixed_err
    assert abs(free_p01 - free_p04) > 20.0
