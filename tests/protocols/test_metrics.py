"""Outcome measures against hand-computed cases (issue 5's acceptance)."""

import math

import numpy as np
import pytest

from controller import kinematics as K
from controller import model
from protocols import metrics

ARM = model.arm("right")
RATE_HZ = 1000.0


def _rotation(joint: int, total_rad: float, seconds: float, base=None):
    """Ticks of one joint turning at a constant rate (all others fixed)."""
    t = np.arange(0.0, seconds + 1e-9, 1.0 / RATE_HZ)
    q = np.tile(np.zeros(7) if base is None else np.asarray(base, float), (len(t), 1))
    q[:, joint] += total_rad * t / seconds
    return t, q


def _axis_world(joint: int, q0):
    """Axis direction and a point on it for ``joint`` at q0, from the product of exponentials: the
    joint's axis at zero moved by the joints before it."""
    fk0 = K.forward(ARM, np.zeros(7))
    fk = K.forward(ARM, q0)
    # the motion of everything distal to joint-1 is the link transform of the previous link
    # relative to its pose at q = 0
    g = fk.links[joint - 1] @ np.linalg.inv(fk0.links[joint - 1]) if joint > 0 else np.eye(4)
    w = g[:3, :3] @ ARM.axes[joint]
    p = g[:3, :3] @ ARM.axis_points_m[joint] + g[:3, 3]
    return w, p


def _radial(point, joint: int, q0):
    """The point's perpendicular from the joint's axis at q0 (world), and the axis."""
    w, c = _axis_world(joint, q0)
    radial = np.asarray(point) - c
    return radial - (radial @ w) * w, w


def test_constant_tangential_force_over_an_arc_gives_f_r_dtheta():
    """Joint 3 turns by 0.6 rad in 2 s with the others still; the upper-arm sensor (on link 3)
    is pushed with 10 N along its direction of travel and 0.5 N m about the joint's axis:
    E = (F r + tau) dtheta, r the sensor's distance from the axis."""
    joint, dtheta, force_n, torque_nm = 2, 0.6, 10.0, 0.5
    q0 = np.radians([30.0, 20.0, 0.0, 60.0, 0.0, 0.0, 0.0])
    t, q = _rotation(joint, dtheta, 2.0, q0)
    pose = K.forward(ARM, q0).frames["upper_sensor"]
    radial, w = _radial(pose[:3, 3], joint, q0)
    r = float(np.linalg.norm(radial))
    assert r > 0.03  # the sensor sits off the axis (0.06 m offset)
    tangent_world = np.cross(w, radial) / r
    # constant in the sensor frame, because the sensor turns with link 3
    f_s = pose[:3, :3].T @ tangent_world * force_n
    tau_s = pose[:3, :3].T @ w * torque_nm
    wrench = np.zeros((len(t), 4, 6))
    wrench[:, 0, :3], wrench[:, 0, 3:] = f_s, tau_s
    m = metrics.trial_metrics(ARM, t, q, wrench)
    expected = (force_n * r + torque_nm) * dtheta
    assert m.energy_pos_j["upper_sensor"] == pytest.approx(expected, rel=2e-3)
    assert m.energy_neg_j["upper_sensor"] == 0.0
    assert m.energy_pos_j["total"] == pytest.approx(expected, rel=2e-3)
    for other in ("forearm_sensor", "handle_sensor", "tip_sensor"):
        assert m.energy_pos_j[other] == 0.0 and m.energy_neg_j[other] == 0.0
    assert m.force_mean_n["upper_sensor"] == pytest.approx(force_n, rel=1e-12)
    assert m.torque_max_nm["upper_sensor"] == pytest.approx(torque_nm, rel=1e-12)
    # the power profile is flat at (F r + tau) omega
    omega = dtheta / 2.0
    prof = np.array(m.profiles["power.upper_sensor"])
    assert np.allclose(prof[5:-5], (force_n * r + torque_nm) * omega, rtol=2e-3)


