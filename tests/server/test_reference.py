"""The staged, compiled tick and mock against their reference trajectories (tests/data/reference,
scripts/record_reference.py) replayed to 1e-9: first written on 2026-12-21 with the numpy/Pinocchio
code the compiled kernels replaced (held to it from 0c6e192 to 1e345bd), re-recorded on 2026-12-24
after a deliberate change to the mock patient's muscle sharing, and again that day when the mock's
device became other than the controller's model and the brakes came to stay on while the torque
builds after the safe state (docs/decisions.md), and once more when the cuffs' and the peg's
weight became part of the mock's default model error (docs/mock-device.md)."""

import os

import numpy as np
import pytest

from controller.records import TICK_LAYOUT, TickLayout

REF = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "reference")
# Ticks replayed (all by default; the plain-Python run of tests/controller/test_kernels.py, with
# NUMBA_DISABLE_JIT=1, replays the first 600: the same source interpreted is ~100x slower).
TICKS = int(os.environ.get("EXO_REFERENCE_TICKS", "0")) or None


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
    ref = np.load(os.path.join(REF, "loop_p01_modes.npz"))["rows"][:TICKS]
    seconds = len(ref) / 1000.0
    rows = _record_reference().loop_reference(seconds)["rows"]
    fields = _record_reference().REFERENCE_FIELDS
    old = TickLayout(fields)
    assert rows.shape[0] == ref.shape[0]
    for name, _ in fields:
        if name in ("compute_s", "io_s", "mode"):
            continue
        a, b = ref[:, old.slices[name]], rows[:, TICK_LAYOUT.slices[name]]
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=name)
        diff = np.nanmax(np.abs(a - b)) if np.isfinite(a).any() else 0.0
        assert diff < 1e-9, (name, diff)
    if TICKS is None:
        assert np.any(rows[:, TICK_LAYOUT.slices["faults"]])  # the reference's own fault is reproduced


@pytest.mark.parametrize("name", ["mock_p01_peg", "mock_p03_manual"])
def test_the_mock_replays_its_reference_trajectory(name):
    """The recorded motor torques and brake commands replayed open loop into the compiled mock:
    the device's and the patient's joint angles and velocities, the sensor readings and the EMG
    match the numpy/Pinocchio mock's to 1e-9 (p01: a peg insertion at target 3 with the plate's
    contact; p03: the left arm, motors off)."""
    from protocols import spec
    from server.devices.clock import SimClock
    from server.sim import MockDevice, Move, Plate

    ref = np.load(os.path.join(REF, f"{name}.npz"))
    clock = SimClock()
    dev = MockDevice(_record_reference().reference_patient(str(ref["patient"])), clock=clock)
    cfg = dev.cfg
    target = int(ref["plate_target"])
    if target > 0:
        face = spec.peg_target(target, cfg.device_height_m, cfg.side)
        dev.plates.append(Plate(center=face[:3, 3].copy(), axis=-face[:3, 2]))
        pre = spec.peg_target(target, cfg.device_height_m, cfg.side, 0.04)
        deep = spec.peg_target(target, cfg.device_height_m, cfg.side, -0.02)
        moves = [Move(pre, dwell_s=0.2), Move(deep, duration_s=0.8, dwell_s=0.3), Move(pre, duration_s=0.6),
                 Move(None)]
    else:
        moves = [Move(spec.peg_target(1, cfg.device_height_m, cfg.side, 0.03)), Move(None)]
    every = int(ref["record_every"])
    states, emg = [], []
    for k, (tau, brakes) in enumerate(zip(ref["torque_motor_nm"][:TICKS], ref["brakes"][:TICKS])):
        if k == 200:
            dev.perform(_record_reference().recorded_habit(dev, moves))
        clock.advance(0.001)
        s = dev.read()
        dev.set_brakes(bool(brakes))
        dev.write(tau)
        emg.append(s.emg_v.sum(axis=0))
        if k % every == 0:
            w = dev.world
            states.append(np.concatenate([[s.t_s], w.q, w.v, s.angle_motor_rad, s.velocity_motor_radps,
                                          s.wrenches_in_sensor.ravel(), [float(s.enable), float(s.brakes_engaged)]]))
    states = np.array(states)
    diff = np.abs(states - ref["states"][:len(states)]).max(axis=0)
    print(name, f"q {diff[1:15].max():.1e}, v {diff[15:29].max():.1e}, wrench {diff[43:67].max():.1e}")
    assert diff.max() < 1e-9, diff
    assert np.abs(np.array(emg) - ref["emg_sum_v"][:len(emg)]).max() < 1e-9
    if target > 0 and TICKS is None:
        tip = ref["states"][:, 43 + 18:43 + 21]
        assert np.abs(tip).max() > 10.0  # the reference's contact is in the replay
