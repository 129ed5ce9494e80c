"""The minimum-jerk profile (Flash and Hogan): the motion a person plans between two postures,
and the one the pose mode moves the device by. ``s`` is the fraction of the move's time."""

from __future__ import annotations

PEAK_SPEED = 1.875  # the profile's peak speed, in units of the mean speed (at s = 1/2)


def minimum_jerk(s: float) -> tuple[float, float, float]:
    """Position, velocity and acceleration of the unit minimum-jerk profile at s in [0, 1]
    (d/ds and d2/ds2: divide by the duration and its square for time)."""
    s = min(1.0, max(0.0, s))
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4, 60 * s - 180 * s**2 + 120 * s**3)


def duration_s(span: float, peak_speed: float) -> float:
    """The shortest minimum-jerk duration that covers ``span`` with a peak speed of ``peak_speed``."""
    return PEAK_SPEED * span / peak_speed
