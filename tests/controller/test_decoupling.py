"""Decoupling against the printed matrices of section 3.3, and the maps' round trips."""

import numpy as np
import pytest

from controller import decoupling as D
from controller import model
from controller.errors import InputError


@pytest.fixture(params=model.SIDES)
def dec(request):
    return D.Decoupler(model.arm(request.param))


def test_torque_coupling_reproduces_the_printed_matrix():
    d = D.torque_coupling(model.arm("right"))
    printed = D.PRINTED_TORQUE_COUPLING
    mask = np.ones_like(d, dtype=bool)
    for i, j in D.UNREPRODUCIBLE_ENTRIES:
        mask[i, j] = False
    assert np.max(np.abs(d - printed)[mask]) < 0.01
    # Row 6: cable 7 over joint 6's 23.4 mm pulley gives the same 27.07 as (6, 6), not 26.61.
    assert d[5, 6] == pytest.approx(d[5, 5], rel=1e-12)
    assert d[5, 6] == pytest.approx(27.07, abs=0.005)
    assert abs(printed[5, 6] - d[5, 6]) > 0.4
    # Upper triangular within the coupled groups 1-4, 5, 6-7 (section 3.3).
    assert np.all(np.tril(d, -1) == 0)
    assert np.all(d[:4, 4:] == 0) and d[4, 5] == 0 and d[4, 6] == 0


def test_printed_inverse_agrees_except_its_sign_typos():
    inv = np.linalg.inv(D.torque_coupling(model.arm("right")))
    printed = D.PRINTED_TORQUE_COUPLING_INVERSE
    # (1, 3) and (1, 4) are printed with the wrong sign; (6, 7) follows the printed 26.61.
    diff = np.abs(inv - printed)
    for i, j in ((0, 2), (0, 3), (5, 6)):
        diff[i, j] = 0
    assert np.max(diff) < 6e-5
    assert inv[0, 2] == pytest.approx(-printed[0, 2], abs=1e-4)


def test_left_arm_has_the_same_transmission():
    np.testing.assert_array_equal(D.torque_coupling(model.arm("left")), D.torque_coupling(model.arm("right")))


def test_maps_round_trip_and_position_is_transpose(dec):
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(dec.position, dec.torque.T)
    for _ in range(1000):
        x = rng.uniform(-3, 3, 7)
        np.testing.assert_allclose(dec.joint_angles(dec.motor_angles(x)), x, atol=1e-12)
        np.testing.assert_allclose(dec.motor_angles(dec.joint_angles(x)), x, atol=1e-12)
        np.testing.assert_allclose(dec.joint_torques(dec.motor_torques(x)), x, atol=1e-12)
        np.testing.assert_allclose(dec.motor_torques(dec.joint_torques(x)), x, atol=1e-12)


def test_power_is_the_same_on_both_sides(dec):
    """tau_J . dtheta_J = tau_M . dtheta_M: the reason D^P = (D^tau)^T."""
    rng = np.random.default_rng(1)
    for _ in range(100):
        tau_m, vel_j = rng.normal(size=7), rng.normal(size=7)
        assert dec.joint_torques(tau_m) @ vel_j == pytest.approx(tau_m @ dec.motor_angles(vel_j), rel=1e-12)


def test_bad_input_is_refused(dec):
    with pytest.raises(InputError, match="torque_joint_nm"):
        dec.motor_torques([1.0, 2.0])
    with pytest.raises(InputError, match="angle_motor_rad.*NaN"):
        dec.joint_angles([np.nan] * 7)
