"""Chapter 6's experiment, short (``exo-clinic experiment emg-reach``; the full run's figures are in
docs/emg.md): on an effort-paced patient, a good and a poor fit, each followed by the emg-reach
protocol, every condition run in both controllers, the tables beside the dissertation's."""

import json
import subprocess
import sys
from pathlib import Path

from protocols import emg_experiment as E

ROOT = Path(__file__).resolve().parents[2]
EVALUATIONS = 1500  # the good fit's budget


def test_the_short_experiment_runs_both_fits_and_both_controllers_and_prints_the_tables(tmp_path):
    r = subprocess.run([sys.executable, "-m", "clinic_ui.cli", "experiment", "emg-reach", "--patients",
                        "p04_constant_swivel", "--repetitions", "2", "--evaluations", str(EVALUATIONS), "--out",
                        str(tmp_path / "x"), "--json"], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(r.stdout.strip().splitlines()[-1])
    (p,) = result["patients"]
    assert p["patient"] == "p04_constant_swivel" and "refused" not in p, p
    for label in ("good", "bad"):
        s = p[label]
        assert s["unavailable"] == [] and s["issues"] == [], s
        for mode in E.CONTROLLERS:  # 3 targets x 2 repetitions, all completed
            m = s["modes"][mode]
            assert (m["trials"], m["complete"]) == (6, 6), (label, mode, m)
            assert all(m[k]["n"] == 6 for k in E.MEASURES)
        assert all(s["p_controller"][k] is not None for k in E.MEASURES)
        assert (tmp_path / "x" / "p04_constant_swivel" / "clinic.db").is_file()  # --out keeps the store
    good, bad = p["good"]["fit"], p["bad"]["fit"]
    # the good fit within its budget (one gradient past it at most). L-BFGS-B may converge first:
    # 1301 measured in the full suite after the straps' per-axis change, which reorders the mock's
    # arithmetic. The bad fit is a few steps of the same method.
    assert 0.5 * EVALUATIONS < good["evaluations"] <= EVALUATIONS + 10 and bad["evaluations"] < 200, \
        (good["evaluations"], bad["evaluations"])
    scored = (0, 1, 3)
    assert sum(good["r2_held_out"][j] for j in scored) > sum(bad["r2_held_out"][j] for j in scored)
    # the mode's trust per joint is the R^2 against the sensors' torque, clipped to [0, 1]
    for fit in (good, bad):
        assert fit["trust"] == [min(max(v, 0.0), 1.0) for v in fit["r2_interaction_held_out"]]
    text = E.table(result)
    for title in E.MEASURES.values():
        assert title in text
    assert "dissertation, subject avg" in text and "p04_constant_swivel (good fit)" in text
