"""Muscle paths of the seven chapter-6 muscles (section 6.1.2): length and moment arms (eq. 6.1).

Geometry: the DAS4 OpenSim model (MIT licence), extracted by scripts/das4_geometry.py into
``das4_paths.json``: each muscle is a group of DAS4 elements (docs/emg.md), each element a chain of
fixed path points on the thorax, clavicle, scapula, humerus, ulna or radius, wrapped over spheres
and cylinders (the obstacle-set idea of section 6.1.2: a path is straight until an obstacle is in
the way, then it follows the obstacle's geodesic).

Wrapping, as OpenSim decides it, computed exactly:
- sphere: wraps when the straight segment crosses the sphere; the path is the shortest one, in the
  plane through both points and the centre (two tangent lines and a great-circle arc);
- cylinder (axis z of its frame): wraps when the straight segment crosses it; with a quadrant
  ("x", "-y", ...) the path must pass on that side, so it also wraps when the segment would pass
  on the other side (OpenSim's rules for constrained cylinders). The path is the geodesic: its
  projection on the cross-section is tangent line, arc, tangent line, and unrolled it is one
  straight line, so the length is sqrt(L_xy^2 + dz^2). (OpenSim approximates this helix
  iteratively; tests compare the two.)
Several wrap objects on one element are applied in the model's order, each to the first segment of
the path that it crosses.

Frames. Everything is computed in DAS4's thorax frame (x right, y up, z backward). The shoulder
girdle (clavicle, scapula) stays at DAS4's default posture: the device has no scapular joints
(scapulohumeral rhythm ignored; docs/emg.md says what that costs). The device's joints 1-3 turn
the humerus about the glenohumeral centre: at q = 0 it hangs with its long axis straight down and
its elbow axis as close to the device's x as the carrying angle lets it, and
``R_humerus(q) = A^T R_device(q) A R_humerus(0)`` with A the thorax-to-device rotation. Joint 4 is
DAS4's elbow flexion EL_x; joint 5 (pronation +) turns DAS4's PS_y about its mid-range. The left
arm mirrors the right, so lengths are the same functions of q on both sides.

Moment arms (eq. 6.1, r_j = -dL/dq_j) by central differences (step 1e-5 rad): the wrapped length
is continuously differentiable, so the error is O(h^2), below 1e-8 m.

The computation is one compiled kernel per posture (``element_lengths_kernel``), run over a batch
for the fit and on one posture for the EMG mode (``Paths.update``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from controller import jit, model

GEOMETRY_FILE = Path(__file__).with_name("das4_paths.json")
MUSCLES = ("biceps", "triceps", "pect_sternal", "pect_clavicular", "delt_clavicular", "delt_acromial",
           "delt_scapular")
N_JOINTS = 5  # shoulder 1-3, elbow, forearm pronation: the joints these muscles cross
PS_NEUTRAL_RAD = 1.5  # DAS4's PS_y at the device's q5 = 0 (mid-range of 0 .. 3 rad)
STEP_RAD = 1e-5
# thorax (x right, y up, z back) -> device world (x right, y forward, z up)
THORAX_TO_DEVICE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
BODIES = ("thorax", "clavicle_r", "scapula_r", "humerus_r", "ulna_r", "radius_r")
MOVING = ("humerus_r", "ulna_r", "radius_r")  # the bodies the device's joints turn
SPHERE, CYLINDER = 0, 1
MAX_POINTS, MAX_WRAPS = 4, 2


@dataclass(frozen=True, eq=False)
class Geometry:
    """The DAS4 geometry as arrays for the kernel (and as read, for reference)."""

    groups: dict  # muscle -> its elements' names
    weights: np.ndarray  # (7, E): each muscle's elements' maximal-force fractions
    elements: tuple  # element names, kernel order
    raw: dict  # the JSON
    fixed_poses: np.ndarray  # (3, 3, 4): thorax, clavicle, scapula [R | p] at DAS4's default posture
    gh_origin: np.ndarray  # (3,) the glenohumeral centre in the thorax
    hu_offset: np.ndarray  # humerus -> ulna origin, in the humerus
    el_axis: np.ndarray  # the elbow's axis, in the humerus
    ur_offset: np.ndarray  # ulna -> radius origin, in the ulna
    ps_axis: np.ndarray  # the forearm's axis, in the ulna
    humerus0: np.ndarray  # (3, 3) the humerus in the scapula at the device's q = 0
    point_body: np.ndarray  # (P,) body index
    point_xyz: np.ndarray  # (P, 3)
    element_points: np.ndarray  # (E, 2): first point, end
    element_wraps: np.ndarray  # (E, MAX_WRAPS) wrap index or -1
    wrap_body: np.ndarray  # (W,)
    wrap_rot: np.ndarray  # (W, 3, 3) in its body
    wrap_pos: np.ndarray  # (W, 3)
    wrap_radius: np.ndarray  # (W,)
    wrap_kind: np.ndarray  # (W,) SPHERE or CYLINDER
    wrap_axis: np.ndarray  # (W,) -1 (all), 0 (x) or 1 (y)
    wrap_sign: np.ndarray  # (W,) +1 or -1


def rotation_xyz(angles) -> np.ndarray:
    """OpenSim's body-fixed X-Y-Z rotation: Rx(a) Ry(b) Rz(c)."""
    a, b, c = angles
    return axis_rotation([1.0, 0, 0], a) @ axis_rotation([0, 1.0, 0], b) @ axis_rotation([0, 0, 1.0], c)


