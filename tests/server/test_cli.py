"""The exo-clinic command line: JSON output, exit codes, help."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cli(*args, data=None):
    cmd = [sys.executable, "-m", "server.app.cli"] + (["--data", str(data)] if data else []) + list(args)
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT),
                          timeout=120)


def test_patient_add_list_show(tmp_path):
    r = cli("patient", "add", "P-CLI", "--side", "left", "--height", "1.70", "--mass", "65", "--upper-arm", "0.29",
            "--forearm", "0.26", "--device-height", "0.82", "--json", data=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[-1])["side"] == "left"
    r = cli("patient", "add", "P-CLI", "--side", "left", "--height", "1.70", "--mass", "65", "--upper-arm", "0.29",
            "--forearm", "0.26", "--device-height", "0.82", data=tmp_path)
    assert r.returncode == 2 and "already exists" in r.stderr
    r = cli("patient", "add", "P-2", "--side", "right", "--height", "7", "--mass", "65", "--upper-arm", "0.29",
            "--forearm", "0.26", "--device-height", "0.82", data=tmp_path)
    assert r.returncode == 2 and "height_m" in r.stderr and "1 .. 2.3 m" in r.stderr
    r = cli("patient", "add", "P-3", "--side", "right", "--height", "1.7", "--mass", "65", "--upper-arm", "0.29",
            "--forearm", "0.26", "--device-height", "0.82", "--notes", "n" * 2001, data=tmp_path)
    assert r.returncode == 2 and "notes: is 2,001 characters long; allowed: at most 2,000 characters" in r.stderr
    r = cli("patient", "list", "--json", data=tmp_path)
    assert [p["id"] for p in json.loads(r.stdout.splitlines()[-1])["patients"]] == ["P-CLI"]
    r = cli("patient", "show", "P-CLI", "--json", data=tmp_path)
    assert r.returncode == 0 and json.loads(r.stdout.splitlines()[-1])["sessions"] == []
    r = cli("patient", "show", "NOBODY", data=tmp_path)
    assert r.returncode == 2 and "not in the store" in r.stderr


def test_recording_info_and_recover(tmp_path):
    import asyncio

    from server.app.clinic import ClinicServer, ServerConfig

    async def session():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path, device_options={"patient": None})) as s:
            s.add_patient(patient_id="P-R", side="right", height_m=1.7, mass_kg=70, upper_arm_m=0.3, forearm_m=0.27,
                          device_height_m=0.86)
            s.select_patient("P-R")
            await s.run_for(1.0)
            return s.recorder.path

    path = asyncio.run(session())
    r = cli("recording", "info", str(path), "--json")
    info = json.loads(r.stdout.splitlines()[-1])
    assert r.returncode == 0 and info["complete"] and info["ticks"] == 1000
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    r = cli("recording", "info", str(cut))
    assert r.returncode == 1 and "CUT SHORT" in r.stdout
    r = cli("recording", "recover", str(cut), str(tmp_path / "fixed.mcap"), "--json")
    assert r.returncode == 0 and json.loads(r.stdout.splitlines()[-1])["messages"] > 0
    r = cli("recording", "info", str(tmp_path / "fixed.mcap"))
    assert r.returncode == 0
    r = cli("recording", "info", str(tmp_path / "missing.mcap"))
    assert r.returncode == 2 and "is not a file" in r.stderr


@pytest.mark.parametrize("args", [("--help",), ("serve", "--help"), ("patient", "add", "--help"),
                                  ("patient", "list", "--help"), ("recording", "recover", "--help")])
def test_every_command_has_help(args):
    r = cli(*args)
    assert r.returncode == 0 and "usage:" in r.stdout


def test_bad_usage_exits_2():
    assert cli("patient", "add").returncode == 2
    assert cli("fly").returncode == 2


def test_no_traceback_reaches_a_user(tmp_path):
    """Issue 17, item 3: a data folder that cannot be made is said in one line (it was a
    traceback); an unexpected error is one line too, its traceback kept in DATA/logs."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    r = cli("patient", "list", data=blocker / "data")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("error: ") and "Not a directory" in r.stderr and len(r.stderr.splitlines()) == 1
