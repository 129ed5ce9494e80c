"""Chapter 4's experiment on the mock (sections 4.2-4.3, tables 4.2-4.5).

The virtual cohort of table 4.1 (``server/sim/patients/cohort``, ``scripts/make_cohort.py``):
each subject the peg-in-hole's 6 targets x 3 modes (manual, joint space, task space), every
condition once per repetition in an order drawn from the seed (``interleave_modes``), 4
repetitions; subject 4 without manual mode, as in the dissertation (she could not lift the
device: one manual attempt is run and reported). All complete trials pooled, per mode: the
dissertation's measures with mean, 95 % CI and the largest value recorded (table 4.2's "Max" is
the largest sample of any trial, not the largest trial mean), beside the dissertation's; for
each measure the main-effects ANOVA with subject, mode and target as factors, and the modes'
multiple comparison on the model's marginal means (Matlab's anovan and multcompare, section 4.3).

    exo-clinic experiment chapter4 [--subjects 1,2,...] [--repetitions 4] [--targets 1,3] [--json]
"""

from __future__ import annotations

import asyncio
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.errors import InputError
from protocols import metrics, stats
from protocols.spec import load
from server.app.headless import run_protocol
from server.storage import reading

COHORT_DIR = Path(__file__).resolve().parents[1] / "server/sim/patients/cohort"
SUBJECTS = (1, 2, 3, 4, 5, 6)
NO_MANUAL = (4,)  # "unable to lift the device under manual control" (section 4.3)
MODES = ("manual", "joint-admittance", "task-admittance")
SENSORS = ("upper_sensor", "forearm_sensor", "handle_sensor", "tip_sensor", "all")
# the measures: key in TrialMetrics.scalars(), its label, and where "Max" comes from (a per-trial maximum or the value)
MEASURES = {**{f"force_mean_n.{s}": (f"force, {s.split('_')[0]} (N)", f"force_max_n.{s}") for s in SENSORS},
            **{f"torque_mean_nm.{s}": (f"torque, {s.split('_')[0]} (N m)", f"torque_max_nm.{s}") for s in SENSORS},
            "path_tip_m": ("path length, tip (m)", None), "path_elbow_m": ("path length, elbow (m)", None),
            "duration_s": ("completion time (s)", None), "energy_total_j": ("energy, overall (J)", None),
            "energy_neg_j": ("energy, negative (J)", None), "energy_pos_j": ("energy, positive (J)", None),
            "inserted": ("pegs inserted (%)", None), "tip_force_insert_n": ("tip force at insertion (N)", None)}
# tables 4.2-4.5 as printed: per measure, (manual, task space, joint space) of (mean, 95 % CI, max)
_F = {"upper": ((34, 1.41, 127), (12, 1.28, 74), (13, 1.27, 72)), "forearm": ((15, 1.17, 86), (14, 1.07, 87), (15, 1.05, 84)),
      "handle": ((27, 1.01, 91), (16, 0.92, 73), (18, 0.91, 84)), "tip": ((3, 0.19, 49), (2, 0.18, 43), (2, 0.17, 40)),
      "all": ((73, 2.84, 218), (40, 2.59, 209), (44, 2.56, 182))}
_T = {"upper": ((0.81, 0.036, 4.0), (0.59, 0.033, 2.7), (0.60, 0.033, 3.5)),
      "forearm": ((0.66, 0.024, 2.3), (0.65, 0.022, 3.3), (0.63, 0.022, 2.2)),
      "handle": ((1.35, 0.064, 5.2), (1.15, 0.059, 4.6), (1.22, 0.058, 4.8)),
      "tip": ((0.095, 0.013, 2.5), (0.067, 0.012, 1.5), (0.074, 0.012, 1.5)),
      "all": ((2.72, 0.108, 9.8), (2.32, 0.098, 8.8), (2.38, 0.097, 9.6))}
