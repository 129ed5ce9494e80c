"""Motion-capture files in, joint centres out: BVH (CMU's skeleton) and C3D (markers, by
``ezc3d``), each as a ``Motion`` of named (N, 3) positions in metres in one trunk-fixed frame, the
form ``controller.swivel`` takes (docs/swivel.md).

The trunk frame moves with the subject (walking, turning, bending), so that a mouth point fixed in
it is the dissertation's P_m(t) = P_ch(t) + P_o (eq. 5.29) with the trunk's rotation as well:
- BVH: the frame of the joint named by ``trunk`` (CMU: ``Spine1``), its y axis up;
- C3D: the thorax frame of the ISB recommendation (Wu et al. 2005) from the sternum and spine
  markers: origin at the incisura jugularis (STER), y up from the xiphoid/T10 midpoint to the
  STER/T1 midpoint, z to the subject's right, x forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from controller.errors import InputError

CMU_UNIT_M = 0.0254 / 0.45  # the CMU database's length unit: 1/0.45 inch (its ASF "length 0.45")
MM_PER_M = 1000.0
_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


@dataclass(frozen=True)
class Motion:
    """Positions (N, 3) m by name in the trunk frame, at ``rate_hz``; ``up`` (3,) the frame's up
    axis; NaN rows where a marker was not seen. ``source`` says where they came from."""

    rate_hz: float
    points: dict = field(repr=False)
    up: np.ndarray
    source: str

    @property
    def frames(self) -> int:
        return len(next(iter(self.points.values())))


# ------------------------------------------------------------------------------------------- BVH

@dataclass
class _Joint:
    name: str
    parent: int
    offset: np.ndarray
    channels: list


def _parse_bvh(text: str, path: str) -> tuple[list[_Joint], float, np.ndarray]:
    tokens = text.split()
    if not tokens or tokens[0] != "HIERARCHY":
        raise InputError(path, "does not start with HIERARCHY", "a BVH file")
    joints: list[_Joint] = []
    stack: list[int] = []
    i, pending = 1, None
    try:
        while tokens[i] != "MOTION":
            t = tokens[i]
            if t in ("ROOT", "JOINT"):
                pending = _Joint(tokens[i + 1], stack[-1] if stack else -1, np.zeros(3), [])
                i += 2
            elif t == "End":  # End Site: a leaf with an offset and no channels
                pending = _Joint("", stack[-1], np.zeros(3), [])
                i += 2
            elif t == "{":
                joints.append(pending)
                stack.append(len(joints) - 1)
                i += 1
            elif t == "}":
                stack.pop()
                i += 1
            elif t == "OFFSET":
                joints[stack[-1]].offset = np.array([float(x) for x in tokens[i + 1:i + 4]])
                i += 4
            elif t == "CHANNELS":
                k = int(tokens[i + 1])
                joints[stack[-1]].channels = tokens[i + 2:i + 2 + k]
                i += 2 + k
            else:
                raise InputError(path, f"has an unexpected word {t!r} in its hierarchy", "a BVH file")
        if tokens[i + 1] != "Frames:" or tokens[i + 3:i + 5] != ["Frame", "Time:"]:
            raise InputError(path, "has no 'Frames:' and 'Frame Time:' after MOTION", "a BVH file")
        n, dt = int(tokens[i + 2]), float(tokens[i + 5])
        values = np.array(tokens[i + 6:], dtype=float)
    except (IndexError, ValueError) as exc:
        raise InputError(path, f"is not a complete BVH file ({exc})", "a BVH file") from None
    width = sum(len(j.channels) for j in joints)
    if n < 1 or not dt > 0 or values.size != n * width:
        raise InputError(path, f"has {values.size} motion values for {n} frames of {width} channels",
                         f"{n * width} values and a positive frame time")
    return joints, dt, values.reshape(n, width)


def read_bvh(path, unit_m: float = 1.0, trunk: str = "Spine1", names: tuple | None = None) -> Motion:
    """The joints' positions (their BVH origins) of a BVH file, in metres (``unit_m`` metres per
    file unit: ``CMU_UNIT_M`` for the CMU database), in the frame of joint ``trunk``, its y axis up
    (BVH's convention). ``names`` keeps only those joints."""
    p = Path(path)
    joints, dt, values = _parse_bvh(p.read_text(errors="replace"), str(p))
    known = [j.name for j in joints if j.name]
    if trunk not in known:
        raise InputError("trunk", f"is {trunk!r}, not a joint of {p.name}", ", ".join(known))
    for name in names or ():
        if name not in known:
            raise InputError("names", f"has {name!r}, not a joint of {p.name}", ", ".join(known))
    n = values.shape[0]
    rot = [None] * len(joints)
    pos = [None] * len(joints)
    col = 0
    for k, j in enumerate(joints):
        local_t = np.broadcast_to(j.offset, (n, 3)).copy()
        angles, axes = [], ""
        for c in j.channels:
            if c.endswith("position"):
                local_t[:, "XYZ".index(c[0])] += values[:, col]
            elif c.endswith("rotation"):
                angles.append(values[:, col])
                axes += c[0]
            else:
                raise InputError(str(p), f"has channel {c!r}", "Xposition .. Zrotation")
            col += 1
        local_r = Rotation.from_euler(axes, np.stack(angles, axis=1), degrees=True) if axes else Rotation.identity(n)
        if j.parent < 0:
            rot[k], pos[k] = local_r, local_t
        else:
            rot[k] = rot[j.parent] * local_r
            pos[k] = pos[j.parent] + rot[j.parent].apply(local_t)
    ti = known.index(trunk)
    t_index = [k for k, j in enumerate(joints) if j.name][ti]
    to_trunk = rot[t_index].inv()
    keep = names or tuple(known)
    points = {}
    for k, j in enumerate(joints):
        if j.name in keep:
            points[j.name] = to_trunk.apply(pos[k] - pos[t_index]) * unit_m
    return Motion(rate_hz=1.0 / dt, points=points, up=np.array([0.0, 1.0, 0.0]), source=f"{p.name} (BVH)")


# ------------------------------------------------------------------------------------------- C3D

def _unit(v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def thorax_frame(ster, xiph, t1, t10) -> tuple[np.ndarray, np.ndarray]:
    """ISB thorax frame (Wu et al. 2005, C7 -> T1 and T8 -> T10 for the markers there are):
    rotation (N, 3, 3) with columns x forward, y up, z right, and the origin (N, 3) at STER."""
    y = _unit((ster + t1) / 2 - (xiph + t10) / 2)
    mid = (xiph + t10) / 2
    z = _unit(np.cross(ster - mid, t1 - mid))  # normal of the IJ, C7, mid plane, to the right
    x = np.cross(y, z)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1), ster


def _open_c3d(path):
    import ezc3d

    p = Path(path)
    if not p.is_file():
        raise InputError(str(p), "does not exist", "a C3D file")
    try:
        return p, ezc3d.c3d(str(p))
    except (RuntimeError, ValueError, IndexError, OSError) as exc:  # ezc3d's, on a foreign or cut file
        raise InputError(str(p), f"is not a readable C3D file ({str(exc).strip() or type(exc).__name__})",
                         "a C3D file") from None


_ANALOG_UNITS_V = {"v": 1.0, "mv": 1e-3, "uv": 1e-6}


def read_c3d_analogs(path, names=None) -> tuple[float, list[str], np.ndarray]:
    """The analog channels of a C3D file: (rate in Hz, names, volts as (samples, channels)). A
    channel's name is its label; ``names`` picks channels by label or by the part after the last
    ``.`` (``Biceps`` for ``Biceps.EMG4``)."""
    p, c = _open_c3d(path)
    a = c["parameters"].get("ANALOG", {})
    labels = [str(s).strip() for s in a.get("LABELS", {}).get("value", [])]
    if not labels:
        raise InputError(str(p), "has no analog channels", "a C3D file with analog data (EMG)")
    rate = float(a["RATE"]["value"][0])
    if not math.isfinite(rate) or rate <= 0:
        raise InputError(str(p), f"has an analog rate of {rate}", "a positive rate in Hz")
    units = [str(u).strip().lower() for u in a.get("UNITS", {}).get("value", ["V"] * len(labels))]
    data = np.asarray(c["data"]["analogs"][0], dtype=float)  # (channels, samples)
    if names is None:
        picked = list(range(len(labels)))
    else:
        short = {label.split(".")[0]: k for k, label in enumerate(labels)}
        picked = []
        for n in names:
            k = labels.index(n) if n in labels else short.get(n)
            if k is None:
                raise InputError("names", f"names {n!r}, not a channel of {p.name}", ", ".join(labels))
            picked.append(k)
    for k in picked:
        if units[k] not in _ANALOG_UNITS_V:
            raise InputError(str(p), f"gives channel {labels[k]} in {units[k]!r}", ", ".join(_ANALOG_UNITS_V))
    volts = np.column_stack([data[k] * _ANALOG_UNITS_V[units[k]] for k in picked])
    return rate, [labels[k] for k in picked], volts


def read_c3d(path, trunk_markers=("STER", "XIPH", "T1", "T10")) -> Motion:
    """The markers of a C3D file (by ``ezc3d``) in metres, in the ISB thorax frame of the four
    ``trunk_markers`` (sternum, xiphoid, T1, T10: module docstring); NaN where a marker was not
    seen. A marker's name is its label, without a ``Subject:`` prefix where that is unambiguous."""
    p, c = _open_c3d(path)
    labels = [str(s).strip() for s in c["parameters"]["POINT"]["LABELS"]["value"]]
    short = [label.split(":")[-1] for label in labels]  # Vicon's "Subject:MARKER", where unambiguous
    if len(set(short)) == len(short):
        labels = short
    rate = float(c["parameters"]["POINT"]["RATE"]["value"][0])
    units = str(c["parameters"]["POINT"].get("UNITS", {}).get("value", ["mm"])[0]).strip().lower()
    if units not in _UNITS_M:
        raise InputError(str(p), f"gives its points in {units!r}", ", ".join(_UNITS_M))
    xyz = np.asarray(c["data"]["points"][:3], dtype=float).transpose(2, 1, 0) * _UNITS_M[units]  # (N, markers, 3)
    res = np.asarray(c["data"].get("meta_points", {}).get("residuals", np.zeros(0)), dtype=float)
    if res.size == xyz.shape[0] * xyz.shape[1]:
        xyz[res.reshape(len(labels), -1).T < 0] = np.nan  # C3D marks an unseen marker by a negative residual
    xyz[np.all(xyz == 0.0, axis=2)] = np.nan  # and some writers by zeros
    missing = [m for m in trunk_markers if m not in labels]
    if missing:
        raise InputError("trunk_markers", f"names {missing}, not markers of {p.name}", ", ".join(labels))
    ster, xiph, t1, t10 = (xyz[:, labels.index(m)] for m in trunk_markers)
    r, origin = thorax_frame(ster, xiph, t1, t10)
    points = {name: np.einsum("nji,nj->ni", r, xyz[:, k] - origin) for k, name in enumerate(labels)}
    if not math.isfinite(rate) or rate <= 0:
        raise InputError(str(p), f"has a point rate of {rate}", "a positive rate in Hz")
    return Motion(rate_hz=rate, points=points, up=np.array([0.0, 1.0, 0.0]), source=f"{p.name} (C3D)")


def midpoint(motion: Motion, a: str, b: str) -> np.ndarray:
    """The midpoint of two markers (a joint centre between two landmarks), NaN where either is."""
    for name in (a, b):
        if name not in motion.points:
            raise InputError("marker", f"{name!r} is not in {motion.source}", ", ".join(motion.points))
    return (motion.points[a] + motion.points[b]) / 2

