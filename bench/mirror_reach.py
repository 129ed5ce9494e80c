"""Mirror therapy's tracking and strap forces on the two-arm mock, in simulated time: the
unaffected arm reaches chapter 4's targets 1-4 and back, the mirror mode moves the affected arm.

    python bench/mirror_reach.py --json [--patient p01_mild] [--stiffness 1.0] [--limit 50]
                                 [--passive] [--targets 1,2,3,4] [--protocol peg-in-hole]

Per target: ``protocols.mirror_metrics.tracking`` (the affected hand's distance from the mirrored
hand and the swivel's from the mirrored swivel once it has caught up, the largest strap force),
the arms' smallest link distance, and any fault. ``--passive``: the affected arm
does not try the mirrored move (its switch follows the other's)."""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from controller.trial import Move  # noqa: E402
from protocols.mirror_metrics import tracking  # noqa: E402
from protocols.spec import load as load_protocol  # noqa: E402
from server.realtime.loop import LoopConfig, LoopCore, SetMode  # noqa: E402
from server.realtime.runners import SimRunner  # noqa: E402
from server.sim.bilateral import BilateralMock  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--patient", default="p01_mild")
    p.add_argument("--stiffness", type=float, default=None)
    p.add_argument("--limit", type=float, default=None, help="strap force limit (N)")
    p.add_argument("--passive", action="store_true")
    p.add_argument("--targets", default="1,2,3,4")
    p.add_argument("--protocol", default="peg-in-hole", help="whose targets (peg-in-hole, mirror-reach)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    dev = BilateralMock(a.patient, affected_tries=not a.passive)
    core = LoopCore(dev.arms, LoopConfig(affected_side=dev.affected_side, shoulder_width_m=dev.shoulder_width_m))
    runner = SimRunner(core, dev, dev.clock)
    params = {k: v for k, v in (("stiffness", a.stiffness), ("strap_force_limit", a.limit)) if v is not None}
    runner.send(SetMode("mirror", params))
    runner.run(0.5)
    runner.drain()
    peg = load_protocol(a.protocol)
    out = {"patient": a.patient, "passive": a.passive, "params": core.params, "targets": {}}
    for name in a.targets.split(","):
        end = dev.perform([Move(peg.target(name).pose(0.86, dev.unaffected_side), dwell_s=0.3), Move(None)])
        runner.run(end - dev.clock.now() + 0.5)
        rows, _, events = runner.drain()
        fig = tracking(rows, core.layout.slices, dev.affected_side, dev.unaffected_side)
        fig["arm_distance_min_m"] = round(float(np.nanmin(rows[:, core.layout.slices["arm_distance_m"]])), 3)
        fig["faults"] = [f"{e.get('arm')}: {e['code']}" for e in events if e["kind"] == "fault"]
        out["targets"][name] = fig
    print(json.dumps(out) if a.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
