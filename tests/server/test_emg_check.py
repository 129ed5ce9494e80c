"""The electrode check before EMG is used (section 6.1.1; issue 16's acceptance): a bad channel is
found per channel before a fit or a session, and the emg-admittance mode refuses to start on it
with the channel named; good electrodes let it start."""

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest

from controller.emg.mode import default_model
from controller.errors import InputError
from server.sim.config import PATIENTS_DIR

MODEL = {"emg_model": default_model()}


def _patient_with_triceps_off(tmp_path) -> Path:
    """p01 with its triceps electrode half off: 200 kOhm (a good one is below 10 kOhm)."""
    text = (PATIENTS_DIR / "p01_mild.toml").read_text()
    head, tail = text.split("[muscles.triceps]", 1)
    body, rest = tail.split("\n[", 1)
    body = "\n".join("electrode_impedance_kohm = 200" if line.startswith("electrode_impedance_kohm") else line
                     for line in body.splitlines())
    path = tmp_path / "p01_triceps_off.toml"
    path.write_text(head + "[muscles.triceps]" + body + "\n[" + rest)
    return path


def _start_emg_mode(tmp_path, patient) -> None:
    from server.app.clinic import ClinicServer, ServerConfig

    async def session():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path / "d",
                                             device_options={"patient": str(patient)})) as s:
            s.add_patient(patient_id="P-E", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.295,
                          forearm_m=0.27, device_height_m=0.86)
            s.select_patient("P-E")
            await s.run_for(3.5)  # the EMG streams (the patient at rest)
            s.set_mode("emg-admittance", data=MODEL)
            await s.run_for(0.2)
            return s.runner.core.mode.name

    return asyncio.run(session())


def test_the_emg_mode_refuses_a_bad_electrode_by_name_and_starts_on_good_ones(tmp_path):
    with pytest.raises(InputError, match=r"EMG: channel triceps: mains hum \d+ times the other channels'"):
        _start_emg_mode(tmp_path, _patient_with_triceps_off(tmp_path))
    assert _start_emg_mode(tmp_path / "good", PATIENTS_DIR / "p01_mild.toml") == "emg-admittance"


def test_the_fit_refuses_a_bad_electrode_by_name(tmp_path):
    r = subprocess.run([sys.executable, "-m", "clinic_ui.cli", "--data", str(tmp_path / "d"), "emg", "fit",
                        "--patient", str(_patient_with_triceps_off(tmp_path)), "--evaluations", "10"],
                       capture_output=True, text=True, timeout=600, check=False)
    assert r.returncode == 2 and "channel triceps: " in r.stderr and "hum" in r.stderr and "Traceback" not in r.stderr
    assert "channel biceps" not in r.stderr  # only the bad one is named
