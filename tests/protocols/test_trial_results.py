"""What the Protocol page shows after each trial (issue 14, item 6) is the report's own measure of
that trial: the runner keeps the trial's ticks while its switch is held and measures them with the
report's function, so its strap force, energy and time equal what the recording gives; the mode's
running mean is the mean of its complete trials; and a protocol runs each mode with the gains the
therapist last applied for it."""

import asyncio

import numpy as np
import pytest

from protocols import metrics
from protocols.runner import RESULT_MEASURES, ProtocolRunner, trial_result
from protocols.spec import load
from server.app.headless import run_protocol
from server.storage import reading


def test_each_trials_figures_are_the_reports(tmp_path):
    summary = asyncio.run(run_protocol("peg-in-hole-short", "p01_mild", 0, tmp_path))
    shown = summary["run"]["trial_results"]
    analysed = metrics.analyse(reading.read(summary["run"]["recording"])).trials
    assert len(shown) == len(analysed) == 4
    assert [r["mode"] for r in shown] == ["manual", "manual", "task-admittance", "task-admittance"]
    for got, t in zip(shown, analysed):
        want = trial_result(t)
        assert (got["mode"], got["target"], got["status"]) == (want["mode"], want["target"], want["status"])
        for k in RESULT_MEASURES:
            assert got[k] == pytest.approx(want[k], rel=1e-9, abs=1e-9), k
        assert 5.0 < got["force_mean_n"] < 80.0 and got["energy_pos_j"] > 0.0 and got["duration_s"] > 3.0
    # task space takes force off the patient, trial by trial, as the report's tables do over a session
    manual = np.mean([r["force_mean_n"] for r in shown[:2]])
    task = np.mean([r["force_mean_n"] for r in shown[2:]])
    assert task < 0.8 * manual, (manual, task)


class _Server:
    """Just what ``ProtocolRunner.mode_means`` and ``_params`` read."""

    def __init__(self):
        self.mode_params = {"task-admittance": {"gain": 0.012}}


def test_the_running_mean_is_over_the_modes_complete_trials_and_the_gains_are_the_therapists():
    runner = ProtocolRunner(_Server(), load("peg-in-hole-short"), 0, 0.86, "right")
    row = {"target": "3", "repetition": 0, "energy_neg_j": -0.1, "duration_s": 8.0}
    runner.results = [dict(row, mode="task-admittance", status="complete", force_mean_n=30.0, energy_pos_j=5.0, energy_j=4.9),
                      dict(row, mode="task-admittance", status="fault", force_mean_n=90.0, energy_pos_j=9.0, energy_j=8.9),
                      dict(row, mode="task-admittance", status="complete", force_mean_n=20.0, energy_pos_j=3.0, energy_j=2.9),
                      dict(row, mode="manual", status="complete", force_mean_n=50.0, energy_pos_j=7.0, energy_j=6.9)]
    means = runner.mode_means("task-admittance")
    assert means["trials"] == 2 and means["force_mean_n"] == pytest.approx(25.0) and means["energy_j"] == pytest.approx(3.9)
    assert runner.mode_means("joint-admittance") is None
    assert runner._params("task-admittance") == {"gain": 0.012} and runner._params("manual") == {}
