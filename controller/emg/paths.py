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
Several wrap objects on one element are applied in the model's order, each to the segment of the
path so far that it crosses.

Frames. Everything is computed in DAS4's thorax frame (x right, y up, z backward). The device's
joints 1-3 turn the humerus about the glenohumeral centre: the humerus at q = 0 hangs with its
long axis straight down and its elbow axis as close to the device's x as the carrying angle lets
it, and ``R_humerus(q) = A^T R_device(q) A R_humerus(0)`` with A the thorax-to-device rotation.
The shoulder girdle (clavicle, scapula) stays at DAS4's default posture: the device has no
scapular joints (scapulohumeral rhythm ignored; docs/emg.md says what that costs). Joint 4 is
DAS4's elbow flexion EL_x; joint 5 (pronation +) turns DAS4's PS_y about its mid-range. The left
arm mirrors the right, so lengths are the same functions of q on both sides.

Moment arms (eq. 6.1, r_j = -dL/dq_j) by central differences (step 1e-5 rad): the wrapped length
is continuously differentiable, so the error is O(h^2), below 1e-8 m.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from controller import model

GEOMETRY_FILE = Path(__file__).with_name("das4_paths.json")
MUSCLES = ("biceps", "triceps", "pect_sternal", "pect_clavicular", "delt_clavicular", "delt_acromial",
           "delt_scapular")
N_JOINTS = 5  # shoulder 1-3, elbow, forearm pronation: the joints these muscles cross
PS_NEUTRAL_RAD = 1.5  # DAS4's PS_y at the device's q5 = 0 (mid-range of 0 .. 3 rad)
STEP_RAD = 1e-5
# thorax (x right, y up, z back) -> device world (x right, y forward, z up)
THORAX_TO_DEVICE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True, eq=False)
class Geometry:
    chain: tuple  # joints from thorax to radius (dicts from the JSON)
    wraps: dict
    elements: dict
    groups: dict
    weights: dict  # group -> (elements,) maximal-force fractions, summing to 1
    humerus0: np.ndarray  # (3, 3) humerus orientation in the thorax at the device's q = 0


def rotation_xyz(angles) -> np.ndarray:
    """OpenSim's body-fixed X-Y-Z rotation: Rx(a) Ry(b) Rz(c)."""
    a, b, c = angles
    return _axis_rotation(np.array([1.0, 0, 0]), a) @ _axis_rotation(np.array([0, 1.0, 0]), b) \
        @ _axis_rotation(np.array([0, 0, 1.0]), c)


