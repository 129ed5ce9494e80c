"""Muscle paths (controller/emg/paths.py) against OpenSim's own computation on the same DAS4 model
(the `opensim` package loads tests/data/muscles/das4_v4.osim as published), wrapping included,
and the mapping into the device's joints checked by what it means."""

import math
import os

import numpy as np
import pytest

from controller import kinematics as K
from controller import model
from controller.emg import paths

import opensim as osim  # a test dependency (pyproject.toml)
OSIM = os.path.join(os.path.dirname(__file__), "..", "data", "muscles", "das4_v4.osim")
MOVING = ("GH_y", "GH_z", "GH_yy", "EL_x", "PS_y")
H_RAD = 1e-4


@pytest.fixture(scope="module")
def opensim_model():
    osim.Logger.setLevelString("error")
    m = osim.Model(OSIM)
    return m, m.initSystem()


def _opensim_lengths(m, s, coords: dict, elements, n: int) -> np.ndarray:
    cs = m.getCoordinateSet()
    out = np.empty((n, len(elements)))
    muscles = [m.getMuscles().get(e) for e in elements]
    for i in range(n):
        for name, v in coords.items():
            cs.get(name).setValue(s, float(v[i]), False)
        m.realizePosition(s)
        out[i] = [mu.getLength(s) for mu in muscles]
    return out


def _random_coordinates(m, n, seed):
    """Each moving coordinate uniform over its range in the model."""
    rng = np.random.default_rng(seed)
    cs = m.getCoordinateSet()
    return {c: rng.uniform(cs.get(c).getRangeMin(), cs.get(c).getRangeMax(), n) for c in MOVING}


def test_element_lengths_agree_with_opensim_over_the_joint_ranges_wrapping_included(opensim_model):
    m, s = opensim_model
    n = 120
    coords = _random_coordinates(m, n, seed=0)
    elements = list(paths.geometry().elements)
    ref = _opensim_lengths(m, s, coords, elements, n)
    mine = _mine(coords)
    poses = paths.body_poses(paths.glenohumeral(coords["GH_y"], coords["GH_z"], coords["GH_yy"]), coords["EL_x"],
                             coords["PS_y"])
    err_mm = 1000 * np.abs(mine - ref)
    worst = np.unravel_index(err_mm.argmax(), err_mm.shape)
    assert err_mm.max() < 2.0, f"{elements[worst[1]]}: {err_mm.max():.2f} mm"
    # not vacuous: every wrap object bends some paths at some postures and not at others
    raw = paths.geometry().raw
    for wname in raw["wraps"]:
        users = [k for k, e in enumerate(elements) if wname in raw["elements"][e]["wraps"]]
        straight = np.column_stack([_straight(elements[k], poses) for k in users])
        bent = mine[:, users] > straight + 1e-6
        assert 0.05 < bent.mean() < 1.0 or wname == "elbow", (wname, bent.mean())
    assert np.mean(np.column_stack([_straight(e, poses) for e in elements]) < mine - 1e-6) > 0.2


def _mine(coords: dict) -> np.ndarray:
    """(N, E) element lengths at DAS4 coordinates."""
    return paths.element_lengths(paths.glenohumeral(coords["GH_y"], coords["GH_z"], coords["GH_yy"]), coords["EL_x"],
                                 coords["PS_y"])


def _straight(element, poses) -> np.ndarray:
    """The element's length with no wrapping (its path points joined by straight lines)."""
    out = 0.0
    pts = []
    for p in paths.geometry().raw["elements"][element]["points"]:
        pose = poses[:, paths.BODIES.index(p["body"])]
        pts.append(pose[:, :, 3] + pose[:, :, :3] @ np.array(p["location_m"]))
    for a, b in zip(pts[:-1], pts[1:]):
        out = out + np.linalg.norm(b - a, axis=-1)
    return out


def test_moment_arms_are_opensims_minus_dl_dq_within_10_percent_or_1_mm(opensim_model):
    """Eq. 6.1's moment arm, -dL/dq, from OpenSim's lengths by central differences. (OpenSim's
    computeMomentArm departs from its own -dL/dq by up to 3 mm where a cylinder wraps: its
    helical path is approximate; docs/emg.md.)"""
    m, s = opensim_model
    n = 40
    coords = _random_coordinates(m, n, seed=1)
    elements = list(paths.geometry().elements)
    ref, mine = np.empty((n, len(elements), 5)), np.empty((n, len(elements), 5))
    for c, name in enumerate(MOVING):
        plus, minus = dict(coords), dict(coords)
        plus[name], minus[name] = coords[name] + H_RAD, coords[name] - H_RAD
        ref[:, :, c] = -(_opensim_lengths(m, s, plus, elements, n) - _opensim_lengths(m, s, minus, elements, n)) / (2 * H_RAD)
        mine[:, :, c] = -(_mine(plus) - _mine(minus)) / (2 * H_RAD)
    err = np.abs(mine - ref)
    assert np.all(err <= np.maximum(0.10 * np.abs(ref), 0.001)), f"worst {1000 * err.max():.2f} mm"
    assert np.abs(ref).max() > 0.05  # moment arms up to several cm were compared


