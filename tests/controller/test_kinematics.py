"""Kinematics as math: FK against Pinocchio, IK round trips, Jacobians against finite differences,
the swivel geometry at and near the straight elbow, mirrored arms, and bad input."""

import math

import numpy as np
import pinocchio as pin
import pytest

from controller import kinematics as K
from controller import model
from controller.errors import InputError, SingularConfiguration, UnreachablePose
from controller.gravity import pinocchio_model

SIDES = ("right", "left")


@pytest.fixture(params=SIDES)
def arm(request):
    return model.arm(request.param)


def test_fk_matches_pinocchio_on_the_exported_urdf(arm):
    """The dissertation's product of exponentials (eq. 2.4, numpy) against Pinocchio's frames
    on the exported URDF; ``forward`` (which Pinocchio evaluates) equals it to rounding."""
    pm = pinocchio_model(arm)
    data = pm.createData()
    ids = {name: pm.getFrameId(name) for name in model.FRAME_NAMES}
    link_ids = [pm.getFrameId(f"link{k}") for k in range(1, 8)]
    qs = model.random_configurations(arm, 1000, np.random.default_rng(11))
    worst_pos = worst_rot = 0.0
    worst_fast = 0.0
    for q in qs:
        fk = K.forward_poe(arm, q)
        fast = K.forward(arm, q)
        worst_fast = max(worst_fast, float(np.max(np.abs(fast.links - fk.links))), float(np.max(np.abs(fast.axes - fk.axes))),
                         max(float(np.max(np.abs(fast.frames[n] - fk.frames[n]))) for n in fk.frames))
        pin.framesForwardKinematics(pm, data, q)
        poses = [(fk.links[k], data.oMf[i]) for k, i in enumerate(link_ids)]
        poses += [(fk.frames[n], data.oMf[i]) for n, i in ids.items()]
        for ours, theirs in poses:
            worst_pos = max(worst_pos, float(np.max(np.abs(ours[:3, 3] - theirs.translation))))
            worst_rot = max(worst_rot, float(np.linalg.norm(pin.log3(ours[:3, :3].T @ theirs.rotation))))
    assert worst_pos < 1e-9
    assert worst_rot < 1e-9
    assert worst_fast < 1e-12


def test_zero_configuration_is_table_2_1(arm):
    fk = K.forward(arm, np.zeros(7))
    np.testing.assert_allclose(fk.elbow, [0, 0, -0.3036], atol=1e-15)
    np.testing.assert_allclose(fk.wrist, [0, 0, -0.5806], atol=1e-15)
    np.testing.assert_allclose(fk.tool[:3, :3], np.eye(3), atol=1e-15)
    # Straight elbow: the elbow circle has zero radius and the swivel angle is undefined.
    circle = K.elbow_circle(arm, fk.wrist)
    assert circle.radius_m < 1e-8  # zero up to rounding (it grows as sqrt(U + L - d))
    with pytest.raises(SingularConfiguration, match="elbow is straight"):
        K.swivel_angle(arm, np.zeros(7))


def test_axes_are_unit_and_w2_is_orthogonal_to_w1(arm):
    np.testing.assert_allclose(np.linalg.norm(arm.axes, axis=1), 1.0, atol=1e-15)
    assert abs(arm.axes[0] @ arm.axes[1]) < 1e-15
    # The corrected table 2.2 value (printed 0.8089).
    assert abs(arm.axes[1][1]) == pytest.approx(0.8049, abs=5e-5)


def test_ik_round_trip_on_10000_configurations(arm):
    qs = model.random_configurations(arm, 10_000, np.random.default_rng(7))
    skipped, worst = 0, 0.0
    for q in qs:
        ang13, ang35 = K.singularity_distance(arm, q)
        if ang13 < math.radians(2.0) or ang35 < math.radians(1.0):
            skipped += 1
            continue
        fk = K.forward(arm, q)
        q_back = K.inverse(arm, fk.tool, K.swivel_angle(arm, q))
        worst = max(worst, float(np.max(np.abs(q_back - q))))
    fraction = skipped / len(qs)
    print(f"{arm.side}: IK round trip worst {worst:.2e} rad, skipped as singular {fraction:.2%}")
    assert worst < 1e-8
    assert fraction < 0.02  # the elbow within 1 deg of straight is 1/105 of its range


def test_jacobians_match_finite_differences(arm):
    h = 1e-6
    shapes = {"upper_sensor": 3, "forearm_sensor": 5, "handle_sensor": 7, "tip_sensor": 7, "handle": 7, "tool": 7}
    for q in model.random_configurations(arm, 100, np.random.default_rng(3)):
        fk = K.forward(arm, q)
        for frame, n in shapes.items():
            jac = fk.jacobian(frame)
            assert jac.shape == (6, n)
            for i in range(7):
                dq = np.zeros(7)
                dq[i] = h
                plus, minus = K.forward(arm, q + dq).frames[frame], K.forward(arm, q - dq).frames[frame]
                lin = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
                dr = (plus[:3, :3] - minus[:3, :3]) / (2 * h) @ fk.frames[frame][:3, :3].T
                ang = np.array([dr[2, 1], dr[0, 2], dr[1, 0]])
                expected = np.concatenate([lin, ang]) if i < n else np.zeros(6)
                column = jac[:, i] if i < n else np.zeros(6)
                np.testing.assert_allclose(column, expected, atol=1e-6)
                if i >= n:  # a sensor does not move with joints distal to it
                    np.testing.assert_allclose(np.concatenate([lin, ang]), 0.0, atol=1e-9)


