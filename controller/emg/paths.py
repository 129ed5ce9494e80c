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

The computation is one compiled kernel per posture (``element_lengths_kernel``, in
``paths_kernels``), run over a batch for the fit and on one posture for the EMG mode
(``group_lengths_kernel``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from controller import jit, model
from controller.emg.paths_kernels import (CYLINDER, MAX_POINTS, MAX_WRAPS, PS_NEUTRAL_RAD, SPHERE, batch_kernel,
                                          group_lengths_kernel, moving_poses_kernel)

GEOMETRY_FILE = Path(__file__).with_name("das4_paths.json")
MUSCLES = ("biceps", "triceps", "pect_sternal", "pect_clavicular", "delt_clavicular", "delt_acromial",
           "delt_scapular")
N_JOINTS = 5  # shoulder 1-3, elbow, forearm pronation: the joints these muscles cross
STEP_RAD = 1e-5
# thorax (x right, y up, z back) -> device world (x right, y forward, z up)
THORAX_TO_DEVICE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
BODIES = ("thorax", "clavicle_r", "scapula_r", "humerus_r", "ulna_r", "radius_r")
MOVING = ("humerus_r", "ulna_r", "radius_r")  # the bodies the device's joints turn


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


@jit.warms
def _warm() -> None:
    lengths_and_moment_arms(np.zeros((1, 7)))
    group_lengths_kernel(np.zeros(7), *posture_constants(), np.zeros(len(MUSCLES)))
