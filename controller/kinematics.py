"""EXO-UL7 kinematics: product-of-exponentials forward map, sensor Jacobians, swivel geometry
and closed-form inverse (dissertation sections 1.4, 2.1, 2.2, 4.1.2, appendices C-F).

Conventions (docs/kinematics.md): world frame at the shoulder, x right, y forward, z up. Link k's
frame sits on joint k's axis point (shoulder for 1-3, elbow for 4, wrist for 5-7) and is parallel
to the world frame at q = 0. Jacobians are 6 x n, rows [linear; angular], of the frame origin,
expressed in the world frame (Pinocchio's LOCAL_WORLD_ALIGNED).

Corrections to the printed equations:
- Eq. 1.8 prints cos(alpha) = (U^2 - L^2 - |Pw-Ps|^2) / (-2 L^2 |Pw-Ps|); the law of cosines in
  the triangle shoulder-elbow-wrist gives cos(alpha) = (U^2 + d^2 - L^2) / (2 U d), d = |Pw-Ps|.
- Eq. 2.10-2.27 (and F.2-F.14) specialise the two subproblems with signs that differ between
  arms and printings (E.8 even carries sin(theta_4) in T_7). The code solves the general
  subproblems of appendices C and D instead and picks the natural-arm branch as the one that
  is continuous with q = 0 (theta_2 within 90 deg of acos(w1.w3) - 90 deg, theta_6 within
  (-90, 90) deg, theta_4 in [0, pi]: the "top sign" / "bottom sign" of chapter 2), computed from
  the arm's data so right and left share the code.
- Theta_7 uses the point w6 + P_w0 (unit lever arm, perpendicular to axis 7) instead of P_s.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin

from controller import ik, validate
from controller import vec3 as v3
from controller.errors import InputError, SingularConfiguration, UnreachablePose
from controller.model import FRAME_NAMES, N_JOINTS, Arm

# Below this elbow-circle radius (metres) the swivel angle is undefined (elbow straight). The
# radius grows as the square root of the reach deficit U + L - d, so rounding alone leaves a few
# nanometres at a straight elbow; 1e-7 m is an elbow flexed about 4e-5 deg.
SWIVEL_MIN_RADIUS_M = 1e-7
# Reach tolerance (metres) absorbed as rounding before a pose is declared out of reach.
REACH_TOL_M = 1e-9


def _skew(w) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of (..., 3) arrays (np.cross is slow on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


@dataclass(frozen=True, eq=False)
class _Consts:
    """Per-arm constants derived once from the model (numpy for FK, tuples for the IK)."""

    skew: np.ndarray  # (7, 3, 3) hat(w_k)
    skew2: np.ndarray  # (7, 3, 3) hat(w_k)^2
    points: np.ndarray  # (7, 3)
    points_col: np.ndarray  # (7, 3, 1)
    axes_col: np.ndarray  # (7, 3, 1)
    link0: np.ndarray  # (7, 4, 4) Trans(p_k): link k's frame at q = 0
    frame_names: tuple
    frame_parent: dict
    frame_parent_idx: np.ndarray  # 0-based link of each frame, in frame_names order
    frame_pose0: np.ndarray  # (n_frames, 4, 4)
    # tuples for the IK
    w: tuple
    shoulder: tuple
    elbow0: tuple
    wrist0: tuple
    tool0_inv: tuple  # (R, t) of g_st^-1
    branch12: float  # sign of the sqrt term of subproblem 2 for (theta1, theta2)
    branch56: float
    p7: tuple  # point on axis 7, not on axes 5, 6 (eq. 2.19)
    p_th7: tuple  # point off axis 7 used for theta 7


@lru_cache(maxsize=16)
def _consts(a: Arm) -> _Consts:
    skew = np.array([_skew(w) for w in a.axes])
    w = tuple(tuple(float(x) for x in row) for row in a.axes)
    shoulder, elbow0, wrist0 = (tuple(float(x) for x in p) for p in (a.shoulder_m, a.elbow0_m, a.wrist0_m))
    p7 = v3.add(wrist0, w[6])
    # Natural branches: the sign of the subproblem-2 intermediate point at q = 0.
    branch12 = math.copysign(1.0, v3.dot(v3.cross(w[0], w[1]), v3.sub(elbow0, shoulder)))
    branch56 = math.copysign(1.0, v3.dot(v3.cross(w[4], w[5]), v3.sub(p7, wrist0)))
    link0 = np.tile(np.eye(4), (N_JOINTS, 1, 1))
    link0[:, :3, 3] = a.axis_points_m
    names = tuple(a.frames0)
    tool_inv = _inv(a.tool0)
    return _Consts(
        skew=skew,
        skew2=skew @ skew,
        points=np.array(a.axis_points_m),
        points_col=np.array(a.axis_points_m)[:, :, None],
        axes_col=np.array(a.axes)[:, :, None],
        link0=link0,
        frame_names=names,
        frame_parent={k: v[0] for k, v in a.frames0.items()},
        frame_parent_idx=np.array([a.frames0[k][0] - 1 for k in names]),
        frame_pose0=np.array([a.frames0[k][1] for k in names]),
        w=w,
        shoulder=shoulder,
        elbow0=elbow0,
        wrist0=wrist0,
        tool0_inv=(tuple(map(tuple, tool_inv[:3, :3])), tuple(tool_inv[:3, 3])),
        branch12=branch12,
        branch56=branch56,
        p7=p7,
        p_th7=v3.add(wrist0, w[5]),
    )


def _inv(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def _check_arm(a) -> Arm:
    if not isinstance(a, Arm):
        raise InputError("arm", f"is a {type(a).__name__}", "an Arm from controller.model.arm('right' | 'left')")
    return a


def joint_transforms(a: Arm, q: np.ndarray) -> np.ndarray:
    """Eq. 2.1-2.3: T_k = [R_k, (I - R_k) p_k; 0 1] for every joint, (7, 4, 4)."""
    c = _consts(a)
    rot = np.eye(3) + np.sin(q)[:, None, None] * c.skew + (1.0 - np.cos(q))[:, None, None] * c.skew2
    t = np.empty((N_JOINTS, 4, 4))
    t[:, :3, :3] = rot
    t[:, :3, 3:] = c.points_col - rot @ c.points_col
    t[:, 3] = (0.0, 0.0, 0.0, 1.0)
    return t


@dataclass(frozen=True, eq=False)
class Forward:
    """Result of ``forward``: poses in the world frame (metres, radians).

    links: (7, 4, 4) pose of each link frame. axes, axis_points_m: (7, 3) the current joint axes
    and a point on each. frames: name -> 4x4 pose of the sensors, handle and tool.
    """

    q: np.ndarray
    links: np.ndarray
    axes: np.ndarray
    axis_points_m: np.ndarray
    frames: dict
    elbow: np.ndarray
    wrist: np.ndarray
    tool: np.ndarray
    frame_parent: dict

    def jacobian(self, frame: str) -> np.ndarray:
        """Geometric Jacobian (6 x n) of ``frame``'s origin, n = its parent link (eq. 4.25-4.29)."""
        validate.choice(frame, "frame", FRAME_NAMES)
        n = self.frame_parent[frame]
        origin = self.frames[frame][:3, 3]
        jac = np.empty((6, n))
        jac[:3] = _cross(self.axes[:n], origin - self.axis_points_m[:n]).T
        jac[3:] = self.axes[:n].T
        return jac


