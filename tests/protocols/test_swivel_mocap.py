"""Chapter 5's swivel experiment on the real recordings (``exo-clinic experiment swivel-mocap``):
the figures docs/swivel.md reports, within the tolerances that say what they mean."""

import json
import subprocess
import sys

from protocols import swivel_mocap as X


def test_the_real_motion_experiment_gives_the_documented_figures():
    result = json.loads(subprocess.run([sys.executable, "-m", "clinic_ui.cli", "experiment", "swivel-mocap", "--json"],
                                       capture_output=True, text=True, check=True, timeout=120).stdout)
    rows = {r["trial"].split(" (")[0].split(",")[0] + ("/drink" if "drink (" in r["trial"] else ""): r
            for r in result["trials"]}
    assert set(rows) == {"CMU 137_26", "CMU 137_26/drink", "pyomeca box lift"}

    def mean(trial, name):
        return next(v["mean_deg"] for k, v in rows[trial]["held_out"].items() if k.startswith(name))

    # during the drink the hypothesis holds about as well as in table 5.1, given a mouth point ...
    assert mean("CMU 137_26/drink", "mouth rule fitted in-sample") < 8.0
    # ... which the first fifth (the hand rising from walking) does not pin down
    assert mean("CMU 137_26/drink", "mouth rule") > 20.0
    # a two-handed box lift is not a reach to the mouth, whatever the mouth point
    assert mean("pyomeca box lift", "mouth rule fitted in-sample") > 15.0
    # the per-patient predictor beats both baselines where the calibration covers the motion's kind
    for trial in ("CMU 137_26", "pyomeca box lift"):
        assert mean(trial, "per-patient") < min(mean(trial, "mouth rule"), mean(trial, "constant"))
    for r in rows.values():
        assert r["calibration_frames"] == r["frames"] // 5


def test_the_table_has_a_row_per_trial():
    text = X.table({"dissertation_mean_deg": 3.781, "trials": [
        {"trial": "t", "frames": 10, "calibration_frames": 2, "calibration_s": 0.1,
         "held_out": {k: {"mean_deg": 1.0, "max_deg": 2.0} for k in
                      ("mouth rule", "constant", "per-patient (constant)", "elbow low + offset",
                       "mouth rule fitted in-sample")}}]})
    assert "| t | 10 (2, 0.1 s) | 1.0 / 2 | 1.0 / 2 | 1.0 / 2 (constant) | 1.0 / 2 | 1.0 / 2 |" in text
