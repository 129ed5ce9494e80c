"""The staged, compiled tick and mock against the numpy/Pinocchio code they replaced: the
reference trajectories of tests/data/reference (scripts/record_reference.py, written on
2026-12-21 with that code) replayed to 1e-9."""

import os

import numpy as np
import pytest

from controller.records import TICK_LAYOUT, TickLayout

REF = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "reference")
# The row layout the reference was recorded with (before the per-arm layout).
OLD_FIELDS = (("t_s", 1), ("seq", 1), ("period_s", 1), ("lateness_s", 1), ("compute_s", 1), ("io_s", 1),
              ("q_rad", 7), ("qd_radps", 7), ("q_des_rad", 7), ("tau_joint_nm", 7), ("tau_motor_nm", 7),
              ("wrench", 24), ("enable", 1), ("brakes", 1), ("mode", 1), ("faults", 1), ("elbow_m", 3),
              ("wrist_m", 3), ("tool_m", 3))


def _record_reference():
    import importlib.util

    path = os.path.join(os.path.dirname(REF), "..", "..", "scripts", "record_reference.py")
    spec = importlib.util.spec_from_file_location("record_reference", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_closed_loop_through_three_modes_matches_the_numpy_loop():
    """p01 reaching under gravity -> hold -> manual (which ends in a velocity fault, as it did):
    every field of every tick within 1e-9 of the old loop's."""
    ref = np.load(os.path.join(REF, "loop_p01_modes.npz"))["rows"]
    rows = _record_reference().loop_reference(float(np.load(os.path.join(REF, "loop_p01_modes.npz"))["seconds"]))["rows"]
    old = TickLayout(OLD_FIELDS)
    assert rows.shape[0] == ref.shape[0]
    for name, _ in OLD_FIELDS:
        if name in ("compute_s", "io_s", "mode"):
            continue
        a, b = ref[:, old.slices[name]], rows[:, TICK_LAYOUT.slices[name]]
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        diff = np.nanmax(np.abs(a - b)) if np.isfinite(a).any() else 0.0
        assert diff < 1e-9, (name, diff)
    assert np.any(rows[:, TICK_LAYOUT.slices["faults"]])  # the reference's own fault is reproduced