def test_near_straight_elbow_swivel_and_ik_stay_finite_and_continuous(arm):
    base = np.radians([30, 20, 40, 0, 10, 5, -5])
    elbows = np.radians(np.linspace(2.0, 1e-4, 400))
    swivels, solutions = [], []
    for th4 in elbows:
        q = base.copy()
        q[3] = th4
        phi = K.swivel_angle(arm, q)
        assert math.isfinite(phi)
        q_back = K.inverse(arm, K.forward(arm, q).tool, phi)
        assert np.all(np.isfinite(q_back))
        np.testing.assert_allclose(q_back, q, atol=1e-6)
        swivels.append(phi)
        solutions.append(q_back)
    # Continuity: no jump between neighbouring samples (0.005 deg of elbow apart).
    assert np.max(np.abs(np.diff(np.unwrap(swivels)))) < math.radians(0.5)
    assert np.max(np.abs(np.diff(np.array(solutions), axis=0))) < math.radians(0.5)


def test_straight_elbow_ik_convention(arm):
    q = np.radians([30, 20, 40, 0, 10, 5, -5])
    tool = K.forward(arm, q).tool
    q_back = K.inverse(arm, tool, 1.234)  # any swivel: the elbow circle is a point
    assert q_back[2] == 0.0  # theta 3 = 0 by convention, theta 5 takes the rotation
    np.testing.assert_allclose(K.forward(arm, q_back).tool, tool, atol=1e-9)


def test_left_arm_mirrors_right():
    right, left = model.arm("right"), model.arm("left")
    m = model.MIRROR
    for q in model.random_configurations(right, 200, np.random.default_rng(5)):
        fr, fl = K.forward(right, q), K.forward(left, q)
        np.testing.assert_allclose(fl.elbow, m @ fr.elbow, atol=1e-14)
        np.testing.assert_allclose(fl.tool[:3, 3], m @ fr.tool[:3, 3], atol=1e-14)
        np.testing.assert_allclose(fl.tool[:3, :3], m @ fr.tool[:3, :3] @ m, atol=1e-14)


def test_elbow_circle_follows_eq_1_9(arm):
    for q in model.random_configurations(arm, 200, np.random.default_rng(9)):
        if q[3] < 0.02:
            continue
        fk = K.forward(arm, q)
        circle = K.elbow_circle(arm, fk.wrist)
        np.testing.assert_allclose(circle.elbow(K.swivel_angle(arm, q)), fk.elbow, atol=1e-12)
        # Corrected eq. 1.8: the elbow sits U from the shoulder and L from the wrist.
        e = np.array(circle.elbow(0.3))
        assert np.linalg.norm(e) == pytest.approx(arm.upper_length_m, abs=1e-12)
        assert np.linalg.norm(e - fk.wrist) == pytest.approx(arm.lower_length_m, abs=1e-12)


def test_unreachable_pose_reports_distance(arm):
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, -0.9]  # the tool 0.9 m below the shoulder: wrist at 0.7206 m
    with pytest.raises(UnreachablePose) as info:
        K.inverse(arm, pose, 0.0)
    assert info.value.distance_m == pytest.approx(0.7206 - 0.5806, abs=1e-9)
    assert "allowed" in str(info.value)
    pose[:3, 3] = [0.0, 0.0, -0.18]  # wrist at the shoulder: nearer than |U - L|
    with pytest.raises(UnreachablePose):
        K.inverse(arm, pose, 0.0)


@pytest.mark.parametrize("bad, field", [
    (np.zeros(6), "q"), (np.full(7, np.nan), "q"), ("seven", "q"), (np.zeros((7, 1)), "q"),
])
def test_forward_refuses_bad_q(bad, field):
    with pytest.raises(InputError) as info:
        K.forward(model.arm("right"), bad)
    assert info.value.field == field
    assert "allowed" in str(info.value)


def test_bad_arguments_name_the_field():
    a = model.arm("right")
    with pytest.raises(InputError, match="side.*allowed: 'right' or 'left'"):
        model.arm("middle")
    with pytest.raises(InputError, match="arm"):
        K.forward("right", np.zeros(7))
    good = K.forward(a, np.radians([10, 10, 10, 30, 0, 0, 0])).tool
    with pytest.raises(InputError, match="swivel_rad"):
        K.inverse(a, good, float("nan"))
    skewed = good.copy()
    skewed[0, 0] += 0.1
    with pytest.raises(InputError, match="tool_pose.*rotation"):
        K.inverse(a, skewed, 0.0)
    with pytest.raises(InputError, match="tool_pose.*shape"):
        K.inverse(a, np.eye(3), 0.0)
    with pytest.raises(InputError, match="frame"):
        K.jacobian(a, np.zeros(7), "elbow_sensor")