_PRINTED = {**{f"force_mean_n.{k}_sensor" if k != "all" else "force_mean_n.all": v for k, v in _F.items()},
            **{f"torque_mean_nm.{k}_sensor" if k != "all" else "torque_mean_nm.all": v for k, v in _T.items()},
            "path_tip_m": ((1.95, 0.087, None), (1.87, 0.082, None), (2.07, 0.078, None)),
            "path_elbow_m": ((0.82, 0.021, None), (0.81, 0.019, None), (0.76, 0.019, None)),
            "duration_s": ((7.0, 0.33, 19.1), (8.1, 0.31, 14.1), (8.4, 0.30, 17.05)),
            "energy_total_j": ((9.29, 1.11, None), (17.43, 1.01, None), (19.55, 1.04, None)),
            "energy_neg_j": ((-6.92, 0.34, None), (-0.098, 0.33, None), (-0.025, 0.34, None)),
            "energy_pos_j": ((16.21, 1.10, None), (17.52, 0.99, None), (19.81, 1.03, None))}
DISSERTATION = {k: {"manual": dict(zip(("mean", "ci95", "max"), v[0])), "task-admittance": dict(zip(("mean", "ci95", "max"), v[1])),
                    "joint-admittance": dict(zip(("mean", "ci95", "max"), v[2]))} for k, v in _PRINTED.items()}


def subject_file(n: int) -> Path:
    return COHORT_DIR / f"s{n}.toml"


def _protocol(modes, repetitions: int, targets):
    p = load("peg-in-hole")
    kept = tuple(t for t in p.targets if targets is None or t.name in targets)
    if not kept:
        raise InputError("--targets", f"is {targets}", ", ".join(t.name for t in p.targets))
    return dataclasses.replace(p, name="chapter4", modes=tuple(modes), repetitions=repetitions, targets=kept,
                               interleave_modes=True)


def run_subject(n: int, data_dir: Path, repetitions: int = 4, seed: int = 0, targets=None) -> dict:
    """One subject's session (and, for subject 4, her manual attempt): its trials' scalars."""
    modes = [m for m in MODES if not (m == "manual" and n in NO_MANUAL)]
    summary = asyncio.run(run_protocol(_protocol(modes, repetitions, targets), str(subject_file(n)), seed + n,
                                       data_dir / f"s{n}"))
    trials = metrics.analyse(reading.read(summary["run"]["recording"])).trials
    out = {"subject": n, "trials": [dict(t.scalars(), mode=t.mode, target=t.target, status=t.status,
                                         insertion=t.insertion["note"] if t.insertion else None) for t in trials],
           "wall_s": summary["run"]["wall_s"]}
    if n in NO_MANUAL:  # the attempt the dissertation did not record: does the peg reach its hole?
        high = [t.name for t in _protocol(["manual"], 1, None).targets][-1] if targets is None else sorted(targets)[-1]
        s = asyncio.run(run_protocol(_protocol(["manual"], 1, [high]), str(subject_file(n)), seed + n, data_dir / f"s{n}-manual"))
        t = metrics.analyse(reading.read(s["run"]["recording"])).trials
        out["manual_attempt"] = {"target": high, "inserted": bool(t and t[0].insertion and t[0].insertion["inserted"]),
                                 "note": t[0].insertion["note"] if t and t[0].insertion else "no trial"}
    return out


