"""Form fields that do not lie: numbers are typed as text and parsed here, so that a blank
field is refused (a number input silently kept its last value), "1e3" is 1000 (the browser's
number input turned it into 13), NaN and infinities are refused, and text over its limit is
refused with the limit instead of being cut. Pure functions, no viser."""

from __future__ import annotations

import math

from controller.errors import InputError


def allowed(lower: float, upper: float, unit: str = "") -> str:
    return f"{lower:g} .. {upper:g}{unit}"


def parse_number(text, field: str, lower: float, upper: float, unit: str = "") -> float:
    """``text`` as typed into ``field``: a finite number within [lower, upper] (the unit, e.g.
    " m" or " %", only for the message)."""
    s = "" if text is None else str(text).strip()
    if not s:
        raise InputError(field, "is blank", allowed(lower, upper, unit))
    try:
        x = float(s)
    except ValueError:
        raise InputError(field, f"is not a number ({s!r}; use a dot for decimals)", allowed(lower, upper, unit)) from None
    if not math.isfinite(x):
        raise InputError(field, f"is {s!r}, not a finite number", allowed(lower, upper, unit))
    if not lower <= x <= upper:
        raise InputError(field, f"is {x:g}{unit}", allowed(lower, upper, unit))
    return x


def parse_int(text, field: str, lower: int, upper: int) -> int:
    x = parse_number(text, field, lower, upper)
    if x != int(x):
        raise InputError(field, f"is {x:g}, not a whole number", allowed(lower, upper))
    return int(x)


def check_text(text, field: str, max_chars: int) -> str:
    s = "" if text is None else str(text)
    if len(s) > max_chars:
        raise InputError(field, f"is {len(s):,} characters long", f"at most {max_chars:,} characters")
    return s


def range_label(label: str, lo, hi, unit: str) -> str:
    """A field's label with its allowed range, as the page shows it: "Height [1 .. 2.3 m]"."""
    return f"{label} [{lo:g} .. {hi:g}{unit}]"


def show_number(x: float) -> str:
    """A value as the field shows it at first (no float noise: 0.30000000000000004 -> 0.3)."""
    return f"{x:.6g}"
