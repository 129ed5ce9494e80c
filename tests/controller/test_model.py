"""The device model's data and configuration."""

import numpy as np
import pytest

from controller import model
from controller.errors import InputError
from controller.urdf import urdf_text


def test_both_arms_share_lengths_and_mass():
    r, l = model.arm("right"), model.arm("left")
    assert r.upper_length_m == pytest.approx(0.3036) and r.lower_length_m == pytest.approx(0.2770)
    np.testing.assert_array_equal(r.link_mass_kg, l.link_mass_kg)
    np.testing.assert_allclose(l.link_com0_m, r.link_com0_m * [-1, 1, 1])
    # Table 2.2's left column is -M w_R.
    np.testing.assert_allclose(l.axes[2:], [[0, 0, -1], [1, 0, 0], [0, 0, -1], [0, -1, 0], [1, 0, 0]])


def test_model_is_frozen():
    a = model.arm("right")
    with pytest.raises(ValueError):
        a.axes[0, 0] = 1.0
    with pytest.raises(Exception):
        a.side = "left"


def test_frame_offsets_are_configuration():
    offsets = model.offsets_from_mapping({"tool": {"xyz_m": [0.0, 0.01, -0.80]}})
    a = model.arm("left", offsets)
    np.testing.assert_allclose(a.frames0["tool"][1][:3, 3], [0.0, 0.01, -0.80])
    assert 'name="tool"' in urdf_text(a)
    with pytest.raises(InputError, match="frames.elbow_pad"):
        model.offsets_from_mapping({"elbow_pad": {"xyz_m": [0, 0, 0]}})
    with pytest.raises(InputError, match="offsets.tool.link"):
        model.offsets_from_mapping({"tool": {"link": 9}})


def test_joint_limits_are_checked():
    with pytest.raises(InputError, match="joint_limits_deg"):
        model.arm("right", joint_limits_deg=[(0, 1)] * 6)
    a = model.arm("right")
    assert model.within_limits(a, np.zeros(7))
    assert not model.within_limits(a, np.radians([0, 0, 0, 120, 0, 0, 0]))
