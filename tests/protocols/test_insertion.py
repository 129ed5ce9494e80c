"""Insertion of the peg (protocols/insertion.py) on paths built to mean each case, and the mock's
plates placed where the runner's holes are (the tip meets the face, goes in only at the hole)."""

import numpy as np
import pytest

from controller.errors import InputError
from protocols.insertion import HOLE_RADIUS_M, INSERTED_DEPTH_M, insertion
from server.sim import MockDevice

CENTER, AXIS = np.array([0.1, 0.5, 0.0]), np.array([0.0, 1.0, 0.0])


def _path(offset_m, depth_m, n=1001):
    """The tip from 5 cm before the face to ``depth_m`` past it, ``offset_m`` off the hole's axis."""
    s = np.linspace(-0.05, depth_m, n)
    tip = CENTER + s[:, None] * AXIS + np.array([offset_m, 0.0, 0.0])
    return np.linspace(0.0, 1.0, n), tip, np.where(s > 0, 3.0, 0.0)


def test_a_peg_on_the_axis_and_deep_enough_is_in_and_when():
    t, tip, force = _path(0.002, 0.02)
    r = insertion(t, tip, CENTER, AXIS, force)
    assert r.inserted and r.depth_max_m == pytest.approx(0.02)
    # it went in when the tip passed INSERTED_DEPTH_M: at (0.05 + 0.01) / 0.07 of the path
    assert r.t_from_press_s == pytest.approx((0.05 + INSERTED_DEPTH_M) / 0.07, abs=1e-3)
    assert r.tip_force_n == 3.0 and "in after" in r.note


def test_off_the_hole_or_not_deep_enough_is_not_in_and_says_why():
    t, tip, force = _path(HOLE_RADIUS_M + 0.002, 0.02)
    r = insertion(t, tip, CENTER, AXIS, force)
    assert not r.inserted and r.t_from_press_s is None and "10 mm of the hole's axis" in r.note
    t, tip, force = _path(0.0, 0.005)
    r = insertion(t, tip, CENTER, AXIS, force)
    assert not r.inserted and "only 0.5 cm past the face" in r.note
    t, tip, force = _path(0.0, -0.03)
    r = insertion(t, tip, CENTER, AXIS, force)
    assert not r.inserted and "3.0 cm short of the face" in r.note


def test_the_mock_places_plates_whose_face_pushes_back_and_whose_hole_lets_the_peg_in():
    dev = MockDevice(None)
    dev.place_plates([(CENTER.tolist(), AXIS.tolist())])
    (plate,) = dev.plates
    face = plate.force(CENTER + np.array([0.03, 0.005, 0.0]), np.zeros(3))  # on the face, 5 mm into it
    assert face @ AXIS == pytest.approx(-plate.stiffness_n_per_m * 0.005)
    hole = plate.force(CENTER + np.array([0.0, 0.015, 0.0]), np.zeros(3))  # in the hole, on its axis
    assert np.linalg.norm(hole) == 0.0
    with pytest.raises(InputError, match=r"holes\[0\].axis.*unit vector"):
        dev.place_plates([(CENTER.tolist(), [0.0, 2.0, 0.0])])
