"""Simulated-session benchmark: wall time of a whole clinic session on simulated time.

    python bench/session.py --minutes 10 --json [--no-patient]

The clinic server on the mock device (simulated time, 1 kHz loop, recording on): the patient
reaches to a chapter 4 target every 20 s in gravity mode and rests in between.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import tempfile
import time

from protocols import spec
from server.app.clinic import ClinicServer, ServerConfig
from server.sim import Move


async def run(minutes: float, patient: bool) -> dict:
    cfg = ServerConfig(realtime=False, data_dir=tempfile.mkdtemp(prefix="exo-session-"),
                       device_options={"patient": "p01_mild" if patient else None})
    t0 = time.perf_counter()
    async with ClinicServer(cfg) as srv:
        srv.add_patient(patient_id="BENCH", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3, forearm_m=0.27,
                        device_height_m=0.86)
        srv.select_patient("BENCH")
        srv.set_mode("gravity")
        n = int(minutes * 3)
        for k in range(n):
            if patient:
                srv.device_call("perform", [Move(spec.peg_target(1 + k % 6, 0.86, "right", 0.03)), Move(None)])
            await srv.run_for(20.0, chunk_s=0.5)
        ticks = srv.recorder.ticks
    wall = time.perf_counter() - t0
    return {"simulated_s": minutes * 60, "wall_s": wall, "ticks": ticks, "wall_us_per_tick": wall / ticks * 1e6,
            "speed_vs_real_time": minutes * 60 / wall, "patient": patient}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--no-patient", action="store_true")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    out = asyncio.run(run(a.minutes, not a.no_patient))
    print(json.dumps(out) if a.json else json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