def _yzy(r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R = Ry(a) Rz(b) Ry(c), b in [0, pi]: DAS4's glenohumeral GH_y, GH_z, GH_yy."""
    b = np.arccos(np.clip(r[:, 1, 1], -1, 1))
    a = np.arctan2(r[:, 2, 1], -r[:, 0, 1])
    c = np.arctan2(r[:, 1, 2], r[:, 1, 0])
    return a, b, c


def test_device_postures_give_opensims_lengths(opensim_model):
    """Device postures within the joint limits, turned into DAS4 coordinates (the glenohumeral
    rotation as its Y-Z-Y angles), give OpenSim's lengths for every muscle group (2 mm)."""
    m, s = opensim_model
    rng = np.random.default_rng(2)
    arm = model.arm("right")
    n = 60
    q = model.random_configurations(arm, n, rng)
    hum, el, ps = paths.device_coordinates(q)
    a, b, c = _yzy(hum)
    assert np.abs(paths.glenohumeral(a, b, c) - hum).max() < 1e-12
    coords = {"GH_y": a, "GH_z": b, "GH_yy": c, "EL_x": el, "PS_y": ps}
    geo = paths.geometry()
    ref = _opensim_lengths(m, s, coords, list(geo.elements), n)
    assert 1000 * np.abs(paths.lengths(q) - ref @ geo.weights.T).max() < 2.0


def test_the_humerus_turns_with_the_devices_upper_arm_and_hangs_at_zero():
    arm = model.arm("right")
    rng = np.random.default_rng(3)
    q = model.random_configurations(arm, 20, rng)
    hum0 = paths.device_coordinates(np.zeros((1, 7)))[0]
    hum = paths.device_coordinates(q)[0]
    r_scap = paths.geometry().fixed_poses[2, :, :3]
    to_dev = paths.THORAX_TO_DEVICE
    for i in range(len(q)):
        turned = to_dev @ r_scap @ hum[i] @ (to_dev @ r_scap @ hum0[0]).T
        assert np.abs(turned - K.forward(arm, q[i]).links[2][:3, :3]).max() < 1e-12
    # at q = 0: the elbow straight below the shoulder centre, the elbow axis along the device's x
    poses = paths.body_poses(*paths.device_coordinates(np.zeros((1, 7))))[0]
    hum_i, ulna_i = paths.BODIES.index("humerus_r"), paths.BODIES.index("ulna_r")
    shaft = to_dev @ (poses[ulna_i, :, 3] - poses[hum_i, :, 3])
    assert np.degrees(math.acos(-shaft[2] / np.linalg.norm(shaft))) < 1e-9
    elbow_axis = to_dev @ poses[hum_i, :, :3] @ paths.geometry().el_axis
    assert elbow_axis[0] > math.cos(math.radians(5))  # the carrying angle keeps it within 5 deg


def test_moment_arms_have_their_anatomical_signs():
    """At the arm hanging and at a mid-range reach: about the anatomical axes of the right arm
    (flexion +x, abduction -y, internal rotation +z, elbow flexion joint 4) each muscle pulls the
    way anatomy says, and the moment arms are -dL/dq (a small move changes L by -r dq)."""
    arm = model.arm("right")
    for qdeg in ([0, 0, 0, 20, 0, 0, 0], [30, 10, 10, 70, 0, 0, 0]):
        q = np.radians(qdeg)
        lengths, r = paths.lengths_and_moment_arms(q[None])
        axes = K.forward(arm, q).axes[:3]
        vec = np.linalg.solve(axes, r[0, :, :3].T).T  # (7, 3): torque per newton about the shoulder
        flexion, abduction, internal = vec[:, 0], -vec[:, 1], vec[:, 2]
        m = {g: i for i, g in enumerate(paths.MUSCLES)}
        assert r[0, m["biceps"], 3] > 0.005 and r[0, m["triceps"], 3] < -0.005  # elbow flexor, extensor
        assert flexion[m["delt_clavicular"]] > 0 > flexion[m["delt_scapular"]]
        assert abduction[m["delt_acromial"]] > 0 > abduction[m["pect_sternal"]]
        assert internal[m["pect_sternal"]] > 0
        assert flexion[m["triceps"]] < 0 < flexion[m["biceps"]]  # the long heads cross the shoulder
        dq = np.radians([0.3, -0.2, 0.25, 0.3, 0.1, 0, 0])
        moved = paths.lengths((q + dq)[None])
        assert np.allclose(moved - lengths, -(r[0] @ dq[:5]), atol=2e-6)