def pooled(subjects: list[dict]) -> dict:
    """Per measure and mode: mean, 95 % CI, the largest value recorded; the ANOVA (subject, mode,
    target) and the modes' multiple comparison on its marginal means."""
    rows = [dict(r, subject=s["subject"]) for s in subjects for r in s["trials"] if r["status"] == "complete"]
    out = {}
    for key, (label, max_key) in MEASURES.items():
        per_mode = {}
        for m in MODES:
            vals = [r[key] for r in rows if r["mode"] == m and r.get(key) is not None]
            c = stats.mean_ci(vals)
            if max_key is not None:
                c["max"] = max((r[max_key] for r in rows if r["mode"] == m and r.get(max_key) is not None), default=None)
            per_mode[m] = c
        use = [r for r in rows if r.get(key) is not None and np.isfinite(r[key])]
        factors = {"subject": [r["subject"] for r in use], "mode": [r["mode"] for r in use], "target": [r["target"] for r in use]}
        vals = [r[key] for r in use]
        cmp = {"anova": stats.anova(vals, factors), "multiple": stats.marginal_comparison(vals, factors, "mode")} \
            if len({r["mode"] for r in use}) >= 2 else {}
        out[key] = {"label": label, "modes": per_mode, "dissertation": DISSERTATION.get(key), **cmp}
    return out


def reduction(result: dict, mode: str, key: str = "force_mean_n.all") -> float | None:
    """How much less of a measure a mode needs than manual, as a fraction of manual's (marginal means)."""
    means = result["measures"][key].get("multiple", {}).get("means", {})
    if "manual" not in means or mode not in means:
        return None
    return 1.0 - means[mode]["mean"] / means["manual"]["mean"]


def paired_reduction(result: dict, mode: str, key: str = "force_mean_n.all") -> float | None:
    """The same reduction on the subjects who have complete trials in both modes only (subject 4
    has no manual trials: the marginal means credit her a manual force she could not exert, her
    admittance level plus manual's effect), from the trials' raw means."""
    mine, manual = [], []
    for s in result["subjects"]:
        done = [t for t in s["trials"] if t["status"] == "complete" and t.get(key) is not None]
        a = [t[key] for t in done if t["mode"] == mode]
        b = [t[key] for t in done if t["mode"] == "manual"]
        if a and b:
            mine += a
            manual += b
    return 1.0 - float(np.mean(mine)) / float(np.mean(manual)) if mine else None


def run(subjects=SUBJECTS, repetitions: int = 4, seed: int = 0, targets=None, data_dir=None) -> dict:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="exo-chapter4-") as tmp:
        root = Path(data_dir) if data_dir is not None else Path(tmp)
        results = [run_subject(n, root, repetitions, seed, targets) for n in subjects]
    out = {"subjects": results, "repetitions": repetitions, "seed": seed, "measures": pooled(results),
           "wall_s": round(time.perf_counter() - t0, 1)}
    out["reduction_vs_manual"] = {m: reduction(out, m) for m in MODES[1:]}
    out["reduction_vs_manual_paired"] = {m: paired_reduction(out, m) for m in MODES[1:]}
    return out


def table(result: dict) -> str:
    """The measures per mode beside the dissertation's, and each comparison, as Markdown."""
    head = "| measure | " + " | ".join(f"{m} (mock)" for m in MODES) + " | " + " | ".join(
        f"{m} (dissertation)" for m in MODES) + " | ANOVA mode p | pairs (marginal means) |"
    lines = [head, "|" + "---|" * (2 * len(MODES) + 3)]

    def cell(c):
        if not c or c.get("mean") is None:
            return "-"
        s = f"{c['mean']:.3g} +- {c['ci95']:.2g}" if c.get("ci95") is not None else f"{c['mean']:.3g}"
        return s + (f" (max {c['max']:.3g})" if c.get("max") is not None else "")

    for key, m in result["measures"].items():
        d = m.get("dissertation") or {}
        p = (m.get("anova") or {}).get("mode", {}).get("p")
        pairs = "; ".join(f"{k}: {v['difference']:+.3g}, p {v['p']:.2g}{' *' if v['significant'] else ''}"
                          for k, v in (m.get("multiple") or {}).get("pairs", {}).items())
        lines.append(f"| {m['label']} | " + " | ".join(cell(m["modes"].get(x)) for x in MODES) + " | "
                     + " | ".join(cell(d.get(x)) for x in MODES) + f" | {'-' if p is None else f'{p:.2g}'} | {pairs} |")
    return "\n".join(lines)
