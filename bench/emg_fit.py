"""The per-patient EMG fit (section 6.2.2) on the mock's patients: the default against the baselines.

    python bench/emg_fit.py --json [--patients p01_mild,p02_moderate] [--baselines p01_mild]
                            [--evaluations 6000] [--baseline-evaluations 60000]

Per patient: the emg-training protocol recorded on the mock, then the default fit (``lbfgs``, a
gradient method): its wall time, evaluations, held-out R^2 per joint and, beside it, the ceiling
(the patient's own muscles from the same EMG, ``server.app.emg_fit.ceiling``) and the ratio on
joints 1, 2 and 4. On the baseline patients the dissertation's genetic algorithm and simulated
annealing run too, each with ``--baseline-evaluations``, and CMA-ES with the default's budget;
``default_evaluations_to_better_baseline`` is how many of the default's evaluations reached the
better baseline's final cost (the acceptance: at most a tenth of the baselines').
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.emg import fitting  # noqa: E402
from server.app import emg_fit  # noqa: E402

JOINTS = [0, 1, 3]


def _row(r: fitting.FitResult) -> dict:
    return {"wall_s": round(r.wall_s, 1), "evaluations": r.evaluations, "cost": round(r.cost, 1), "valid": r.valid,
            "r2_held_out": [round(float(v), 3) for v in r.r2_held_out]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--patients", default="p01_mild,p02_moderate,p03_left_small,p04_constant_swivel,p05_elbow_low")
    p.add_argument("--baselines", default="p01_mild", help="patients on which the baselines run too ('' for none)")
    p.add_argument("--evaluations", type=int, default=fitting.DEFAULT_EVALUATIONS["lbfgs"])
    p.add_argument("--baseline-evaluations", type=int, default=fitting.DEFAULT_EVALUATIONS["ga"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    out = {"threads": fitting.workers(), "fit_rate_hz": fitting.FIT_RATE_HZ, "bisections": fitting.FIT_BISECTIONS,
           "patients": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for patient in [x for x in args.patients.split(",") if x]:
            session = emg_fit.record_training(tmp, patient, args.seed)
            data, _, truth = emg_fit.training_data(tmp, session)
            default = fitting.fit(data, "lbfgs", args.seed, max_evaluations=args.evaluations)
            ceiling = emg_fit.ceiling(data, truth)["r2_held_out"]
            row = {"samples": int(len(data.t_s)), "lbfgs": _row(default), "ceiling_r2_held_out": ceiling,
                   "ratio_to_ceiling": [round(default.r2_held_out[j] / ceiling[j], 3) for j in JOINTS]}
            if patient in args.baselines.split(","):
                row["cma"] = _row(fitting.fit(data, "cma", args.seed, max_evaluations=args.evaluations))
                finals = {}
                for method in ("ga", "anneal"):
                    r = fitting.fit(data, method, args.seed, max_evaluations=args.baseline_evaluations)
                    row[method] = _row(r)
                    finals[method] = r.cost
                better = min(finals.values())
                reached = next((e for e, c in default.history if c <= better), None)
                row["better_baseline_cost"] = round(better, 1)
                row["default_evaluations_to_better_baseline"] = reached
            out["patients"][patient] = row
            if not args.json:
                print(patient, json.dumps(row), flush=True)
    print(json.dumps(out) if args.json else "")


if __name__ == "__main__":
    main()