def axis_rotation(axis, angle) -> np.ndarray:
    """Rodrigues' rotation about ``axis`` by ``angle``; angle (N,) gives (N, 3, 3)."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    ang = np.asarray(angle, dtype=float)
    s, c = np.sin(ang)[..., None, None], np.cos(ang)[..., None, None]
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


def _chain_poses(chain, coords: dict) -> dict:
    """Every body's (R, p) in the thorax for scalar DAS4 coordinates (missing: defaults)."""
    poses = {"thorax": (np.eye(3), np.zeros(3))}
    for j in chain:
        if any(v != 0.0 for v in j["orientation_xyz_rad"]):
            raise ValueError(f"{j['joint']}: rotated parent offsets are not supported")
        r, p = poses[j["parent"]]
        value = float(coords.get(j["coordinate"], j["default_rad"]))
        poses[j["child"]] = (r @ axis_rotation(j["axis"], value), p + r @ np.array(j["translation_m"]))
    return poses


@lru_cache(maxsize=1)
def geometry() -> Geometry:
    d = json.loads(GEOMETRY_FILE.read_text())
    chain = d["chain"]
    joints = {j["joint"]: j for j in chain}
    for name in ("gh2", "gh3"):
        if any(v != 0.0 for v in joints[name]["translation_m"]):
            raise ValueError(f"{name}: the glenohumeral joint's rotations must share its centre")
    poses = _chain_poses(chain, {})
    fixed = np.array([np.column_stack([poses[b][0], poses[b][1]]) for b in BODIES[:3]])
    r_s, p_s = poses["scapula_r"]
    hu, ur = joints["hu"], joints["ur"]
    # the humerus at q = 0: long axis (shoulder -> elbow) straight down, elbow axis towards +x
    down = np.array(hu["translation_m"]) / np.linalg.norm(hu["translation_m"])
    ax = np.array(hu["axis"]) / np.linalg.norm(hu["axis"])
    ax = ax - (ax @ down) * down
    ax /= np.linalg.norm(ax)
    in_humerus = np.column_stack([ax, -down, np.cross(ax, -down)])
    humerus0 = r_s.T @ in_humerus.T  # thorax axes = identity: R_thorax = in_thorax @ in_humerus^T
    elements = tuple(e for g in MUSCLES for e in d["groups"][g])
    wraps = sorted({w for e in elements for w in d["elements"][e]["wraps"]})
    pb, pxyz, ep, ew = [], [], [], []
    for e in elements:
        el = d["elements"][e]
        if len(el["points"]) > MAX_POINTS or len(el["wraps"]) > MAX_WRAPS:
            raise ValueError(f"{e}: more than {MAX_POINTS} points or {MAX_WRAPS} wraps")
        ep.append((len(pb), len(pb) + len(el["points"])))
        for p in el["points"]:
            pb.append(BODIES.index(p["body"]))
            pxyz.append(p["location_m"])
        ew.append([wraps.index(w) for w in el["wraps"]] + [-1] * (MAX_WRAPS - len(el["wraps"])))
    ws = [d["wraps"][w] for w in wraps]
    weights = np.zeros((len(MUSCLES), len(elements)))
    for i, g in enumerate(MUSCLES):
        f = np.array([d["elements"][e]["max_isometric_force_n"] for e in d["groups"][g]])
        for e, wi in zip(d["groups"][g], f / f.sum()):
            weights[i, elements.index(e)] = wi
    return Geometry(
        groups={g: tuple(d["groups"][g]) for g in MUSCLES}, weights=weights, elements=elements, raw=d,
        fixed_poses=fixed, gh_origin=p_s + r_s @ np.array(joints["gh1"]["translation_m"]),
        hu_offset=np.array(hu["translation_m"]), el_axis=np.array(hu["axis"]) / np.linalg.norm(hu["axis"]),
        ur_offset=np.array(ur["translation_m"]), ps_axis=np.array(ur["axis"]) / np.linalg.norm(ur["axis"]),
        humerus0=humerus0, point_body=np.array(pb, dtype=np.int64), point_xyz=np.array(pxyz),
        element_points=np.array(ep, dtype=np.int64), element_wraps=np.array(ew, dtype=np.int64),
        wrap_body=np.array([BODIES.index(w["body"]) for w in ws], dtype=np.int64),
        wrap_rot=np.array([rotation_xyz(w["rotation_xyz_rad"]) for w in ws]),
        wrap_pos=np.array([w["translation_m"] for w in ws], dtype=float),
        wrap_radius=np.array([w["radius_m"] for w in ws]),
        wrap_kind=np.array([SPHERE if w["type"] == "WrapSphere" else CYLINDER for w in ws], dtype=np.int64),
        wrap_axis=np.array([-1 if w["quadrant"] == "all" else "xy".index(w["quadrant"][-1]) for w in ws], dtype=np.int64),
        wrap_sign=np.array([-1.0 if w["quadrant"].startswith("-") else 1.0 for w in ws]))


