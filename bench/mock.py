"""Mock device benchmark: wall-time cost of one simulated millisecond.

    python bench/mock.py --json [--seconds 10]

Three cases, each stepped at 1 kHz on simulated time through ``read()``/``write()`` as the
hardware loop does: the device alone falling with the motors off; the device with patient p01
resting (brakes on); and p01 reaching to chapter 4's target 1 with gravity compensation on.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from controller.decoupling import Decoupler
from controller.gravity import GravityModel
from protocols import spec
from server.devices.clock import SimClock
from server.sim import MockDevice, Move


def cost_us(dev: MockDevice, clock: SimClock, seconds: float, torque=None) -> float:
    n = int(seconds * 1000)
    t0 = time.perf_counter()
    for _ in range(n):
        clock.advance(0.001)
        s = dev.read()
        if torque is not None:
            dev.write(torque(s))
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args()
    out = {"simulated_s_per_case": args.seconds}

    clock = SimClock()
    dev = MockDevice(patient=None, clock=clock, start_q=np.radians([70, 30, 40, 60, 20, 10, 10]))
    dev.set_brakes(False)
    out["device_alone_falling_us_per_sim_ms"] = cost_us(dev, clock, args.seconds)

    clock = SimClock()
    dev = MockDevice("p01_mild", clock=clock)
    out["with_patient_resting_us_per_sim_ms"] = cost_us(dev, clock, args.seconds)

    clock = SimClock()
    dev = MockDevice("p01_mild", clock=clock)
    dec, grav = Decoupler(dev.arm), GravityModel(dev.arm)
    dev.perform([Move(spec.peg_target(1, dev.cfg.device_height_m, dev.cfg.side, 0.03)), Move(None)])

    def gravity_on(s):
        dev.set_brakes(not s.enable)
        return dec.motor_torques(grav.torque(dec.joint_angles(s.angle_motor_rad)))

    out["with_patient_reaching_us_per_sim_ms"] = cost_us(dev, clock, args.seconds, gravity_on)
    out["realtime_factor_reaching"] = 1000.0 / out["with_patient_reaching_us_per_sim_ms"]
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:40s} {v:.4g}")


if __name__ == "__main__":
    main()