def forward_poe(a: Arm, q) -> Forward:
    """Product of exponentials, eq. 2.4: G_k = T_1 ... T_k; link k's pose is G_k g_k(0).

    The dissertation's map, in numpy: the reference ``forward`` is checked against (tests)."""
    a = _check_arm(a)
    q = validate.vector(q, "q", N_JOINTS)
    c = _consts(a)
    t = joint_transforms(a, q)
    g = np.empty((N_JOINTS, 4, 4))
    g[0] = t[0]
    for k in range(1, N_JOINTS):
        np.matmul(g[k - 1], t[k], out=g[k])
    # link k's pose is G_k g_k(0); g_k(0) is a translation, so links and G share rotations
    return _result(c, q, g @ c.link0, g[c.frame_parent_idx] @ c.frame_pose0)


def _result(c: _Consts, q: np.ndarray, links: np.ndarray, frame_poses) -> Forward:
    """``Forward`` from the link poses and the named frames' poses (in ``c.frame_names`` order).
    Joint k's current axis is R_{1..k} w_k: T_k leaves its own axis fixed, and link k's frame is
    world-parallel at q = 0, so its rotation is R_{1..k}."""
    axes = (links[:, :3, :3] @ c.axes_col)[:, :, 0]
    frames = dict(zip(c.frame_names, frame_poses))
    return Forward(q=q, links=links, axes=axes, axis_points_m=links[:, :3, 3], frames=frames,
                   elbow=links[3, :3, 3], wrist=links[4, :3, 3], tool=frames["tool"], frame_parent=c.frame_parent)