def default_coordinates() -> dict:
    return {j["coordinate"]: j["default_rad"] for j in geometry().raw["chain"]}


# ---------------------------------------------------------------- the wraps (scalar, compiled)
@jit.inline
def wrap_sphere(p1, p2, radius):
    """Points (3,) in the sphere's frame: (wrapped, length). Wraps where the segment crosses the
    sphere (neither point inside): the shortest path around it, two tangents and a great arc."""
    d1 = math.sqrt(p1[0] * p1[0] + p1[1] * p1[1] + p1[2] * p1[2])
    d2 = math.sqrt(p2[0] * p2[0] + p2[1] * p2[1] + p2[2] * p2[2])
    s0, s1, s2 = p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]
    straight = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    if d1 <= radius or d2 <= radius or straight == 0.0:
        return False, straight
    t = -(p1[0] * s0 + p1[1] * s1 + p1[2] * s2) / (straight * straight)
    t = min(max(t, 0.0), 1.0)
    c0, c1, c2 = p1[0] + t * s0, p1[1] + t * s1, p1[2] + t * s2
    if c0 * c0 + c1 * c1 + c2 * c2 >= radius * radius:
        return False, straight
    cos12 = min(max((p1[0] * p2[0] + p1[1] * p2[1] + p1[2] * p2[2]) / (d1 * d2), -1.0), 1.0)
    arc = math.acos(cos12) - math.acos(radius / d1) - math.acos(radius / d2)
    if arc <= 0.0:
        return False, straight
    return True, math.sqrt(d1 * d1 - radius * radius) + math.sqrt(d2 * d2 - radius * radius) + radius * arc


