"""Mirror therapy's geometry (controller.mirror): the mirrored pose and swivel by what they mean
(the other arm's FK and IK), the segment distance against dense sampling, the target's checks."""

import math

import numpy as np
import pytest

from controller import kinematics as K
from controller import mirror as MI
from controller import model

RIGHT, LEFT = model.arm("right"), model.arm("left")


def _mirrored(pose):
    out = np.zeros((4, 4))
    MI.mirror_pose_kernel(np.ascontiguousarray(pose), out)
    return out


def test_the_mirrored_pose_is_the_other_arms_pose_at_the_same_angles_and_a_proper_rotation():
    for q in model.random_configurations(RIGHT, 200, np.random.default_rng(1)):
        m = _mirrored(K.forward(RIGHT, q).tool)
        np.testing.assert_allclose(m, K.forward(LEFT, q).tool, atol=1e-12)
        assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(_mirrored(m), K.forward(RIGHT, q).tool, atol=1e-12)  # an involution


def test_the_mirrored_swivel_is_pi_minus_phi_and_the_other_arms_ik_gives_back_the_angles():
    """The sign derived in controller/mirror.py, checked by the IK: at the mirrored pose with
    pi - phi the left arm's closed form returns the right arm's angles."""
    worst = 0.0
    for q in model.random_configurations(RIGHT, 300, np.random.default_rng(2)):
        phi = K.swivel_angle(RIGHT, q)
        assert MI.mirrored_swivel(phi) == pytest.approx(K.swivel_angle(LEFT, q), abs=1e-9)
        q_left = K.inverse(LEFT, _mirrored(K.forward(RIGHT, q).tool), MI.mirrored_swivel(phi))
        worst = max(worst, float(np.abs(q_left - q).max()))
    assert worst < 1e-8
    # and the wrap stays in (-pi, pi]
    for phi in (-math.pi, -3.0, -0.1, 0.0, 0.1, 3.0, math.pi):
        assert -math.pi < MI.mirrored_swivel(phi) <= math.pi


def _sampled_distance(a0, a1, b0, b1, n=400):
    s = np.linspace(0.0, 1.0, n)[:, None]
    pa, pb = a0 + s * (a1 - a0), b0 + s * (b1 - b0)
    return float(np.min(np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)))


def test_the_segment_distance_matches_dense_sampling_and_the_degenerate_cases():
    rng = np.random.default_rng(3)
    for _ in range(300):
        a0, a1, b0, b1 = rng.uniform(-0.5, 0.5, (4, 3))
        d = MI.segment_distance(*a0, *a1, *b0, *b1)
        sampled = _sampled_distance(a0, a1, b0, b1)
        assert d <= sampled + 1e-12  # the exact minimum is never above a sampled one
        assert d >= sampled - 2e-3  # and the sampling's step (1/400 of <= 1.7 m) bounds the gap
    p = np.array([0.1, 0.2, 0.3])
    assert MI.segment_distance(*p, *p, *(p + [0, 0, 1.0]), *(p + [0, 0, 2.0])) == pytest.approx(1.0)  # a point
    assert MI.segment_distance(0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0) == pytest.approx(1.0)  # parallel


def _arm_points(a, q):
    f = K.forward(a, q)
    return np.ascontiguousarray([f.elbow, f.wrist, f.tool[:3, 3]])


def test_the_arms_distance_of_mirrored_arms_hanging_is_the_shoulder_width():
    q = np.zeros(7)
    d = MI.arms_distance_kernel(_arm_points(RIGHT, q), MI.shoulder_in_trunk_m("right", 0.4),
                                _arm_points(LEFT, q), MI.shoulder_in_trunk_m("left", 0.4))
    assert d == pytest.approx(0.4, abs=1e-9)  # both arms straight down, parallel


def _target(q_leader, min_distance=0.15, width=0.4):
    f = K.forward(RIGHT, q_leader)
    lim = np.array(LEFT.joint_limits_rad)
    out, res = np.zeros(7), np.zeros(2)
    status = MI.mirror_target_kernel(
        np.asarray(q_leader, float), np.ascontiguousarray(f.tool), _arm_points(RIGHT, q_leader),
        MI.shoulder_in_trunk_m("right", width), MI.shoulder_in_trunk_m("left", width), np.ascontiguousarray(LEFT.axes),
        np.ascontiguousarray(LEFT.axis_points_m), np.ascontiguousarray(lim[:, 0]), np.ascontiguousarray(lim[:, 1]),
        min_distance, np.zeros((4, 4)), np.zeros((7, 4, 4)), np.zeros((7, 3)), np.zeros((3, 3)), out, res)
    return status, out, res[0]


def test_the_mirror_target_is_taken_clamped_to_the_limits_and_refused_when_the_arms_would_come_too_close():
    q = np.radians([40.0, 10.0, 20.0, 60.0, 0.0, 0.0, 0.0])
    status, out, d = _target(q)
    assert status == MI.TARGET_OK
    np.testing.assert_allclose(out, q)
    # the target's links are where the left arm's FK puts them: their distance to the leader's
    pts = _arm_points(LEFT, out)
    assert d == pytest.approx(MI.arms_distance_kernel(pts, MI.shoulder_in_trunk_m("left", 0.4), _arm_points(RIGHT, q),
                                                      MI.shoulder_in_trunk_m("right", 0.4)), abs=1e-12)
    beyond = q.copy()
    beyond[3] = LEFT.joint_limits_rad[3, 1] + 0.01  # the elbow waits at its limit, the others follow
    status, out, _ = _target(beyond)
    assert status == MI.TARGET_OK and out[3] == LEFT.joint_limits_rad[3, 1]
    np.testing.assert_array_equal(np.delete(out, 3), np.delete(beyond, 3))
    # a cross-body reach (the hand 0.22 m or more medial of the shoulder, past the midline of a
    # 0.4 m wide trunk) mirrored: the hands would meet; the limit is on the target's links
    qs = model.random_configurations(RIGHT, 5000, np.random.default_rng(4))
    crossing = next(q for q in qs if K.forward(RIGHT, q).tool[0, 3] < -0.22)
    status, _, d_cross = _target(crossing)
    assert status == MI.TARGET_TOO_CLOSE and d_cross < 0.15
    assert _target(crossing, min_distance=d_cross - 1e-3)[0] == MI.TARGET_OK  # the limit, not something else
