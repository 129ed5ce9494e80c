"""Argument checks shared by the math modules: shapes, finiteness, ranges.

Each check raises ``InputError`` naming the argument and what is allowed, so a bad value from a
UI field, a file or a sensor is refused at the boundary instead of spreading NaN.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from controller.errors import InputError


def vector(value, name: str, size: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of shape (size,)."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value  # what np.asarray would return; the loop's hot path
    else:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise InputError(name, f"is not numeric ({type(value).__name__})", f"{size} finite numbers") from None
    if arr.shape != (size,):
        raise InputError(name, f"has shape {arr.shape}", f"shape ({size},)")
    if not np.isfinite(arr).all():
        raise InputError(name, "contains NaN or infinity", f"{size} finite numbers")
    return arr


def matrix(value, name: str, shape: tuple[int, int]) -> np.ndarray:
    """Return ``value`` as a finite float matrix of the given shape."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(name, f"is not numeric ({type(value).__name__})", f"a finite {shape} matrix") from None
    if arr.shape != shape:
        raise InputError(name, f"has shape {arr.shape}", f"shape {shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(name, "contains NaN or infinity", f"a finite {shape} matrix")
    return arr


def pose(value, name: str, tol: float = 1e-6) -> np.ndarray:
    """Return ``value`` as a 4x4 homogeneous transform with an orthonormal, right-handed rotation."""
    arr = matrix(value, name, (4, 4))
    rot = arr[:3, :3]
    err = float(np.max(np.abs(rot.T @ rot - np.eye(3))))
    if err > tol or np.linalg.det(rot) < 0:
        raise InputError(name, f"rotation block is not a rotation (orthonormality error {err:.1e})",
                         f"a proper rotation, R^T R = I within {tol:g}")
    if np.max(np.abs(arr[3] - (0.0, 0.0, 0.0, 1.0))) > tol:
        raise InputError(name, f"last row is {arr[3].tolist()}", "[0, 0, 0, 1]")
    return arr


def scalar(value, name: str, lower: float = -math.inf, upper: float = math.inf, unit: str = "") -> float:
    """Return ``value`` as a finite float inside [lower, upper]."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(name, f"is not a number ({value!r})", _range(lower, upper, unit)) from None
    if not math.isfinite(x):
        raise InputError(name, f"is {x}", _range(lower, upper, unit))
    if x < lower or x > upper:
        raise InputError(name, f"is {x:g}{unit}", _range(lower, upper, unit))
    return x


def integer(value, name: str, lower: int, upper: int) -> int:
    """Return ``value`` as an int inside [lower, upper]; 2.5 or true is refused, not truncated."""
    if isinstance(value, bool):
        raise InputError(name, f"is {value!r}", f"a whole number {lower} .. {upper}")
    x = scalar(value, name, lower, upper)
    if x != int(x):
        raise InputError(name, f"is {x:g}, not a whole number", f"a whole number {lower} .. {upper}")
    return int(x)


def choice(value, name: str, allowed: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``allowed``."""
    if value not in allowed:
        raise InputError(name, f"is {value!r}", " or ".join(repr(a) for a in allowed))
    return value


def _range(lower: float, upper: float, unit: str) -> str:
    if math.isinf(lower) and math.isinf(upper):
        return "a finite number"
    if math.isinf(upper):
        return f">= {lower:g}{unit}"
    if math.isinf(lower):
        return f"<= {upper:g}{unit}"
    return f"{lower:g} .. {upper:g}{unit}"


def toml_file(name_or_path, field: str, folder, kind: str) -> tuple[dict, str]:
    """A TOML document shipped in ``folder`` by name (no suffix) or any file by path, and the
    path it came from; errors name ``field`` and what is allowed (the shipped names)."""
    path = Path(name_or_path)
    if not path.suffix:
        path = Path(folder) / f"{name_or_path}.toml"
    if not path.is_file():
        shipped = ", ".join(sorted(p.stem for p in Path(folder).glob("*.toml")))
        raise InputError(field, f"{str(name_or_path)!r} is not a file or a shipped {kind}",
                         f"{shipped} or a path to a .toml file")
    with open(path, "rb") as f:
        try:
            return tomllib.load(f), str(path)
        except tomllib.TOMLDecodeError as e:
            raise InputError(field, f"{path} is not valid TOML ({e})", "a TOML file") from None