def _axis_rotation(axis, angle) -> np.ndarray:
    """Rodrigues' rotation about ``axis`` by ``angle``; angle (N,) gives (N, 3, 3)."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    ang = np.asarray(angle, dtype=float)
    s, c = np.sin(ang)[..., None, None], np.cos(ang)[..., None, None]
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


@lru_cache(maxsize=1)
def geometry() -> Geometry:
    d = json.loads(GEOMETRY_FILE.read_text())
    weights = {}
    for g, names in d["groups"].items():
        f = np.array([d["elements"][n]["max_isometric_force_n"] for n in names])
        weights[g] = f / f.sum()
    geo = Geometry(tuple(d["chain"]), d["wraps"], d["elements"], d["groups"], weights, np.eye(3))
    # the humerus at q = 0: long axis (shoulder -> elbow) straight down, elbow axis towards +x
    hu = next(j for j in geo.chain if j["joint"] == "hu")
    down = np.array(hu["translation_m"]) / np.linalg.norm(hu["translation_m"])
    ax = np.array(hu["axis"]) / np.linalg.norm(hu["axis"])
    ax = ax - (ax @ down) * down
    ax /= np.linalg.norm(ax)
    in_humerus = np.column_stack([ax, -down, np.cross(ax, -down)])
    in_thorax = np.column_stack([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    return Geometry(geo.chain, geo.wraps, geo.elements, geo.groups, weights, in_thorax @ in_humerus.T)


def default_coordinates() -> dict:
    return {j["coordinate"]: j["default_rad"] for j in geometry().chain}


def body_poses(coords: dict, n: int, humerus_in_scapula=None) -> dict:
    """Each body's orientation (N, 3, 3) and origin (N, 3) in the thorax frame, for DAS4
    coordinates ``coords`` (name -> scalar or (N,)); missing ones take their defaults. With
    ``humerus_in_scapula`` (N, 3, 3) the glenohumeral joint takes that rotation instead of
    GH_y, GH_z, GH_yy."""
    geo = geometry()
    poses = {"thorax": (np.broadcast_to(np.eye(3), (n, 3, 3)), np.zeros((n, 3)))}
    for j in geo.chain:
        r_parent, p_parent = poses[j["parent"]]
        if any(v != 0.0 for v in j["orientation_xyz_rad"]):
            raise ValueError(f"{j['joint']}: rotated parent offsets are not supported")
        origin = p_parent + r_parent @ np.array(j["translation_m"])
        if humerus_in_scapula is not None and j["joint"].startswith("gh"):
            turn = humerus_in_scapula if j["joint"] == "gh1" else np.eye(3)
        else:
            value = np.broadcast_to(np.asarray(coords.get(j["coordinate"], j["default_rad"]), dtype=float), (n,))
            turn = _axis_rotation(j["axis"], value)
        poses[j["child"]] = (r_parent @ turn, origin)
    return poses


def _in_ground(poses, body, xyz) -> np.ndarray:
    r, p = poses[body]
    return p + r @ np.asarray(xyz, dtype=float)


def wrap_sphere(p1, p2, radius) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the sphere's frame. Returns (wrapped, length): where the segment crosses
    the sphere (and neither point is inside), the length of the shortest path around it."""
    d1, d2 = np.linalg.norm(p1, axis=-1), np.linalg.norm(p2, axis=-1)
    cos12 = np.clip(np.einsum("ij,ij->i", p1, p2) / (d1 * d2), -1.0, 1.0)
    outside = (d1 > radius) & (d2 > radius)
    a1 = np.arccos(np.clip(radius / np.maximum(d1, radius), -1.0, 1.0))
    a2 = np.arccos(np.clip(radius / np.maximum(d2, radius), -1.0, 1.0))
    arc = np.arccos(cos12) - a1 - a2  # angle of the great-circle arc between the tangent points
    seg = p2 - p1
    t = np.clip(-np.einsum("ij,ij->i", p1, seg) / np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-300), 0.0, 1.0)
    crosses = np.linalg.norm(p1 + t[:, None] * seg, axis=-1) < radius
    wrapped = outside & crosses & (arc > 0.0)
    tangents = np.sqrt(np.maximum(d1 ** 2 - radius ** 2, 0.0)) + np.sqrt(np.maximum(d2 ** 2 - radius ** 2, 0.0))
    return wrapped, np.where(wrapped, tangents + radius * np.maximum(arc, 0.0), np.linalg.norm(seg, axis=-1))


