"""The virtual patient's own muscle geometry (server/sim/muscles.py): lengths and moment arms obey
virtual work, the compiled kernel computes the same geometry, and the shipped patients carry the
least-squares fit of the published anatomy (DAS4) that scripts/patient_moment_arms.py prints."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from controller import model
from server.sim import config
from server.sim.muscles import MuscleSet, model_axes_right

ROOT = Path(__file__).resolve().parents[2]
PATIENTS = sorted((ROOT / "server/sim/patients").glob("*.toml"))


def _postures(n, seed=0):
    return model.random_configurations(model.arm("right"), n, np.random.default_rng(seed))[:, :4]


@pytest.mark.parametrize("path", PATIENTS, ids=lambda p: p.stem)
def test_moment_arms_are_minus_the_length_gradient_and_the_kernel_agrees(path):
    muscles = MuscleSet(config.load(path), model_axes_right())
    h = 1e-6
    for q in _postures(50):
        r = muscles.moment_arms(q)
        for j in range(4):
            dq = np.zeros(4)
            dq[j] = h
            numeric = -(muscles.lengths(q + dq) - muscles.lengths(q - dq)) / (2 * h)
            np.testing.assert_allclose(r[:, j], numeric, atol=1e-9)
        active, passive, r_kernel = muscles.curves(q, np.zeros(4))
        np.testing.assert_allclose(r_kernel, r, atol=1e-15)
        # at rest f_v = 1: the kernel's active factor is the force-length curve at the length above
        fibre = (muscles.lengths(q) - muscles.l_slack_m) / muscles.l_opt_m
        np.testing.assert_allclose(active, np.exp(-((fibre - 1.0) ** 2) / 0.45), rtol=1e-12)


def test_the_shoulder_moment_arms_change_with_the_posture_as_the_anatomy_says():
    """The deltoid's moment arm about joint 1 changes sign across the range (DAS4); the patient's
    follows it, where constant moment arms could not."""
    muscles = MuscleSet(config.load(ROOT / "server/sim/patients/p01_mild.toml"), model_axes_right())
    r = np.array([muscles.moment_arms(q) for q in _postures(500)])
    k = muscles.names.index("delt_scapular")
    assert r[:, k, 0].min() < 0.0 < r[:, k, 0].max()
    assert np.std(r[:, k, 0]) > 0.01  # m


def test_without_a_gradient_the_shoulder_moment_arms_are_constant():
    cfg = config.load(ROOT / "server/sim/patients/p01_mild.toml")
    flat = dataclasses.replace(cfg, muscles=tuple(dataclasses.replace(m, shoulder_arm_gradient_m=(0.0,) * 6)
                                                  for m in cfg.muscles))
    muscles = MuscleSet(flat, model_axes_right())
    r = np.array([muscles.moment_arms(q) for q in _postures(20)])
    np.testing.assert_allclose(r[:, :, :3], np.broadcast_to(r[0, :, :3], r[:, :, :3].shape), atol=0)


def test_the_shipped_patients_carry_the_fit_of_the_anatomy_scaled_to_them():
    sys.path.insert(0, str(ROOT / "scripts"))
    import patient_moment_arms as pma

    fitted = pma.fitted_arms()
    # the linear form halves the deltoids' error against DAS4 (constant 13.5-17.6 mm, linear 6.5-8.8)
    assert np.all(fitted["rms_linear"] <= fitted["rms_constant"])
    assert np.all(fitted["rms_linear"][4:] < 0.65 * fitted["rms_constant"][4:])
    for path in PATIENTS:
        cfg = config.load(path)
        up = cfg.upper_arm_m / pma.DAS4_UPPER_ARM_M
        fore = cfg.forearm_m / pma.DAS4_FOREARM_M
        for k, m in enumerate(cfg.muscles):
            np.testing.assert_allclose(m.moment_arm_shoulder_m, fitted["anat"][k] * up, atol=5.1e-5, err_msg=path.stem)
            np.testing.assert_allclose(m.shoulder_arm_gradient_m, fitted["gradient"][k] * up, atol=5.1e-5,
                                       err_msg=path.stem)
            np.testing.assert_allclose(m.elbow_moment_arm_m, fitted["elbow"][k] * fore, atol=5.1e-5, err_msg=path.stem)
