"""The EMG electrode check of section 6.1.1: the impedance between each electrode pair, rated
by table 6.1 (from the electrode maker's recommendations [44]); the experiments of chapter 6
redid the preparation until every pair was below 10 kOhm."""

from __future__ import annotations

import math

from controller.errors import InputError

# (upper bound in kOhm, rating)
TABLE_6_1 = ((5.0, "very good"), (10.0, "good"), (30.0, "acceptable for easy conditions"),
             (50.0, "less good, attention is needed"), (math.inf, "should be avoided"))
MAX_ENTRY_KOHM = 1000.0
REQUIRED_BELOW_KOHM = 10.0


def rate(impedance_kohm: float, field: str = "impedance_kohm") -> tuple[str, bool]:
    """Rating and whether the pair passes the chapter 6 criterion (< 10 kOhm)."""
    try:
        z = float(impedance_kohm)
    except (TypeError, ValueError):
        raise InputError(field, f"is {impedance_kohm!r}", f"a number 0 .. {MAX_ENTRY_KOHM:.0f} kOhm") from None
    if not math.isfinite(z) or not 0.0 <= z <= MAX_ENTRY_KOHM:
        raise InputError(field, f"is {z}", f"0 .. {MAX_ENTRY_KOHM:.0f} kOhm")
    label = next(lab for bound, lab in TABLE_6_1 if z <= bound)
    return label, z < REQUIRED_BELOW_KOHM
