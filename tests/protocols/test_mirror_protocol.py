"""The bilateral protocol end to end (issue 18, item 4): `exo-clinic protocol run mirror-reach
--device mock-bilateral` on simulated time, its two-arm recording read back, the per-arm work and
the mirror tracking in the summary and the report; a one-arm device refuses the protocol."""

import html
import json
from pathlib import Path

import numpy as np
import pytest

from protocols import metrics, report
from server.storage import reading
from tests.protocols.test_protocol_run_and_report import cli

@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("mirror")
    r = cli("protocol", "run", "mirror-reach", "--device", "mock-bilateral", "--patient", "p01_mild", "--seed", "3",
            "--json", data=d)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_every_mirrored_trial_completes_and_the_summary_has_both_arms_work_and_the_tracking(run):
    m = run["modes"]["mirror"]
    assert m["trials"] == 12 and m["complete"] == 12, run["issues"]  # 6 targets x 2 repetitions, no fault
    got = {k: v for k, v in m["metrics"].items()}
    # the affected hand on the mirrored path, every trial within the 2 cm (p95) and 5 degrees
    # (measured, seed 3: p95 1.61 cm on average, 1.68 at most; the largest single-tick error 2.05 cm; docs/mirror.md)
    assert got["mirror_error_p95_cm"]["n"] == 12 and got["mirror_error_p95_cm"]["max"] < 2.0
    assert got["mirror_swivel_max_deg"]["max"] < 5.0
    # who did the work: each arm's interaction energy, the patient's (positive) and the device's (negative)
    for key in ("energy_pos_j", "energy_neg_j", "other_energy_pos_j", "other_energy_neg_j"):
        assert got[key]["n"] == 12 and np.isfinite(got[key]["mean"]), key
    assert got["other_energy_pos_j"]["mean"] > 1.0  # the unaffected arm led every reach


def test_the_two_arm_recording_reads_back_and_its_report_shows_the_mirror_table(run, tmp_path):
    rec = reading.read(run["run"]["recording"])
    assert rec.complete and rec.tick_layout.sides == ("right", "left")
    assert len(rec.ticks) > 60_000  # about 70 s at 1 kHz, both arms in every row
    d = rec.column("arm_distance_m")
    assert np.nanmin(d) > 0.10  # the arms never came within the safety limit
    assert {e["mode"] for e in rec.events if e.get("kind") == "mode"} == {"mirror"}
    a = metrics.analyse(rec)
    assert all(t.bilateral and t.bilateral["other_side"] == "left" for t in a.trials)
    out = report.write_session_report(a, tmp_path / "report.html")
    text = html.unescape(Path(out["html"]).read_text())
    assert "Mirror therapy (both arms)" in text and "the device's work on the patient" in text


def test_a_one_arm_device_refuses_the_bilateral_protocol(tmp_path):
    r = cli("protocol", "run", "mirror-reach", "--patient", "p01_mild", "--json", data=tmp_path)
    assert r.returncode == 2
    assert "mock-bilateral" in r.stderr and "Traceback" not in r.stderr
