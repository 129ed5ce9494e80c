"""Chapter 6's experiment on the mock (section 6.2.3, tables 6.2-6.5): per virtual patient, the
training recording and the default fit (accepted), then ``emg-reach``: three targets x two
controllers (joint admittance, EMG + admittance) in random order per repetition; then the same
patient with a badly fitted model (the fit stopped after ``BAD_EVALUATIONS``, accepted as if a
therapist had), which the admittance loop must catch. Per patient and fit: completion time,
positive and negative interaction energy and the hand's path per controller with their 95 %
CIs, the main-effects ANOVA (controller, target) and its p for the controller, beside the
dissertation's subject average. ``exo-clinic experiment emg-reach``; figures in docs/emg.md.
"""

from __future__ import annotations

import asyncio
import tempfile
import time
from pathlib import Path

from controller.errors import InputError
from server.app.emg_fit import fit_emg
from server.app.headless import run_protocol

PATIENTS = ("p01_mild", "p02_moderate", "p03_left_small", "p04_constant_swivel", "p05_elbow_low")
BAD_EVALUATIONS = 60  # a few steps of the default method: far from converged (its held-out R^2 is reported)
MEASURES = {"duration_s": "completion time (s)", "energy_pos_j": "positive energy (J)",
            "energy_neg_j": "negative energy (J)", "path_tip_m": "path length (m)"}
# tables 6.2-6.5, "Subject average": (joint space control, EMG control), mean and 95 % CI
DISSERTATION = {"duration_s": ((5.7477, 0.1432), (5.2321, 0.1281)),
                "energy_pos_j": ((9.8197, 0.3468), (9.8623, 0.3134)),
                "energy_neg_j": ((-0.2774, 0.0605), (-0.3008, 0.0546)),
                "path_tip_m": ((1.454, 0.021), (1.448, 0.018))}
CONTROLLERS = ("joint-admittance", "emg-admittance")


def _session(summary: dict) -> dict:
    """One emg-reach run: per controller and measure mean, CI, n; the controller's ANOVA p."""
    out = {"session_id": summary["run"]["session_id"], "wall_s": round(summary["run"]["wall_s"], 1),
           "unavailable": summary["unavailable_modes"], "issues": summary["issues"], "modes": {}}
    for mode in CONTROLLERS:
        m = summary["modes"].get(mode)
        if m is None:
            continue
        out["modes"][mode] = {"trials": m["trials"], "complete": m["complete"],
                              **{k: m["metrics"].get(k) for k in MEASURES}}
    out["p_controller"] = {k: summary["comparisons"].get(k, {}).get("anova", {}).get("mode", {}).get("p")
                           for k in MEASURES}
    return out


def run_patient(patient: str, data_dir: str | Path, repetitions: int = 25, seed: int = 0,
                evaluations: int | None = None, bad_evaluations: int = BAD_EVALUATIONS) -> dict:
    """The good fit's run and the bad fit's, for one virtual patient, in one store."""
    out = {"patient": patient}
    try:
        return _run_patient(patient, data_dir, repetitions, seed, evaluations, bad_evaluations, out)
    except InputError as e:  # e.g. the training recording's electrode check refused a channel
        return dict(out, refused=str(e))


def _run_patient(patient, data_dir, repetitions, seed, evaluations, bad_evaluations, out) -> dict:
    training = None  # both fits from the one training recording
    for label, evals in (("good", evaluations), ("bad", bad_evaluations)):
        t0 = time.perf_counter()
        fit = fit_emg(data_dir, patient=None if training else patient, session_id=training, seed=seed,
                      max_evaluations=evals, accept=True)
        training = fit["session"]
        summary = asyncio.run(run_protocol("emg-reach", patient, seed, data_dir, repetitions=repetitions))
        ceiling = fit.get("ceiling", {})
        out[label] = {"fit": {"version": fit["version"], "evaluations": fit["evaluations"], "wall_s": fit["wall_s"],
                              "r2_held_out": fit["r2_held_out"], "ceiling": ceiling.get("r2_held_out"),
                              "r2_interaction_held_out": fit["r2_interaction_held_out"],
                              "ceiling_interaction": ceiling.get("r2_interaction_held_out"), "trust": fit["trust"]},
                      **_session(summary), "total_wall_s": round(time.perf_counter() - t0, 1)}
    return out


def run(patients=PATIENTS, repetitions: int = 25, seed: int = 0, evaluations: int | None = None,
        data_dir: str | Path | None = None) -> dict:
    """Every patient in its own store (``data_dir``/``patient``; a temporary folder by default)."""
    with tempfile.TemporaryDirectory(prefix="exo-emg-experiment-") as tmp:
        root = Path(data_dir) if data_dir is not None else Path(tmp)
        results = [run_patient(p, root / p, repetitions, seed, evaluations) for p in patients]
    return {"repetitions": repetitions, "seed": seed, "patients": results,
            "dissertation_subject_average": {k: {"joint-admittance": v[0], "emg-admittance": v[1]}
                                             for k, v in DISSERTATION.items()}}


def _cell(m: dict | None) -> str:
    if not m or m.get("mean") is None:
        return "-"
    return f"{m['mean']:.3f} +- {m['ci95'] or 0:.3f}"


def table(result: dict) -> str:
    """The result as the dissertation's tables: one block per measure, a row per patient and fit."""
    lines = [f"Chapter 6 experiment on the mock: {result['repetitions']} repetitions x 3 targets x 2 controllers, "
             f"seed {result['seed']}"]
    for key, title in MEASURES.items():
        lines.append("")
        lines.append(f"{title:28s} {'joint admittance':>20s} {'EMG + admittance':>20s} {'p (controller)':>15s}")
        for r in result["patients"]:
            if "refused" in r:
                lines.append(f"{r['patient']:28s} not run: {r['refused']}")
                continue
            for label in ("good", "bad"):
                s = r[label]
                p = s["p_controller"].get(key)
                lines.append(f"{r['patient'] + ' (' + label + ' fit)':28s} {_cell(s['modes'].get(CONTROLLERS[0], {}).get(key)):>20s} "
                             f"{_cell(s['modes'].get(CONTROLLERS[1], {}).get(key)):>20s} "
                             f"{'-' if p is None else format(p, '.3g'):>15s}")
        (jm, jc), (em, ec) = DISSERTATION[key]
        lines.append(f"{'dissertation, subject avg':28s} {f'{jm:.3f} +- {jc:.3f}':>20s} {f'{em:.3f} +- {ec:.3f}':>20s}")
    lines.append("")
    for r in result["patients"]:
        for label in ("good", "bad") if "refused" not in r else ():
            f = r[label]["fit"]
            def joints(values):
                return "-" if not values else "/".join(f"{values[j]:.2f}" for j in (0, 1, 3))

            lines.append(f"{r['patient']} {label} fit: {f['evaluations']} evaluations; held-out R^2 joints 1/2/4 "
                         f"{joints(f['r2_held_out'])} (ceiling {joints(f['ceiling'])}), of the sensors' torque "
                         f"{joints(f['r2_interaction_held_out'])} (ceiling {joints(f['ceiling_interaction'])}), "
                         f"trust {joints(f['trust'])}; the run {r[label]['wall_s']} s")
    return "\n".join(lines)
