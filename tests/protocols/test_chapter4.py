"""Chapter 4's experiment on the virtual cohort of table 4.1 (``exo-clinic experiment chapter4``),
its short version: two subjects, one target, one repetition. The full run's figures are in
docs/admittance.md."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

from protocols import chapter4
from server.sim import config

ROOT = Path(__file__).resolve().parents[2]


def test_the_cohort_is_table_4_1_and_is_what_the_script_writes():
    sys.path.insert(0, str(ROOT / "scripts"))
    import make_cohort

    base = (ROOT / "server/sim/patients/p01_mild.toml").read_text()
    import patient_moment_arms as pma

    arms = pma.fitted_arms()
    for row in make_cohort.TABLE_4_1:
        n, sex, _, height, device_height = row
        path = chapter4.subject_file(n)
        assert path.read_text() == make_cohort.subject_toml(base, row, arms), f"{path} is stale: run scripts/make_cohort.py"
        cfg = config.load(path)
        assert (cfg.height_m, cfg.device_height_m, cfg.side) == (height, device_height, "right")
        assert cfg.comfortable_force_n > 0  # effort-paced: a resisting device slows it
        assert min(cfg.strength[:3]) == (0.25 if n == 4 else 1.0 if sex == "m" else 0.7)
        assert tomllib.loads(path.read_text())["id"] == f"MOCK-C4-S{n}"


def test_the_matched_subject_differs_from_its_cohort_file_only_in_its_segments(tmp_path):
    """scripts/chapter4_matched.py's patient: the device's U and L (table 2.1), all else the subject's."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import chapter4_matched

    own, matched = config.load(chapter4.subject_file(2)), config.load(chapter4_matched.matched_file(2, tmp_path))
    assert (matched.upper_arm_m, matched.forearm_m) == (0.3036, 0.277) and (own.upper_arm_m, own.forearm_m) == (0.32, 0.291)
    a = tomllib.loads(chapter4.subject_file(2).read_text())
    b = tomllib.loads((tmp_path / "s2-matched.toml").read_text())
    a["anthropometry"].pop("upper_arm_m"), a["anthropometry"].pop("forearm_m")
    b["anthropometry"].pop("upper_arm_m"), b["anthropometry"].pop("forearm_m")
    assert b.pop("id") == a.pop("id") + "-MATCHED" and a == b


def test_a_short_run_pools_the_trials_and_compares_the_modes(tmp_path):
    r = subprocess.run([sys.executable, "-m", "clinic_ui.cli", "--data", str(tmp_path / "d"), "experiment", "chapter4",
                        "--subjects", "1,4", "--targets", "3", "--repetitions", "1", "--json"],
                       capture_output=True, text=True, timeout=900, check=False)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    s1, s4 = out["subjects"]
    assert sorted(t["mode"] for t in s1["trials"]) == sorted(chapter4.MODES)
    assert sorted(t["mode"] for t in s4["trials"]) == ["joint-admittance", "task-admittance"]  # no manual for subject 4
    assert all(t["status"] == "complete" for t in s1["trials"] + s4["trials"])
    # subject 4 cannot lift the device in manual mode: her one attempt does not get the peg in
    assert s4["manual_attempt"]["target"] == "3" and not s4["manual_attempt"]["inserted"], s4["manual_attempt"]
    force = out["measures"]["force_mean_n.all"]
    assert set(force["anova"]) == {"residual", "subject", "mode", "target"}
    assert force["dissertation"]["manual"]["mean"] == 73 and force["dissertation"]["task-admittance"]["mean"] == 40
    # the largest force recorded is a sample's, so at least every trial's mean
    for m in chapter4.MODES:
        assert force["modes"][m]["max"] >= force["modes"][m]["mean"]
    means = force["multiple"]["means"]
    assert means["task-admittance"]["mean"] < means["manual"]["mean"]
    assert np.isclose(out["reduction_vs_manual"]["task-admittance"],
                      1 - means["task-admittance"]["mean"] / means["manual"]["mean"])
    # paired: subject 1's trials alone (subject 4 has no manual), from their raw means
    f1 = {m: np.mean([t["force_mean_n.all"] for t in s1["trials"] if t["mode"] == m]) for m in chapter4.MODES}
    assert np.isclose(out["reduction_vs_manual_paired"]["task-admittance"], 1 - f1["task-admittance"] / f1["manual"])
    assert "| force, all (N) |" in chapter4.table(out)