def test_a_force_against_the_motion_counts_only_in_negative_energy():
    joint, dtheta, force_n = 2, 0.6, 10.0
    q0 = np.radians([30.0, 20.0, 0.0, 60.0, 0.0, 0.0, 0.0])
    t, q = _rotation(joint, dtheta, 2.0, q0)
    pose = K.forward(ARM, q0).frames["upper_sensor"]
    radial, w = _radial(pose[:3, 3], joint, q0)
    r = float(np.linalg.norm(radial))
    wrench = np.zeros((len(t), 4, 6))
    wrench[:, 0, :3] = -force_n * (pose[:3, :3].T @ (np.cross(w, radial) / r))
    m = metrics.trial_metrics(ARM, t, q, wrench)
    assert m.energy_pos_j["upper_sensor"] == 0.0
    assert m.energy_neg_j["upper_sensor"] == pytest.approx(-force_n * r * dtheta, rel=2e-3)
    assert m.energy_pos_j["total"] == 0.0


def test_tip_path_of_an_elbow_flexion_is_the_arc_and_the_elbow_does_not_move():
    dtheta = 0.8
    q0 = np.radians([10.0, 0.0, 0.0, 20.0, 0.0, 0.0, 0.0])
    t, q = _rotation(3, dtheta, 1.5, q0)
    radial, _ = _radial(K.forward(ARM, q0).tool[:3, 3], 3, q0)
    m = metrics.trial_metrics(ARM, t, q, np.zeros((len(t), 4, 6)))
    assert m.path_tip_m == pytest.approx(np.linalg.norm(radial) * dtheta, rel=1e-4)
    assert m.path_elbow_m == pytest.approx(0.0, abs=1e-12)
    assert m.rom_deg[3] == pytest.approx(math.degrees(dtheta), abs=0.6)  # sampled at 100 Hz
    assert m.energy_pos_j["total"] == 0.0 and m.energy_neg_j["total"] == 0.0
    # constant angular speed: the tip's speed is r omega throughout
    assert m.peak_speed_mps == pytest.approx(np.linalg.norm(radial) * dtheta / 1.5, rel=1e-3)


def test_a_stationary_device_has_zero_path_and_no_energy():
    t = np.arange(0.0, 3.0, 1.0 / RATE_HZ)
    q = np.tile(np.radians([20.0, 10.0, 5.0, 40.0, 0.0, 0.0, 0.0]), (len(t), 1))
    wrench = np.zeros((len(t), 4, 6))
    wrench[:, :, 2] = 7.0  # pressing without moving does no work
    m = metrics.trial_metrics(ARM, t, q, wrench)
    assert m.path_tip_m == 0.0 and m.path_elbow_m == 0.0
    # (floating-point dust of the numerical differentiation, twelve orders below a real trial)
    assert abs(m.energy_pos_j["total"]) < 1e-9 and abs(m.energy_neg_j["total"]) < 1e-9
    assert m.peak_speed_mps < 1e-9 
    assert m.force_mean_n["all"] == pytest.approx(21.0)


def test_split_energy_keeps_the_signs_apart():
    t = np.linspace(0.0, 2.0, 2001)
    p = np.where(t < 1.0, 3.0, -2.0)  # 3 W for 1 s then -2 W for 1 s
    pos, neg = metrics.split_energy(t, p)
    assert pos == pytest.approx(3.0, abs=3e-3) and neg == pytest.approx(-2.0, abs=3e-3)


# ---------------------------------------------------------------- SPARC
def test_sparc_of_the_published_gaussian_example():
    """The SPARC authors' worked example (siva82kb/monalysa, docs notebook "Smoothness analysis"):
    a Gaussian speed profile exp(-(5 t)^2) on t = -1 .. 1 s at 100 Hz has SPARC -1.414."""
    t = np.arange(-1.0, 1.0, 0.01)
    assert metrics.sparc(np.exp(-((5.0 * t) ** 2)), 100.0) == pytest.approx(-1.414, abs=5e-4)


def test_sparc_is_dimensionless_and_falls_with_submovements():
    fs = 100.0
    t = np.arange(0.0, 4.0, 1.0 / fs)

    def gauss(loc, dur=1.0):
        return np.exp(-((5.0 * (t - loc) / dur) ** 2))

    one = metrics.sparc(gauss(2.0), fs)
    assert metrics.sparc(3.7 * gauss(2.0), fs) == pytest.approx(one, rel=1e-12)  # amplitude
    t2 = np.arange(0.0, 8.0, 1.0 / fs)
    slow = np.exp(-((5.0 * (t2 - 4.0) / 2.0) ** 2))
    assert metrics.sparc(slow, fs) == pytest.approx(one, abs=0.02)  # duration
    two = metrics.sparc(gauss(1.6) + gauss(2.4), fs)
    three = metrics.sparc(gauss(1.2) + gauss(2.0) + gauss(2.8), fs)
    assert one > two > three
