"""The EXO-UL7 as frozen data, for both arms (dissertation tables 2.1, 2.2 and A.3).

Frames (section 1.3, chapter 2): the world frame of each arm has its origin at the shoulder, the
intersection of joints 1-3; x points to the user's right, y forward, z up. At q = 0 the arm hangs
at the side, palm towards the body, and every link frame is parallel to the world frame.

Corrections to the dissertation (details and checks in docs/kinematics.md):

- Table 2.2 prints omega_R2 = [0.5934, 0.8089, 0], which is neither a unit vector (norm 1.0032)
  nor orthogonal to omega_R1 (dot -0.0021), although eq. E.1 uses [w1, w2, w1 x w2] as a rotation
  matrix. The unit horizontal vector orthogonal to omega_R1 is [0.5934, 0.8049, 0]: the printed
  0.8089 is a typo of 0.8049. The code derives w2 exactly from w1.
- The left arm is the mirror image of the right about the sagittal plane (x -> -x). Table 2.2's
  left axes are exactly omega_L = -M omega_R with M = diag(-1, 1, 1), which makes equal joint
  angles give mirrored poses; the code derives the left arm this way rather than copying it.
- Joint limits are not in the dissertation: see ``JOINT_LIMITS_DEG`` below.
- Sensor, handle and tool offsets are not published: see ``FrameOffsets``; they are
  configuration (``arm(side, offsets)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from controller import validate

SIDES = ("right", "left")
N_JOINTS = 7
MIRROR = np.diag([-1.0, 1.0, 1.0])
GRAVITY_MPS2 = 9.81

# Table 2.1: joint intersection points at q = 0 (metres, world frame).
SHOULDER_M = (0.0, 0.0, 0.0)
ELBOW0_M = (0.0, 0.0, -0.3036)
WRIST0_M = (0.0, 0.0, -0.5806)

# Table 2.2, right arm, as printed except w2 (see module docstring).
_W1_PRINTED = (0.7071, -0.5213, -0.4777)
_AXES_3_TO_7_RIGHT = ((0, 0, 1), (1, 0, 0), (0, 0, 1), (0, 1, 0), (1, 0, 0))

# Table A.3: masses (kg) and centres of mass at q = 0 (m, world frame), right arm.
LINK_MASS_KG = (3.44, 1.64, 0.69, 1.25, 1.81, 0.18, 0.52)
LINK_COM0_RIGHT_M = (
    (0.3114, -0.0647, -0.1001),
    (0.0487, 0.0385, -0.1083),
    (0.0936, -0.0103, -0.1853),
    (0.0123, -0.0381, -0.3604),
    (-0.0221, -0.0526, -0.4528),
    (0.0368, -0.0415, -0.5890),
    (0.0251, 0.0555, -0.6662),
)

# Joint limits (degrees). The dissertation gives none. Joints 4-7 take the ranges of daily
# living of the UCLA Bionics Lab's test arm (jianwei-sun/gtfo, Core/Models/Mujoco/Samples/
# arms.xml, BSD-3): elbow 0..105, pronation(+)/supination -40..70, radial(+)/ulnar -30..30, and
# wrist extension/flexion -30..45 about -y there, which is q6 in [-45, 30] about EXO's +y.
# Joints 1-3 are combined axes: scripts/derive_limits.py maps gtfo's shoulder box (abduction
# 0..90 about -y, extended to -40 for the cross-body reaches of the dissertation's targets 5-6;
# flexion -10..90 about +x; internal rotation -15..70 about +z; in that chain) onto (q1, q2, q3)
# with the closed-form subproblems and adds a 5 degree margin; joint 3 is capped 5 degrees
# inside the +-180 wrap. Axis 1 stays >= 11 degrees from the upper arm over the whole (q1, q2)
# box, so the joint 1-3 singularity is outside the limits. Two limits are then widened so the
# dissertation's own protocols fit (the real device reached them): q2 to 85 and q6 to -55
# (wrist extension 55 deg), which chapter 4's target 6 (high, cross-body) needs with the peg
# pointing into a plate that faces the patient (scripts/derive_limits.py --protocols).
JOINT_LIMITS_DEG = (
    (-40.0, 140.0),
    (-50.0, 85.0),
    (-65.0, 175.0),
    (0.0, 105.0),
    (-40.0, 70.0),
    (-55.0, 30.0),
    (-30.0, 30.0),
)
# The rest posture: the arm down beside the body, the elbow 10 degrees flexed (inside joint 4's
# 0 stop). Where a session starts and where the device brings the arm back (server/app/rest.py).
REST_Q_RAD = np.radians([0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class CableConstants:
    """Table A.3 cable transmission constants. Index [i, j]: pulley on joint i, cable j.

    Cable j starts at motor j's capstan and ends at joint j's reduction pulley; it passes the
    intermediate pulleys of joints i < j of its coupled group (joints 1-4, 5, 6-7).
    """

    gear_ratio: tuple = (1, 1, 1, 1, 3.7, 5.8, 5.8)
    capstan_radius_mm: tuple = (10.8, 10.8, 10.8, 8.5, 7.4176, 4.7185, 4.7185)
    cable_radius_mm: tuple = (1, 1, 0.705, 1, 0.375, 0.375, 0.375)
    # pulley_radius_mm[cable j] = {joint i: radius}
    pulley_radius_mm: tuple = (
        {1: 35.5},
        {1: 37.481, 2: 35.5},
        {1: 38.494, 2: 38.494, 3: 107.893},
        {1: 37.989, 2: 37.989, 3: 107.388, 4: 28.575},
        {5: 63.5},
        {6: 23.4},
        {6: 23.4, 7: 23.4},
    )
    routing: tuple = (
        {1: +1},
        {1: -1, 2: +1},
        {1: -1, 2: -1, 3: -1},
        {1: +1, 2: +1, 3: +1, 4: -1},
        {5: +1},
        {6: +1},
        {6: +1, 7: -1},
    )
    reduction: tuple = (21.844 / 85, 21.844 / 83, 1.0, 21.844 / 94, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class FrameOffsets:
    """Where the force sensors, the handle and the tool sit, at q = 0, right arm (metres).

    The dissertation gives none of these. The values are plausible for EXO-UL7 (cuffs on the
    mid-distal part of each segment, section 1.3) and documented in docs/kinematics.md; a
    device TOML file overrides them. Each entry: (parent link 1-7, origin xyz in the world
    frame at q = 0). Every frame is parallel to the world frame at q = 0, as the upper-arm
    sensor frame of section 4.1.1 is ("x to the user's right, y forward, z up").
    """

    upper_sensor: tuple = (3, (0.060, 0.0, -0.200))
    forearm_sensor: tuple = (5, (0.050, 0.0, -0.470))
    handle_sensor: tuple = (7, (0.0, 0.0, -0.620))
    handle: tuple = (7, (0.0, 0.0, -0.660))
    tip_sensor: tuple = (7, (0.0, 0.0, -0.720))
    tool: tuple = (7, (0.0, 0.0, -0.760))

    def __post_init__(self):
        for f in fields(self):
            parent, xyz = getattr(self, f.name)
            if parent not in range(1, 8):
                raise validate.InputError(f"offsets.{f.name}.link", f"is {parent!r}", "a link number 1 .. 7")
            xyz = validate.vector(xyz, f"offsets.{f.name}.xyz_m", 3)
            if np.linalg.norm(xyz) > 1.2:
                raise validate.InputError(f"offsets.{f.name}.xyz_m", f"is {np.linalg.norm(xyz):.2f} m from the shoulder",
                                          "within 1.2 m of the shoulder")


SENSOR_NAMES = ("upper_sensor", "forearm_sensor", "handle_sensor", "tip_sensor")
FRAME_NAMES = tuple(f.name for f in fields(FrameOffsets))


def _readonly(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class Arm:
    """One EXO-UL7 arm. Arrays are read-only; index 0 is joint 1.

    axes: (7, 3) unit rotation axes at q = 0 (world frame).
    axis_points_m: (7, 3) a point on each axis (shoulder for 1-3, elbow for 4, wrist for 5-7).
    frames0: name -> (parent link 1-7, 4x4 pose in the world frame at q = 0).
    """

    side: str
    axes: np.ndarray
    axis_points_m: np.ndarray
    shoulder_m: np.ndarray
    elbow0_m: np.ndarray
    wrist0_m: np.ndarray
    upper_length_m: float
    lower_length_m: float
    link_mass_kg: np.ndarray
    link_com0_m: np.ndarray
    joint_limits_rad: np.ndarray
    cables: CableConstants
    offsets: FrameOffsets
    frames0: dict = field(repr=False)

    @property
    def tool0(self) -> np.ndarray:
        """g_st: the tool pose at q = 0 (eq. 2.4)."""
        return self.frames0["tool"][1]


def _right_axes() -> np.ndarray:
    w1 = np.array(_W1_PRINTED) / np.linalg.norm(_W1_PRINTED)
    w2 = np.array([-w1[1], w1[0], 0.0])  # unit horizontal vector orthogonal to w1 (see docstring)
    w2 /= np.linalg.norm(w2)
    return np.vstack([w1, w2, np.array(_AXES_3_TO_7_RIGHT, dtype=float)])


def arm(side: str, offsets: FrameOffsets | None = None, joint_limits_deg=None) -> Arm:
    """The frozen model of the ``"right"`` or ``"left"`` arm.

    ``offsets`` and ``joint_limits_deg`` override the defaults (a device's configuration).
    """
    validate.choice(side, "side", SIDES)
    offsets = offsets or FrameOffsets()
    limits = np.radians(np.array(joint_limits_deg if joint_limits_deg is not None else JOINT_LIMITS_DEG, dtype=float))
    if limits.shape != (7, 2) or not np.all(np.isfinite(limits)) or np.any(limits[:, 0] >= limits[:, 1]):
        raise validate.InputError("joint_limits_deg", f"is {np.degrees(limits).tolist()}",
                                  "7 pairs (lower, upper) with lower < upper, in degrees")
    axes = _right_axes()
    points = np.array([SHOULDER_M] * 3 + [ELBOW0_M] + [WRIST0_M] * 3, dtype=float)
    com = np.array(LINK_COM0_RIGHT_M, dtype=float)
    frames = {}
    for name in FRAME_NAMES:
        parent, xyz = getattr(offsets, name)
        pose = np.eye(4)
        pose[:3, 3] = xyz
        frames[name] = (parent, pose)
    if side == "left":
        # Mirror about the sagittal plane; w_L = -M w_R keeps equal angles -> mirrored poses.
        axes = -(axes @ MIRROR)
        points = points @ MIRROR
        com = com @ MIRROR
        for name, (parent, pose) in frames.items():
            pose[:3, 3] = MIRROR @ pose[:3, 3]
    for _, pose in frames.values():
        pose.flags.writeable = False
    elbow0, wrist0 = np.array(ELBOW0_M), np.array(WRIST0_M)
    return Arm(
        side=side,
        axes=_readonly(axes),
        axis_points_m=_readonly(points),
        shoulder_m=_readonly(SHOULDER_M),
        elbow0_m=_readonly(elbow0),
        wrist0_m=_readonly(wrist0),
        upper_length_m=float(np.linalg.norm(elbow0)),
        lower_length_m=float(np.linalg.norm(wrist0 - elbow0)),
        link_mass_kg=_readonly(LINK_MASS_KG),
        link_com0_m=_readonly(com),
        joint_limits_rad=_readonly(limits),
        cables=CableConstants(),
        offsets=offsets,
        frames0=frames,
    )


def offsets_from_mapping(mapping: dict) -> FrameOffsets:
    """Build ``FrameOffsets`` from a configuration mapping, e.g. a device TOML table::

        [frames.tool]
        link = 7
        xyz_m = [0.0, 0.0, -0.76]
    """
    known = set(FRAME_NAMES)
    changes = {}
    for name, entry in mapping.items():
        if name not in known:
            raise validate.InputError(f"frames.{name}", "is not a known frame", ", ".join(FRAME_NAMES))
        if not isinstance(entry, dict) or set(entry) - {"link", "xyz_m"}:
            raise validate.InputError(f"frames.{name}", f"is {entry!r}", "a table with keys link and xyz_m")
        default_link, default_xyz = getattr(FrameOffsets(), name)
        changes[name] = (entry.get("link", default_link), tuple(entry.get("xyz_m", default_xyz)))
    return replace(FrameOffsets(), **changes)


def within_limits(a: Arm, q, margin_rad: float = 0.0) -> bool:
    """True when every joint of ``q`` lies inside the limits shrunk by ``margin_rad``."""
    q = validate.vector(q, "q", N_JOINTS)
    lo, hi = a.joint_limits_rad[:, 0] + margin_rad, a.joint_limits_rad[:, 1] - margin_rad
    return bool(np.all(q >= lo) and np.all(q <= hi))


def random_configurations(a: Arm, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` joint vectors drawn uniformly inside the joint limits (for tests and benchmarks)."""
    lo, hi = a.joint_limits_rad[:, 0], a.joint_limits_rad[:, 1]
    return lo + (hi - lo) * rng.random((n, N_JOINTS))


__all__ = [
    "Arm", "CableConstants", "FrameOffsets", "SIDES", "SENSOR_NAMES", "FRAME_NAMES", "N_JOINTS",
    "GRAVITY_MPS2", "MIRROR", "arm", "offsets_from_mapping", "within_limits", "random_configurations",
    "JOINT_LIMITS_DEG",
]
