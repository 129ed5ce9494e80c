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


def pose_rows(value, name: str, tol: float = 1e-6) -> tuple[tuple, tuple]:
    """Like ``pose`` but returns (rotation rows, translation) as tuples: the IK's fast path."""
    rows = value.tolist() if isinstance(value, np.ndarray) and value.shape == (4, 4) else None
    if rows is None:
        arr = pose(value, name, tol)
        rows = arr.tolist()
    r0, r1, r2, last = rows
    if not all(math.isfinite(x) for row in rows for x in row):
        raise InputError(name, "contains NaN or infinity", "a finite (4, 4) matrix")
    rot = (tuple(r0[:3]), tuple(r1[:3]), tuple(r2[:3]))
    worst = 0.0
    for i in range(3):
        for j in range(i, 3):
            d = rot[0][i] * rot[0][j] + rot[1][i] * rot[1][j] + rot[2][i] * rot[2][j] - (i == j)
            worst = max(worst, abs(d))
    det = (rot[0][0] * (rot[1][1] * rot[2][2] - rot[1][2] * rot[2][1])
           - rot[0][1] * (rot[1][0] * rot[2][2] - rot[1][2] * rot[2][0])
           + rot[0][2] * (rot[1][0] * rot[2][1] - rot[1][1] * rot[2][0]))
    if worst > tol or det < 0:
        raise InputError(name, f"rotation block is not a rotation (orthonormality error {worst:.1e})",
                         f"a proper rotation, R^T R = I within {tol:g}")
    if max(abs(last[0]), abs(last[1]), abs(last[2]), abs(last[3] - 1.0)) > tol:
        raise InputError(name, f"last row is {last}", "[0, 0, 0, 1]")
    return rot, (r0[3], r1[3], r2[3])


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