@jit.inline
def wrap_cylinder(p1, p2, radius, axis, sign):
    """Points (3,) in the cylinder's frame (axis z): (wrapped, length). ``axis`` -1: wraps where the
    segment crosses it; 0 or 1 (x or y, ``sign`` +-1): the path must pass on that side, so it also
    wraps where it would pass on the other (OpenSim's quadrant rules). The length is the geodesic's:
    tangent, arc, tangent in the cross-section, one straight line unrolled."""
    s0, s1, s2 = p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2]
    straight = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
    d1 = math.sqrt(p1[0] * p1[0] + p1[1] * p1[1])
    d2 = math.sqrt(p2[0] * p2[0] + p2[1] * p2[1])
    if d1 <= radius or d2 <= radius:
        return False, straight
    ss = s0 * s0 + s1 * s1
    t = -(p1[0] * s0 + p1[1] * s1) / ss if ss > 0.0 else 0.0
    tc = min(max(t, 0.0), 1.0)
    n0, n1 = p1[0] + tc * s0, p1[1] + tc * s1
    crosses = n0 * n0 + n1 * n1 < radius * radius and 0.0 < t < 1.0
    th1, th2 = math.atan2(p1[1], p1[0]), math.atan2(p2[1], p2[0])
    a1, a2 = math.acos(radius / d1), math.acos(radius / d2)
    two_pi = 2.0 * math.pi
    ccw = ((th2 - a2) - (th1 + a1)) % two_pi  # the arc going counter-clockwise, in [0, 2 pi)
    cw = ((th1 - a1) - (th2 + a2)) % two_pi
    if axis < 0:
        if not crosses:
            return False, straight
        arc = min(ccw, cw)
    else:
        c1 = p1[axis] * sign > 0.0
        c2 = p2[axis] * sign > 0.0
        line = (p1[axis] + t * (s0 if axis == 0 else s1)) * sign > 0.0  # the line's closest point to the axis
        if (c1 or c2) and not crosses and not (c1 != c2 and not line):
            return False, straight
        m_ccw, m_cw = th1 + a1 + 0.5 * ccw, th1 - a1 - 0.5 * cw  # the arcs' midpoints on the constrained side?
        on_ccw = (math.cos(m_ccw) if axis == 0 else math.sin(m_ccw)) * sign > 0.0
        on_cw = (math.cos(m_cw) if axis == 0 else math.sin(m_cw)) * sign > 0.0
        arc = min(ccw, cw) if on_ccw and on_cw else (ccw if on_ccw else cw)
    planar = math.sqrt(d1 * d1 - radius * radius) + math.sqrt(d2 * d2 - radius * radius) + radius * arc
    return True, math.sqrt(planar * planar + s2 * s2)