@lru_cache(maxsize=16)
def _pinocchio(a: Arm):
    """Pinocchio's model of ``a`` (from its exported URDF) and the ids of its named frames."""
    from controller.gravity import pinocchio_model  # gravity builds the same model

    m = pinocchio_model(a)
    link_ids = [m.getFrameId(f"link{k}") for k in range(1, N_JOINTS + 1)]
    return m, link_ids + [m.getFrameId(name) for name in _consts(a).frame_names]


_pin_data = threading.local()  # a pin.Data per thread and arm: Data is scratch space


def forward_pinocchio(a: Arm, q) -> Forward:
    """Eq. 2.4 evaluated by Pinocchio on the exported URDF: the oracle of ``forward`` (tests)."""
    a = _check_arm(a)
    q = validate.vector(q, "q", N_JOINTS)
    c = _consts(a)
    m, frame_ids = _pinocchio(a)
    datas = _pin_data.__dict__.setdefault("by_arm", {})
    d = datas.get(a)
    if d is None:
        d = datas[a] = m.createData()
    pin.forwardKinematics(m, d, q)
    # frame by frame: indexing d.oMi from Python costs more than computing a frame's placement
    poses = [pin.updateFramePlacement(m, d, i).homogeneous for i in frame_ids]
    return _result(c, q, np.array(poses[:N_JOINTS]), poses[N_JOINTS:])


def forward(a: Arm, q) -> Forward:
    """Eq. 2.4 by the compiled kernel of ``controller.frames`` (the same poses as Pinocchio's and
    ``forward_poe``'s to 1e-15 m, tests/controller/test_frames.py): fresh arrays per call, for
    callers off the loop (the loop keeps a ``FrameSet``)."""
    from controller.frames import FrameSet

    a = _check_arm(a)
    q = validate.vector(q, "q", N_JOINTS)
    c = _consts(a)
    sets = _pin_data.__dict__.setdefault("frame_sets", {})
    fs = sets.get(a)
    if fs is None:
        fs = sets[a] = FrameSet(a)
    fs.update(q)
    return _result(c, q.copy(), fs.links.copy(), list(fs.frames.copy()))


def jacobian(a: Arm, q, frame: str) -> np.ndarray:
    """Jacobian of a sensor, handle or tool frame: 6x3 upper, 6x5 forearm, 6x7 handle/tip/tool."""
    return forward(a, q).jacobian(frame)


# ---------------------------------------------------------------- swivel geometry (sec. 1.4)


