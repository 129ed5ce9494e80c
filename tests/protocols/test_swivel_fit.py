"""The patient's swivel calibrated from a recorded session (``exo-clinic fit swivel``), stored with
its score, and driving the swivel-admittance mode (chapter 5)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from controller import modes as M
from controller.swivel import Predictor
from server.storage.store import Store

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args, data):
    return subprocess.run([sys.executable, "-m", "clinic_ui.cli", "--data", str(data), *args], capture_output=True,
                          text=True, timeout=600, check=False)


def test_a_session_of_reaches_calibrates_the_swivel_and_the_mode_takes_the_fit(tmp_path):
    spec = (ROOT / "protocols" / "builtin" / "swivel-reach.toml").read_text()
    spec = spec.replace("repetitions = 20", "repetitions = 1").replace(
        'modes = ["task-admittance", "swivel-admittance"]', 'modes = ["task-admittance"]').replace(
        'name = "swivel-reach"', 'name = "swivel-calibration"')
    path = tmp_path / "calibration.toml"
    path.write_text(spec)
    data = tmp_path / "d"
    r = _cli("protocol", "run", str(path), "--patient", "p01_mild", "--json", data=data)
    assert r.returncode == 0, r.stderr
    session = json.loads(r.stdout.strip().splitlines()[-1])["session"]["session_id"]
    r = _cli("fit", "swivel", str(session), "--accept", "--json", data=data)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    # the mock's three reaches give 9-17 deg cross-validated (docs/swivel.md); a fit in the wrong frame
    # or with a sign slipped is off by far more (the other side of the line: ~170 deg)
    assert out["accepted"] and out["poses"] > 100 and np.isfinite(out["score_deg"]) and out["score_deg"] < 25.0
    store = Store(data / "clinic.db")
    try:
        fit = store.accepted_fit("MOCK-P01", "mouth")
    finally:
        store.close()
    assert fit["source_session"] == session and abs(fit["score"] - np.radians(out["score_deg"])) < 1e-3
    p = Predictor.from_dict(fit["params"]["predictor"])
    assert np.array_equal(p.packed(), np.array(fit["params"]["packed"]))
    mode = M.get("swivel-admittance")
    checked = mode.check_data({"swivel_model": fit["params"]["packed"]})  # what the server passes the mode
    assert checked["swivel_model"].shape == (19,)
    from tests.protocols.test_admittance_modes import _trial

    trial = _trial("swivel-admittance", data={"swivel_model": fit["params"]["packed"]})  # guided by the fit
    assert not trial["faults"], trial["faults"]
    assert trial["closest_m"] < 0.1
    # and a bad session is refused with the reason, not a traceback
    r = _cli("fit", "swivel", "99", data=data)
    assert r.returncode == 2 and "session" in r.stderr and "Traceback" not in r.stderr