# ---------------------------------------------------------------- the kernel
@jit.kernel
def element_lengths_kernel(poses, point_body, point_xyz, element_points, element_wraps, wrap_body, wrap_rot,
                           wrap_pos, wrap_radius, wrap_kind, wrap_axis, wrap_sign, out) -> None:
    """Each element's muscle-tendon length (E,) for body poses (6, 3, 4) [R | p] in the thorax."""
    pts = np.empty((MAX_POINTS, 3))
    seg = np.empty(MAX_POINTS)
    taken = np.zeros(MAX_POINTS, dtype=np.bool_)
    a = np.empty(3)
    b = np.empty(3)
    for e in range(element_points.shape[0]):
        first, end = element_points[e, 0], element_points[e, 1]
        n = end - first
        for k in range(n):
            body = point_body[first + k]
            for i in range(3):
                pts[k, i] = poses[body, i, 3] + poses[body, i, 0] * point_xyz[first + k, 0] \
                    + poses[body, i, 1] * point_xyz[first + k, 1] + poses[body, i, 2] * point_xyz[first + k, 2]
        for k in range(n - 1):
            d0, d1, d2 = pts[k + 1, 0] - pts[k, 0], pts[k + 1, 1] - pts[k, 1], pts[k + 1, 2] - pts[k, 2]
            seg[k] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            taken[k] = False
        for slot in range(element_wraps.shape[1]):
            w = element_wraps[e, slot]
            if w < 0:
                continue
            body = wrap_body[w]
            # the wrap's frame in the thorax: R = R_body R_w, o = p_body + R_body p_w
            rw = np.empty((3, 3))
            ow = np.empty(3)
            for i in range(3):
                ow[i] = poses[body, i, 3]
                for j in range(3):
                    ow[i] += poses[body, i, j] * wrap_pos[w, j]
                    acc = 0.0
                    for m in range(3):
                        acc += poses[body, i, m] * wrap_rot[w, m, j]
                    rw[i, j] = acc
            for k in range(n - 1):
                if taken[k]:
                    continue
                for j in range(3):  # a = R^T (p - o)
                    a[j] = rw[0, j] * (pts[k, 0] - ow[0]) + rw[1, j] * (pts[k, 1] - ow[1]) + rw[2, j] * (pts[k, 2] - ow[2])
                    b[j] = rw[0, j] * (pts[k + 1, 0] - ow[0]) + rw[1, j] * (pts[k + 1, 1] - ow[1]) \
                        + rw[2, j] * (pts[k + 1, 2] - ow[2])
                if wrap_kind[w] == SPHERE:
                    wrapped, length = wrap_sphere(a, b, wrap_radius[w])
                else:
                    wrapped, length = wrap_cylinder(a, b, wrap_radius[w], wrap_axis[w], wrap_sign[w])
                if wrapped:
                    seg[k] = length
                    taken[k] = True
                    break
        total = 0.0
        for k in range(n - 1):
            total += seg[k]
        out[e] = total


@jit.kernel
def moving_poses_kernel(fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, hum_in_scap, el, ps, poses) -> None:
    """Body poses (6, 3, 4): the fixed girdle, then the humerus turned by ``hum_in_scap`` about
    the glenohumeral centre, the ulna by ``el`` about the elbow's axis, the radius by ``ps``."""
    for b in range(3):
        for i in range(3):
            for j in range(4):
                poses[b, i, j] = fixed[b, i, j]
    turn = np.empty((3, 3))
    for i in range(3):  # humerus: R = R_scap H
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += fixed[2, i, m] * hum_in_scap[m, j]
            poses[3, i, j] = acc
        poses[3, i, 3] = gh_origin[i]
    _rodrigues(el_axis, el, turn)
    _child(poses, 3, 4, hu_offset, turn)
    _rodrigues(ps_axis, ps, turn)
    _child(poses, 4, 5, ur_offset, turn)


@jit.inline
def _rodrigues(k, angle, out):
    s, c = math.sin(angle), math.cos(angle)
    v = 1.0 - c
    out[0, 0], out[0, 1], out[0, 2] = c + k[0] * k[0] * v, k[0] * k[1] * v - k[2] * s, k[0] * k[2] * v + k[1] * s
    out[1, 0], out[1, 1], out[1, 2] = k[1] * k[0] * v + k[2] * s, c + k[1] * k[1] * v, k[1] * k[2] * v - k[0] * s
    out[2, 0], out[2, 1], out[2, 2] = k[2] * k[0] * v - k[1] * s, k[2] * k[1] * v + k[0] * s, c + k[2] * k[2] * v


@jit.inline
def _child(poses, parent, child, offset, turn):
    for i in range(3):
        poses[child, i, 3] = poses[parent, i, 3]
        for m in range(3):
            poses[child, i, 3] += poses[parent, i, m] * offset[m]
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += poses[parent, i, m] * turn[m, j]
            poses[child, i, j] = acc