@dataclass(frozen=True)
class ElbowCircle:
    """The circle the elbow may take for a wrist position (eq. 1.1-1.9); vectors are 3-tuples."""

    center_m: tuple
    radius_m: float
    n: tuple  # unit shoulder -> wrist
    u: tuple  # reference direction: joint 1's axis projected on the circle's plane
    v: tuple
    alpha_rad: float  # angle at the shoulder between upper arm and shoulder-wrist line

    def elbow(self, swivel_rad: float) -> tuple:
        """Eq. 1.9: P_e(phi) = R (cos(phi) u + sin(phi) v) + P_c."""
        rc, rs = self.radius_m * math.cos(swivel_rad), self.radius_m * math.sin(swivel_rad)
        c, u, v = self.center_m, self.u, self.v
        return (c[0] + rc * u[0] + rs * v[0], c[1] + rc * u[1] + rs * v[1], c[2] + rc * u[2] + rs * v[2])


def elbow_circle(a: Arm, wrist_m) -> ElbowCircle:
    """Eq. 1.1-1.8 with the cosine law of 1.8 corrected: cos(alpha) = (U^2 + d^2 - L^2) / (2 U d).

    Raises ``UnreachablePose`` when the wrist is farther than U + L or nearer than |U - L|, and
    ``SingularConfiguration`` when the shoulder-wrist line is parallel to joint 1's axis (the
    reference vector of eq. 1.2 is then undefined, section 1.4).
    """
    return _circle(_consts(_check_arm(a)), a, tuple(validate.vector(wrist_m, "wrist_m", 3)))


def _circle(c: _Consts, a: Arm, wrist: tuple) -> ElbowCircle:
    upper, lower = a.upper_length_m, a.lower_length_m
    r = v3.sub(wrist, c.shoulder)
    d = v3.norm(r)
    _check_reach(d, upper, lower)
    n = v3.scale(1.0 / d, r)
    u = v3.reject(c.w[0], n)
    un = v3.norm(u)
    if un < 1e-9:
        raise SingularConfiguration(
            "the shoulder-wrist line is parallel to joint 1's axis: the swivel reference (eq. 1.2) is undefined",
            "swivel")
    u = v3.scale(1.0 / un, u)
    cos_a = min(1.0, max(-1.0, (upper * upper + d * d - lower * lower) / (2.0 * upper * d)))
    sin_a = math.sqrt(1.0 - cos_a * cos_a)
    return ElbowCircle(center_m=v3.add(c.shoulder, v3.scale(upper * cos_a, n)), radius_m=upper * sin_a,
                       n=n, u=u, v=v3.cross(n, u), alpha_rad=math.acos(cos_a))


def _check_reach(d: float, upper: float, lower: float) -> None:
    lo, hi = abs(upper - lower), upper + lower
    if d > hi + REACH_TOL_M or d < lo - REACH_TOL_M:
        raise UnreachablePose(
            f"tool_pose: its wrist point is {d:.4f} m from the shoulder; allowed: {lo:.4f} .. {hi:.4f} m",
            d - hi if d > hi else lo - d)


def swivel_from_points(a: Arm, elbow_m, wrist_m) -> float:
    """Eq. 1.10: phi = atan2(n . (u x p_e), u . p_e), p_e the elbow projected on the circle's plane."""
    c = _consts(_check_arm(a))
    circle = _circle(c, a, tuple(float(x) for x in wrist_m))
    pe = v3.reject(v3.sub(tuple(float(x) for x in elbow_m), c.shoulder), circle.n)
    if circle.radius_m < SWIVEL_MIN_RADIUS_M or v3.norm(pe) < SWIVEL_MIN_RADIUS_M:
        raise SingularConfiguration(
            "the elbow is straight: the elbow circle has zero radius and the swivel angle is undefined "
            "(flex the elbow, or use the caller's fallback)", "swivel")
    return math.atan2(v3.dot(circle.n, v3.cross(circle.u, pe)), v3.dot(circle.u, pe))


def swivel_angle(a: Arm, q) -> float:
    """The swivel angle (radians) of configuration ``q`` (eq. 1.10), reference along joint 1's axis.

    Raises ``SingularConfiguration`` when the elbow is straight (section 1.3's joint 3-5
    singularity, where the elbow circle has zero radius).
    """
    fk = forward(a, q)
    return swivel_from_points(a, fk.elbow, fk.wrist)


