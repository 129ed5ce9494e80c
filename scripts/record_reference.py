"""Record the mock's and the loop's reference trajectories (tests/data/reference/*.npz).

    python scripts/record_reference.py [--out tests/data/reference]

First written with the numpy/Pinocchio code of 2026-12-21 (before the compiled kernels), so that
the tests held the compiled mock and the staged tick to what that code did, to 1e-9 (they did,
from 0c6e192 to 1e345bd). Re-recorded on 2026-12-24 with the compiled code when the mock
patient's muscle sharing changed on purpose (docs/decisions.md, "The mock patient shares its
torque at the posture one EMD ahead"), and again that day when the mock's device came to differ
from the controller's model ("The mock's device differs from the controller's model") and the
brakes to stay on while the torque builds ("The brakes release once the motors carry the
device"), and when the cuffs' and the peg's weight became the default (docs/mock-device.md); since then they hold the code to itself, so that no
change to the mock or the loop moves a trajectory unnoticed:

- ``mock_p01_peg.npz``: patient p01 (seed 101) inserting the peg at chapter 4's target 3 with a
  plate there, the device under gravity compensation computed from each sample; every motor
  torque and brake command is stored, so a test replays them open loop and compares the
  device's and the patient's joint states, the sensor readings and the EMG;
- ``mock_p03_manual.npz``: p03 (left arm), motors off, the enable switch releasing the brakes;
- ``loop_p01_modes.npz``: the whole closed loop (``SimRunner``, ``LoopCore``) through
  gravity -> hold -> manual mid-reach: every tick row.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from controller.decoupling import Decoupler
from controller.gravity import GravityModel
from protocols import spec
from server.devices.clock import SimClock
from server.sim import MockDevice, Move, Plate

RECORD_EVERY = 10  # states every 10 ms
# The loop reference's row layout (the single-arm layout of 2026-12-21, before the per-arm one).
REFERENCE_FIELDS = (("t_s", 1), ("seq", 1), ("period_s", 1), ("lateness_s", 1), ("compute_s", 1), ("io_s", 1),
                    ("q_rad", 7), ("qd_radps", 7), ("q_des_rad", 7), ("tau_joint_nm", 7), ("tau_motor_nm", 7),
                    ("wrench", 24), ("enable", 1), ("brakes", 1), ("mode", 1), ("faults", 1), ("elbow_m", 3),
                    ("wrist_m", 3), ("tool_m", 3))


REFERENCE_DIR = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference"


def reference_patient(name: str) -> str:
    """The patient's TOML as it was when the references were recorded (tests/data/reference/NAME.toml:
    the shipped patients have changed since, e.g. their moment arms on 2026-12-23)."""
    return str(REFERENCE_DIR / f"{name}.toml")


def _sample_row(dev: MockDevice, s) -> np.ndarray:
    w = dev.world
    return np.concatenate([[s.t_s], w.q, w.v, s.angle_motor_rad, s.velocity_motor_radps, s.wrenches_in_sensor.ravel(),
                           [float(s.enable), float(s.brakes_engaged)]])


def recorded_habit(dev: MockDevice, moves: list[Move]) -> list[Move]:
    """The moves with the elbow's swivel the patient chose when the references were recorded:
    eq. 5.24 as printed, atan2(n . (f' x u), f' . u) plus its +-4 degree offset (the mirrored
    angle, corrected since: docs/swivel.md), scripted so that a replay tests the physics and the
    loop, not today's swivel habit."""
    vp = dev.patient
    out = []
    for mv in moves:
        if mv.tool_pose is None:
            out.append(mv)
            continue
        g = mv.tool_pose @ np.linalg.inv(vp.arm.tool0)
        wrist = g[:3, :3] @ vp.arm.wrist0_m + g[:3, 3]
        n = (wrist - vp.arm.shoulder_m) / np.linalg.norm(wrist - vp.arm.shoulder_m)
        u = vp.arm.axes[0] - (vp.arm.axes[0] @ n) * n
        u /= np.linalg.norm(u)
        f = wrist - vp.mouth_m
        f = f - (f @ n) * n
        phi = math.atan2(float(n @ np.cross(f, u)), float(f @ u)) + vp.swivel_rad
        out.append(replace(mv, swivel_rad=phi))
    return out


def mock_reference(patient: str, seconds: float, controller: str, plate_target: int | None) -> dict:
    clock = SimClock()
    dev = MockDevice(reference_patient(patient), clock=clock)
    cfg = dev.cfg
    dec, grav = Decoupler(dev.arm), GravityModel(dev.arm)
    if plate_target is not None:
        face = spec.peg_target(plate_target, cfg.device_height_m, cfg.side)
        axis = -face[:3, 2]  # the peg (the tool's -z) points into the hole
        dev.plates.append(Plate(center=face[:3, 3].copy(), axis=axis))
        pre = spec.peg_target(plate_target, cfg.device_height_m, cfg.side, 0.04)
        deep = spec.peg_target(plate_target, cfg.device_height_m, cfg.side, -0.02)
        moves = [Move(pre, dwell_s=0.2), Move(deep, duration_s=0.8, dwell_s=0.3), Move(pre, duration_s=0.6), Move(None)]
    else:
        moves = [Move(spec.peg_target(1, cfg.device_height_m, cfg.side, 0.03)), Move(None)]
    torques, brakes, states, emg, act = [], [], [], [], []
    n = int(round(seconds * 1000))
    for k in range(n):
        if k == 200:
            dev.perform(recorded_habit(dev, moves))
        clock.advance(0.001)
        s = dev.read()
        b = not s.enable
        tau = dec.motor_torques(grav.torque(dec.joint_angles(s.angle_motor_rad))) if controller == "gravity" \
            else np.zeros(7)
        dev.set_brakes(b)
        dev.write(tau)
        torques.append(tau)
        brakes.append(b)
        emg.append(s.emg_v.sum(axis=0))  # per-ms sums: every sample enters
        if k % RECORD_EVERY == 0:
            states.append(_sample_row(dev, s))
            act.append(dev.patient.activation.copy())
    return {"patient": patient, "seconds": seconds, "torque_motor_nm": np.array(torques), "brakes": np.array(brakes),
            "states": np.array(states), "emg_sum_v": np.array(emg), "activation": np.array(act),
            "record_every": RECORD_EVERY, "plate_target": -1 if plate_target is None else plate_target}


def loop_reference(seconds: float) -> dict:
    from server.realtime.loop import TICK_LAYOUT, LoopConfig, LoopCore, SetMode
    from server.realtime.runners import SimRunner

    clock = SimClock()
    dev = MockDevice(reference_patient("p01_mild"), clock=clock)
    # (the reference was recorded before the automatic tare at each press: off here, as then)
    core = LoopCore(dev.arm, LoopConfig(initial_mode="gravity", auto_tare=False))
    runner = SimRunner(core, dev, clock)
    cfg = dev.cfg
    runner.run(0.2)
    dev.perform(recorded_habit(dev, [Move(spec.peg_target(2, cfg.device_height_m, cfg.side, 0.03), dwell_s=0.5),
                                     Move(None)]))
    rows = []
    schedule = {800: SetMode("hold", {"stiffness": 0.6}), 1600: SetMode("manual", {"gravity_support": 0.8,
                                                                                     "friction_comp": 0.3})}
    for k in range(int(round(seconds * 1000))):
        if k in schedule:
            runner.send(schedule[k])
        runner.step()
        row = runner.latest.copy()
        row[[TICK_LAYOUT.slices[k] for k in ("compute_s", "io_s")]] = 0.0  # wall-clock figures, not results
        rows.append(row)
    return {"rows": np.array(rows), "seconds": seconds}


def in_reference_layout(rows: np.ndarray) -> np.ndarray:
    """Tick rows of today's layout in ``REFERENCE_FIELDS``' order, as the loop reference is stored."""
    from server.realtime.loop import TICK_LAYOUT

    return np.column_stack([rows[:, TICK_LAYOUT.slices[name]] for name, _ in REFERENCE_FIELDS])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="tests/data/reference")
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "mock_p01_peg.npz", **mock_reference("p01_mild", 8.0, "gravity", 3))
    np.savez_compressed(out / "mock_p03_manual.npz", **mock_reference("p03_left_small", 2.5, "manual", None))
    loop = loop_reference(3.0)
    np.savez_compressed(out / "loop_p01_modes.npz", **{**loop, "rows": in_reference_layout(loop["rows"])})
    for f in sorted(out.glob("*.npz")):
        print(f, f.stat().st_size)


if __name__ == "__main__":
    main()