@jit.kernel
def batch_kernel(fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, hum, el, ps, point_body, point_xyz,
                 element_points, element_wraps, wrap_body, wrap_rot, wrap_pos, wrap_radius, wrap_kind, wrap_axis,
                 wrap_sign, out) -> None:
    """Element lengths (N, E) for N postures: humerus rotations in the scapula (N, 3, 3), elbow and
    forearm angles (N,)."""
    poses = np.empty((6, 3, 4))
    for i in range(hum.shape[0]):
        moving_poses_kernel(fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, hum[i], el[i], ps[i], poses)
        element_lengths_kernel(poses, point_body, point_xyz, element_points, element_wraps, wrap_body, wrap_rot,
                               wrap_pos, wrap_radius, wrap_kind, wrap_axis, wrap_sign, out[i])


def element_lengths(hum_in_scapula: np.ndarray, el_rad, ps_rad) -> np.ndarray:
    """(N, E) element lengths (``geometry().elements`` order) for DAS4's glenohumeral rotation
    (N, 3, 3), elbow flexion EL_x and forearm rotation PS_y (N,)."""
    g = geometry()
    hum = np.ascontiguousarray(np.broadcast_to(hum_in_scapula, (len(np.atleast_1d(el_rad)), 3, 3)), dtype=np.float64)
    n = hum.shape[0]
    el = np.ascontiguousarray(np.broadcast_to(el_rad, (n,)), dtype=np.float64)
    ps = np.ascontiguousarray(np.broadcast_to(ps_rad, (n,)), dtype=np.float64)
    out = np.empty((n, len(g.elements)))
    batch_kernel(g.fixed_poses, g.gh_origin, g.hu_offset, g.el_axis, g.ur_offset, g.ps_axis, hum, el, ps,
                 g.point_body, g.point_xyz, g.element_points, g.element_wraps, g.wrap_body, g.wrap_rot, g.wrap_pos,
                 g.wrap_radius, g.wrap_kind, g.wrap_axis, g.wrap_sign, out)
    return out


def glenohumeral(gh_y, gh_z, gh_yy) -> np.ndarray:
    """DAS4's GH_y, GH_z, GH_yy as the humerus' rotation in the scapula: Ry Rz Ry (N, 3, 3)."""
    return axis_rotation([0, 1.0, 0], gh_y) @ axis_rotation([0, 0, 1.0], gh_z) @ axis_rotation([0, 1.0, 0], gh_yy)


def device_coordinates(q_rad) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """DAS4's (humerus in the scapula (N, 3, 3), EL_x (N,), PS_y (N,)) for device postures
    ``q_rad`` (N, >= 5), right-arm convention."""
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    n = q.shape[0]
    axes = model.arm("right").axes
    r_dev = np.broadcast_to(np.eye(3), (n, 3, 3))
    for j in range(3):
        r_dev = r_dev @ axis_rotation(axes[j], q[:, j])
    g = geometry()
    r_scap = g.fixed_poses[2, :, :3]
    hum = r_scap.T @ THORAX_TO_DEVICE.T @ r_dev @ THORAX_TO_DEVICE @ r_scap @ g.humerus0
    return hum, q[:, 3].copy(), PS_NEUTRAL_RAD + q[:, 4]


def lengths(q_rad) -> np.ndarray:
    """(N, 7) muscle-tendon lengths of ``MUSCLES`` (m): each the maximal-force-weighted mean of
    its elements' lengths, so that its moment arms are the same mean of theirs."""
    return element_lengths(*device_coordinates(q_rad)) @ geometry().weights.T


def lengths_and_moment_arms(q_rad) -> tuple[np.ndarray, np.ndarray]:
    """Lengths (N, 7) and moment arms (N, 7, 5) about device joints 1-5, r = -dL/dq (eq. 6.1)."""
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))[:, :N_JOINTS]
    n = q.shape[0]
    stencil = [q]
    for j in range(N_JOINTS):
        for s in (1.0, -1.0):
            qs = q.copy()
            qs[:, j] += s * STEP_RAD
            stencil.append(qs)
    ls = lengths(np.concatenate(stencil)).reshape(1 + 2 * N_JOINTS, n, len(MUSCLES))
    arms = np.stack([-(ls[1 + 2 * j] - ls[2 + 2 * j]) / (2.0 * STEP_RAD) for j in range(N_JOINTS)], axis=-1)
    return ls[0], arms