def wrap_cylinder(p1, p2, radius, quadrant: str = "all") -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the cylinder's frame (axis z). Returns (wrapped, length) as
    ``wrap_sphere``; ``quadrant`` "x", "-x", "y" or "-y" makes the path pass on that side."""
    q1, q2 = p1[:, :2], p2[:, :2]
    d1, d2 = np.linalg.norm(q1, axis=-1), np.linalg.norm(q2, axis=-1)
    outside = (d1 > radius) & (d2 > radius)
    seg = q2 - q1
    t = -np.einsum("ij,ij->i", q1, seg) / np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-300)
    near = q1 + np.clip(t, 0.0, 1.0)[:, None] * seg
    crosses = (np.linalg.norm(near, axis=-1) < radius) & (t > 0.0) & (t < 1.0)
    th1, th2 = np.arctan2(q1[:, 1], q1[:, 0]), np.arctan2(q2[:, 1], q2[:, 0])
    a1 = np.arccos(np.clip(radius / np.maximum(d1, radius), -1.0, 1.0))
    a2 = np.arccos(np.clip(radius / np.maximum(d2, radius), -1.0, 1.0))
    # arcs between the tangent points going counter-clockwise (+) and clockwise (-), in [0, 2 pi)
    ccw = np.mod((th2 - a2) - (th1 + a1), 2.0 * math.pi)
    cw = np.mod((th1 - a1) - (th2 + a2), 2.0 * math.pi)
    if quadrant == "all":
        wrapped = outside & crosses
        arc = np.minimum(ccw, cw)
    else:
        axis, sign = ("xy".index(quadrant[-1]), -1.0 if quadrant.startswith("-") else 1.0)
        s1, s2 = np.sign(p1[:, axis]) == sign, np.sign(p2[:, axis]) == sign
        line = q1 + t[:, None] * seg  # the closest point of the (infinite) line to the axis
        other_side = np.sign(line[:, axis]) != sign
        either = s1 | s2
        wrapped = outside & np.where(either, crosses | ((s1 != s2) & other_side), True)
        # the arc that passes the constrained side: its midpoint on that side
        mid_ccw = th1 + a1 + 0.5 * ccw
        mid_cw = th1 - a1 - 0.5 * cw
        pick = np.where(axis == 0, np.cos(mid_ccw), np.sin(mid_ccw)) * sign > 0.0
        alt = np.where(axis == 0, np.cos(mid_cw), np.sin(mid_cw)) * sign > 0.0
        arc = np.where(pick & alt, np.minimum(ccw, cw), np.where(pick, ccw, cw))
    planar = np.sqrt(np.maximum(d1 ** 2 - radius ** 2, 0.0)) + np.sqrt(np.maximum(d2 ** 2 - radius ** 2, 0.0)) \
        + radius * arc
    length = np.sqrt(planar ** 2 + (p2[:, 2] - p1[:, 2]) ** 2)
    return wrapped, np.where(wrapped, length, np.linalg.norm(p2 - p1, axis=-1))


def element_length(name: str, poses: dict) -> np.ndarray:
    """Muscle-tendon length (N,) of one DAS4 element (m)."""
    geo = geometry()
    el = geo.elements[name]
    pts = [_in_ground(poses, p["body"], p["location_m"]) for p in el["points"]]
    n = pts[0].shape[0]
    # segment k joins point k and k + 1; a wrap replaces that segment's straight length
    seg_len = [np.linalg.norm(b - a, axis=-1) for a, b in zip(pts[:-1], pts[1:])]
    taken = [np.zeros(n, dtype=bool) for _ in seg_len]
    for wname in el["wraps"]:
        w = geo.wraps[wname]
        r_body, p_body = poses[w["body"]]
        r_w = r_body @ rotation_xyz(w["rotation_xyz_rad"])
        o_w = p_body + r_body @ np.array(w["translation_m"])
        done = np.zeros(n, dtype=bool)
        for k, (a, b) in enumerate(zip(pts[:-1], pts[1:])):
            la = np.einsum("nji,nj->ni", r_w, a - o_w)
            lb = np.einsum("nji,nj->ni", r_w, b - o_w)
            if w["type"] == "WrapSphere":
                wrapped, length = wrap_sphere(la, lb, w["radius_m"])
            else:
                wrapped, length = wrap_cylinder(la, lb, w["radius_m"], w["quadrant"])
            use = wrapped & ~done & ~taken[k]
            seg_len[k] = np.where(use, length, seg_len[k])
            taken[k] |= use
            done |= use
    return np.sum(seg_len, axis=0)


def device_coordinates(q_rad) -> tuple[dict, np.ndarray]:
    """DAS4 coordinates for device postures ``q_rad`` (N, >=5), right-arm convention: the elbow
    and forearm coordinates and the humerus' rotation in the scapula (N, 3, 3)."""
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    n = q.shape[0]
    axes = model.arm("right").axes
    r_dev = np.broadcast_to(np.eye(3), (n, 3, 3))
    for j in range(3):
        r_dev = r_dev @ _axis_rotation(axes[j], q[:, j])
    geo = geometry()
    r_hum = THORAX_TO_DEVICE.T @ r_dev @ THORAX_TO_DEVICE @ geo.humerus0
    r_scap, _ = body_poses({}, 1)["scapula_r"]
    coords = {"EL_x": q[:, 3], "PS_y": PS_NEUTRAL_RAD + q[:, 4]}
    return coords, np.swapaxes(r_scap, -1, -2) @ r_hum


def lengths(q_rad) -> np.ndarray:
    """(N, 7) muscle-tendon lengths of ``MUSCLES`` (m): each the maximal-force-weighted mean of
    its elements' lengths, so that its moment arms are the same mean of theirs."""
    coords, hum = device_coordinates(q_rad)
    n = hum.shape[0]
    poses = body_poses(coords, n, humerus_in_scapula=hum)
    geo = geometry()
    out = np.empty((n, len(MUSCLES)))
    for i, g in enumerate(MUSCLES):
        out[:, i] = sum(w * element_length(e, poses) for e, w in zip(geo.groups[g], geo.weights[g]))
    return out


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
