"""One chapter 4 cohort subject run again with the device's segment lengths (U 0.3036, L 0.277 m),
everything else in its file unchanged (its muscles' moment arms too): how much of the strap force
that admittance leaves is the patient's segments not matching the device's (docs/admittance.md,
"Why task space takes less force off than joint space").

    python scripts/chapter4_matched.py N [--repetitions 4] [--seed 0] [--own]

The seed is chapter 4's (``seed + N``, as ``exo-clinic experiment chapter4``); ``--own`` runs the
subject's own file instead, for the comparison. Prints one JSON line: the complete trials, each
mode's mean aggregate strap force and per sensor, the reduction against manual, pegs inserted.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import tempfile
from pathlib import Path

import numpy as np

from controller import model
from protocols import chapter4 as C, metrics
from server.app.headless import run_protocol
from server.storage import reading


def matched_file(n: int, folder: Path) -> Path:
    """Subject ``n``'s file with the device's upper arm and forearm (and its own id)."""
    text = C.subject_file(n).read_text()
    U = round(float(np.linalg.norm(np.subtract(model.ELBOW0_M, model.SHOULDER_M))), 4)  # table 2.1: 0.3036
    L = round(float(np.linalg.norm(np.subtract(model.WRIST0_M, model.ELBOW0_M))), 4)  # 0.277
    text = re.sub(r"(?m)^upper_arm_m = [0-9.]+", f"upper_arm_m = {U}", text)
    text = re.sub(r"(?m)^forearm_m = [0-9.]+", f"forearm_m = {L}", text)
    text = re.sub(r'(?m)^id = "([^"]+)"', r'id = "\1-MATCHED"', text)
    path = folder / f"s{n}-matched.toml"
    path.write_text(text)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("n", type=int, choices=C.SUBJECTS)
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--own", action="store_true", help="the subject's own segments (the cohort's run)")
    a = ap.parse_args()
    modes = [m for m in C.MODES if not (m == "manual" and a.n in C.NO_MANUAL)]
    with tempfile.TemporaryDirectory(prefix="exo-matched-") as tmp:
        f = C.subject_file(a.n) if a.own else matched_file(a.n, Path(tmp))
        s = asyncio.run(run_protocol(C._protocol(modes, a.repetitions, None), str(f), a.seed + a.n, Path(tmp) / "d"))
        trials = metrics.analyse(reading.read(s["run"]["recording"])).trials
    done = [t for t in trials if t.status == "complete"]

    def mean(mode, key):
        v = [t.scalars()[key] for t in done if t.mode == mode]
        return round(float(np.mean(v)), 2) if v else None

    force = {m: mean(m, "force_mean_n.all") for m in modes}
    out = {"subject": a.n, "segments": "own" if a.own else "device's", "complete": len(done), "trials": len(trials),
           "faults": [(t.mode, t.target) for t in trials if t.status == "fault"], "force_all_n": force,
           "force_n": {k: {m: mean(m, f"force_mean_n.{k}") for m in modes}
                       for k in ("upper_sensor", "forearm_sensor", "handle_sensor")},
           "reduction": {m: round(1 - force[m] / force["manual"], 3) for m in modes[1:]} if "manual" in force else None,
           "inserted": {m: sum(bool(t.insertion and t.insertion["inserted"]) for t in done if t.mode == m) for m in modes}}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
