"""Chapter 5's experiment (``swivel-reach``: RP -> T1/T2/T3 -> RP, task-admittance against
swivel-admittance), its short version: one repetition for the mouth-rule patient, on the
dissertation's task law (eq. 4.6's sum at k_i 0.015: ``--param statics=0 --param gain=0.015``), which
chapter 5 added swivel support to. The full run (20 repetitions, p01 and p04, with and without a
fitted predictor, and at the default task law, where swivel support saves nothing) is in docs/swivel.md."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_swivel_support_lowers_the_mouth_rule_patients_task_energy(tmp_path):
    """The task's positive interaction energy (the sum of its three reaches) is lower with swivel
    support for a patient whose elbow follows the mouth rule along its reaches (20 repetitions:
    -1.2 %, p 0.008, -4.3 % before the task modes damped joint 5; one here: 68.40 -> 67.69 J, -1.0 %), with no fault and both modes in the report's ANOVA."""
    spec = (ROOT / "protocols" / "builtin" / "swivel-reach.toml").read_text()
    assert "hand_free = true" in spec  # the patient's own hand: its habit, not the plate, sets the elbow
    path = tmp_path / "swivel-short.toml"
    path.write_text(spec.replace("repetitions = 20", "repetitions = 1").replace('name = "swivel-reach"',
                                                                              'name = "swivel-short"'))
    r = subprocess.run([sys.executable, "-m", "clinic_ui.cli", "--data", str(tmp_path / "d"), "protocol", "run",
                        str(path), "--patient", "p01_mild", "--seed", "5", "--param", "statics=0", "--param", "gain=0.015", "--json"],
                       capture_output=True, text=True, timeout=900, check=False)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["issues"] == [], out["issues"]
    assert all(out["run"]["mode_params"][m]["statics"] == 0.0 for m in ("task-admittance", "swivel-admittance"))
    trials = out["run"]["trial_results"]
    assert len(trials) == 6 and all(t["status"] == "complete" for t in trials)
    task = {m: sum(t["energy_pos_j"] for t in trials if t["mode"] == m) for m in ("task-admittance", "swivel-admittance")}
    print(task)
    assert task["swivel-admittance"] < task["task-admittance"]
    anova = out["comparisons"]["energy_pos_j"]["anova"]
    assert {"mode", "target"} <= set(anova)
    # the report's task energy: the repetition's three reaches summed, per mode
    tasks = out["tasks"]["modes"]
    for m, total in task.items():
        assert tasks[m]["energy_pos_j"]["n"] == 1 and abs(tasks[m]["energy_pos_j"]["mean"] - total) < 1e-9
        assert tasks[m]["energy_total_j"]["mean"] < tasks[m]["energy_pos_j"]["mean"]  # the negative part counted
