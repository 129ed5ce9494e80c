"""The minimum-jerk profile (controller/profile.py) by what it means: from rest to rest over the
unit fraction, its velocity and acceleration the derivatives of its position (finite
differences), its peak speed PEAK_SPEED at the middle, so that ``duration_s`` keeps a move's
peak at the speed asked."""

import numpy as np
import pytest

from controller.profile import PEAK_SPEED, duration_s, minimum_jerk


def test_the_profile_goes_from_rest_to_rest_and_its_derivatives_are_its_own():
    assert minimum_jerk(0.0) == (0.0, 0.0, 0.0)
    assert minimum_jerk(1.0) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    assert minimum_jerk(-0.5) == minimum_jerk(0.0) and minimum_jerk(2.0) == minimum_jerk(1.0)  # held at its ends
    h = 1e-6
    for s in np.linspace(0.05, 0.95, 19):
        x, v, a = minimum_jerk(s)
        assert v == pytest.approx((minimum_jerk(s + h)[0] - minimum_jerk(s - h)[0]) / (2 * h), rel=1e-6)
        assert a == pytest.approx((minimum_jerk(s + h)[1] - minimum_jerk(s - h)[1]) / (2 * h), rel=1e-5, abs=1e-6)


def test_the_duration_keeps_the_peak_speed_at_the_speed_asked():
    speeds = [minimum_jerk(s)[1] for s in np.linspace(0.0, 1.0, 10001)]
    assert max(speeds) == pytest.approx(PEAK_SPEED, rel=1e-8) and minimum_jerk(0.5)[1] == pytest.approx(PEAK_SPEED)
    span, peak = 0.8, 0.3
    t = duration_s(span, peak)
    assert span * max(speeds) / t == pytest.approx(peak, rel=1e-8)
