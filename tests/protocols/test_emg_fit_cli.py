"""The per-patient EMG fit from the command line on the mock (``exo-clinic emg fit``, section 6.2.2):
the training protocol recorded, the channels checked, the fit stored with its held-out score,
beside what the patient's own muscles reach from the same EMG (the ceiling); and the electrode
check (``exo-clinic emg check``) on the same session."""

import json
import subprocess
import sys

from pathlib import Path

import numpy as np

from controller.emg.mode import N_PACKED
from server.storage.store import Store

ROOT = Path(__file__).resolve().parents[2]

EVALUATIONS = 1500  # a short fit (the bench runs the default 6,000: docs/emg.md)


def _cli(*args, data):
    return subprocess.run([sys.executable, "-m", "clinic_ui.cli", "--data", str(data), *args], capture_output=True,
                          text=True, timeout=900, check=False)


def test_a_mock_patient_is_fitted_from_its_training_recording_and_stored(tmp_path):
    data = tmp_path / "d"
    r = _cli("emg", "fit", "--device", "mock", "--patient", "p01_mild", "--seed", "0",
             "--evaluations", str(EVALUATIONS), "--accept", "--json", data=data)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["method"] == "lbfgs" and out["valid"]  # the default
    # within the budget (one gradient past it at most); L-BFGS-B may converge first (measured 1441 of 1500)
    assert 0.5 * EVALUATIONS < out["evaluations"] <= EVALUATIONS + 10, out["evaluations"]
    held, ceiling = np.array(out["r2_held_out"]), np.array(out["ceiling"]["r2_held_out"])
    # the shoulder's joints 1-2 and the elbow: a short fit reaches most of the ceiling (the full
    # fit's 95 % is the bench's figure); the patient's own muscles explain most of the torque (the
    # elbow's least: 0.69, its "other muscles" make no EMG, as a person's brachialis is not recorded)
    assert np.all(ceiling[[0, 1, 3]] > 0.6), ceiling
    assert np.all(held[[0, 1, 3]] > 0.85 * ceiling[[0, 1, 3]]), (held, ceiling)
    assert abs(out["score"] - held[[0, 1, 3]].mean()) < 1e-3
    assert 0.6 < out["gravity_moments_kg_m"][0] < 0.9 and 0.2 < out["gravity_moments_kg_m"][1] < 0.35
    store = Store(data / "clinic.db")
    try:
        fits = store.fits("MOCK-P01", "emg")
    finally:
        store.close()
    assert [f["version"] for f in fits] == [out["version"]] and fits[0]["source_session"] == out["session"]
    assert fits[0]["accepted"] and len(fits[0]["params"]["packed"]) == N_PACKED
    assert set(fits[0]["params"]["params"]) == {"biceps", "triceps", "pect_sternal", "pect_clavicular",
                                                "delt_clavicular", "delt_acromial", "delt_scapular"}
    # the same session's electrodes pass the check, each channel named
    r = _cli("emg", "check", str(out["session"]), "--json", data=data)
    assert r.returncode == 0, r.stderr
    channels = json.loads(r.stdout.strip().splitlines()[-1])["channels"]
    assert [c["channel"] for c in channels][:2] == ["biceps", "triceps"] and all(c["ok"] for c in channels)
    # a session that is not there is the user's error, said plainly
    r = _cli("emg", "fit", "--session", "99", data=data)
    assert r.returncode == 2 and "session" in r.stderr and "Traceback" not in r.stderr


def _short_reach(tmp_path, repetitions=1):
    spec = (ROOT / "protocols" / "builtin" / "emg-reach.toml").read_text()
    path = tmp_path / "emg-reach-short.toml"
    path.write_text(spec.replace("repetitions = 25", f"repetitions = {repetitions}").replace(
        'name = "emg-reach"', 'name = "emg-reach-short"'))
    return path


def test_the_emg_mode_runs_the_reaches_with_an_accepted_fit_and_is_refused_without(tmp_path):
    data = tmp_path / "d"
    r = _cli("protocol", "run", str(_short_reach(tmp_path)), "--patient", "p01_mild", "--json", data=data)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["unavailable_modes"] == ["emg-admittance"] and list(s["modes"]) == ["joint-admittance"]
    assert any("emg-admittance was not run" in i and "no accepted 'emg' fit" in i for i in s["issues"]), s["issues"]
    r = _cli("emg", "fit", "--patient", "p01_mild", "--evaluations", "300", "--accept", data=data)
    assert r.returncode == 0, r.stderr
    r = _cli("protocol", "run", str(_short_reach(tmp_path)), "--patient", "p01_mild", "--json", data=data)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["unavailable_modes"] == [] and set(s["modes"]) == {"joint-admittance", "emg-admittance"}
    for mode, m in s["modes"].items():
        assert m["trials"] == 3 and m["complete"] == 3, (mode, s["issues"])