def body_poses(hum_in_scapula: np.ndarray, el_rad, ps_rad) -> np.ndarray:
    """(N, 6, 3, 4) the ``BODIES``' poses [R | p] in the thorax (``moving_poses_kernel``)."""
    g = geometry()
    hum = np.asarray(hum_in_scapula, dtype=np.float64).reshape(-1, 3, 3)
    n = hum.shape[0]
    el, ps = np.broadcast_to(el_rad, (n,)), np.broadcast_to(ps_rad, (n,))
    out = np.empty((n, len(BODIES), 3, 4))
    for i in range(n):
        moving_poses_kernel(g.fixed_poses, g.gh_origin, g.hu_offset, g.el_axis, g.ur_offset, g.ps_axis,
                            np.ascontiguousarray(hum[i]), float(el[i]), float(ps[i]), out[i])
    return out


# ---------------------------------------------------------------- one posture, in the loop
def posture_constants() -> tuple:
    """The arrays ``group_lengths_kernel`` takes after the posture, in order (computed once)."""
    g = geometry()
    r_scap = g.fixed_poses[2, :, :3]
    m1 = np.ascontiguousarray(r_scap.T @ THORAX_TO_DEVICE.T)
    m2 = np.ascontiguousarray(THORAX_TO_DEVICE @ r_scap @ g.humerus0)
    axes = np.ascontiguousarray(model.arm("right").axes[:3])
    return (m1, m2, axes, g.fixed_poses, g.gh_origin, g.hu_offset, g.el_axis, g.ur_offset, g.ps_axis, g.point_body,
            g.point_xyz, g.element_points, g.element_wraps, g.wrap_body, g.wrap_rot, g.wrap_pos, g.wrap_radius,
            g.wrap_kind, g.wrap_axis, g.wrap_sign, g.weights, np.empty((6, 3, 4)), np.empty(len(g.elements)),
            np.empty((3, 3)), np.empty((3, 3)))


@jit.kernel
def group_lengths_kernel(q, m1, m2, axes, fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, point_body,
                         point_xyz, element_points, element_wraps, wrap_body, wrap_rot, wrap_pos, wrap_radius, wrap_kind,
                         wrap_axis, wrap_sign, weights, poses, elements, turn, hum, out) -> None:
    """``lengths`` for one device posture q (>= 5,) into out (7,): the humerus M1 R_device(q) M2
    (``device_coordinates``), the poses, the elements, their weighted means."""
    for i in range(3):
        for j in range(3):
            hum[i, j] = m1[i, j]
    for k in range(3):  # hum <- hum Rod(axis_k, q_k)
        _rodrigues(axes[k], q[k], turn)
        for i in range(3):
            r0, r1, r2 = hum[i, 0], hum[i, 1], hum[i, 2]
            for j in range(3):
                poses[0, 0, j] = r0 * turn[0, j] + r1 * turn[1, j] + r2 * turn[2, j]
            for j in range(3):
                hum[i, j] = poses[0, 0, j]
    for i in range(3):
        r0, r1, r2 = hum[i, 0], hum[i, 1], hum[i, 2]
        for j in range(3):
            turn[i, j] = r0 * m2[0, j] + r1 * m2[1, j] + r2 * m2[2, j]
    moving_poses_kernel(fixed, gh_origin, hu_offset, el_axis, ur_offset, ps_axis, turn, q[3], PS_NEUTRAL_RAD + q[4],
                        poses)
    element_lengths_kernel(poses, point_body, point_xyz, element_points, element_wraps, wrap_body, wrap_rot, wrap_pos,
                           wrap_radius, wrap_kind, wrap_axis, wrap_sign, elements)
    for m in range(weights.shape[0]):
        acc = 0.0
        for e in range(weights.shape[1]):
            acc += weights[m, e] * elements[e]
        out[m] = acc


@jit.warms
def _warm() -> None:
    lengths_and_moment_arms(np.zeros((1, 7)))
    group_lengths_kernel(np.zeros(7), *posture_constants(), np.zeros(len(MUSCLES)))
