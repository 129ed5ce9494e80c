"""Gravity torques against an independent potential-energy derivative, and identification."""

import numpy as np
import pinocchio as pin
import pytest

from controller import gravity as G
from controller import kinematics as K
from controller import model
from controller.errors import InputError


@pytest.fixture(params=model.SIDES)
def arm(request):
    return model.arm(request.param)


def potential_energy(arm, q):
    """V = sum m g z_com, with the centres of mass carried by our own FK (not Pinocchio)."""
    fk = K.forward(arm, q)
    com_local = arm.link_com0_m - arm.axis_points_m
    z = [(fk.links[k][:3, :3] @ com_local[k] + fk.links[k][:3, 3])[2] for k in range(7)]
    return model.GRAVITY_MPS2 * float(np.dot(arm.link_mass_kg, z))


def test_gravity_torque_is_the_gradient_of_potential_energy(arm):
    g = G.GravityModel(arm)
    h = 1e-6
    for q in model.random_configurations(arm, 50, np.random.default_rng(2)):
        grad = [(potential_energy(arm, q + h * e) - potential_energy(arm, q - h * e)) / (2 * h) for e in np.eye(7)]
        np.testing.assert_allclose(g.torque(q), grad, atol=1e-7)


def test_regressor_path_equals_pinocchio_gravity(arm):
    g = G.GravityModel(arm)
    data = g.model.createData()
    for q in model.random_configurations(arm, 50, np.random.default_rng(4)):
        np.testing.assert_allclose(g.torque(q), pin.computeGeneralizedGravity(g.model, data, q), atol=1e-12)


def test_identification_recovers_table_a3_from_50_noisy_poses(arm):
    rng = np.random.default_rng(2026)
    truth = G.GravityModel(arm)
    test_q = model.random_configurations(arm, 2000, rng)
    true_test = np.array([truth.torque(q) for q in test_q])
    peak = np.max(np.abs(true_test), axis=0)
    # Measurement noise: 1 % of each joint's peak torque; encoder noise 1e-4 rad.
    noise_nm = 0.01 * peak
    poses = model.random_configurations(arm, 50, rng)
    held = np.array([truth.torque(q) for q in poses]) + rng.normal(0.0, noise_nm, (50, 7))
    measured_q = poses + rng.normal(0.0, 1e-4, poses.shape)
    fit = G.identify(arm, measured_q, held, noise_std_nm=noise_nm)
    fitted = G.GravityModel(arm, fit.params)
    error = np.max(np.abs(np.array([fitted.torque(q) for q in test_q]) - true_test), axis=0)
    print(f"{arm.side}: rank {fit.rank}/28, worst torque error / peak per joint {np.round(error / peak, 4)}")
    assert np.all(error <= 0.02 * peak)
    assert fit.rank < G.N_PARAMS  # gravity alone cannot identify all 28


def test_identification_refuses_bad_input(arm):
    with pytest.raises(InputError, match="q_poses"):
        G.identify(arm, np.zeros((3, 7)), np.zeros((3, 7)))
    with pytest.raises(InputError, match="torque_poses_nm"):
        G.identify(arm, np.zeros((6, 7)), np.zeros((5, 7)))
    with pytest.raises(InputError, match="NaN"):
        G.identify(arm, np.full((6, 7), np.nan), np.zeros((6, 7)))