# ---------------------------------------------------------------- inverse kinematics (sec. 2.2)


def subproblem_one(w, point_r, p0, pd) -> float:
    """Appendix C, eq. C.2-C.4: the angle about unit axis ``w`` through ``point_r`` taking p0 to pd.

    Returns 0 when p0 lies on the axis (every angle is a solution). (``controller.ik``'s.)"""
    return ik.subproblem_one(*(tuple(float(x) for x in v) for v in (w, point_r, p0, pd)))


def subproblem_two(wi, wj, point_r, p0, pd, branch: float) -> tuple[float, float]:
    """Appendix D, eq. D.2-D.7: (theta_i, theta_j) with T_i(theta_i) T_j(theta_j) p0 = pd.

    ``branch`` (+1 or -1) is the sign of the square root in eq. D.2. A slightly negative gamma
    (rounding at tangency) is taken as zero. (``controller.ik``'s, raising on no intersection.)
    """
    ti, tj, short = ik.subproblem_two(*(tuple(float(x) for x in v) for v in (wi, wj, point_r, p0, pd)), float(branch))
    if short > 0.0:
        raise UnreachablePose("no intersection of the two circles of subproblem two (appendix D)", short)
    return ti, tj


@lru_cache(maxsize=16)
def _ik(a: Arm) -> ik.IkConsts:
    return ik.IkConsts(a)


def inverse(a: Arm, tool_pose, swivel_rad: float) -> np.ndarray:
    """Closed-form IK: joint angles q (7,) that put the tool at ``tool_pose`` (4x4, world) with the
    elbow at swivel angle ``swivel_rad`` (section 2.2, appendix F, natural-arm branches), by the
    compiled ``controller.ik.inverse_kernel``.

    Raises ``UnreachablePose`` (with the distance out of reach) when the wrist target is outside
    the arm's shell, ``SingularConfiguration`` on the joint 1 swivel-reference singularity, and
    ``InputError`` for a malformed pose. At a straight elbow theta_3 = 0 by convention and
    theta_5 takes the whole rotation about the arm's axis (docs/kinematics.md).
    """
    a = _check_arm(a)
    pose = np.ascontiguousarray(validate.pose(tool_pose, "tool_pose"))
    phi = validate.scalar(swivel_rad, "swivel_rad", unit=" rad")
    out, result = np.empty(N_JOINTS), np.zeros(2)
    _ik(a).solve(pose, phi, out, result)
    status, metres = int(result[0]), float(result[1])
    if status == ik.OUT_OF_REACH:
        lo, hi = abs(a.upper_length_m - a.lower_length_m), a.upper_length_m + a.lower_length_m
        d = _wrist_distance(a, pose)
        raise UnreachablePose(f"tool_pose: its wrist point is {d:.4f} m from the shoulder; allowed: {lo:.4f} .. "
                              f"{hi:.4f} m", metres)
    if status == ik.SINGULAR_REFERENCE:
        raise SingularConfiguration(
            "the shoulder-wrist line is parallel to joint 1's axis: the swivel reference (eq. 1.2) is undefined",
            "swivel")
    if status == ik.NO_INTERSECTION:
        raise UnreachablePose("no intersection of the two circles of subproblem two (appendix D)", metres)
    return out


def _wrist_distance(a: Arm, pose: np.ndarray) -> float:
    g = pose @ _inv(a.tool0)
    return float(np.linalg.norm(g[:3, :3] @ a.wrist0_m + g[:3, 3] - a.shoulder_m))


def singularity_distance(a: Arm, q) -> tuple[float, float]:
    """Angles (radians) from the two singularities of section 1.3 at ``q``.

    First: between joint 1's axis and joint 3's axis (upper arm), folded to [0, pi/2].
    Second: the elbow angle |theta_4| (joints 3 and 5 align when the elbow is straight).
    """
    fk = forward(a, q)
    cos13 = abs(float(fk.axes[0] @ fk.axes[2]))
    return math.acos(min(1.0, cos13)), abs(float(fk.q[3]))
