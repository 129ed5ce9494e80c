"""A recording decodes with no knowledge of the process that wrote it (its row layout, arms and
mode index -> name map are in the file), a recording from before the per-arm layout still opens
(tests/data/recording_before_per_arm_layout.mcap, written by the code of 2026-12-17), and a
mode's array parameters travel from the patient's fits in the store to the loop."""

import asyncio
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from controller import modes as M
from server.app.clinic import ClinicServer, ServerConfig
from server.storage import reading

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
OLD = os.path.join(ROOT, "tests", "data", "recording_before_per_arm_layout.mcap")


def _session(tmp_path, steps):
    """A simulated session through ``steps`` [(mode, seconds)]; returns the recording's path."""
    async def main():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=str(tmp_path),
                                             device_options={"patient": "p01_mild"})) as srv:
            srv.add_patient(patient_id="REC-01", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3,
                            forearm_m=0.27, device_height_m=0.86)
            srv.select_patient("REC-01")
            for mode, seconds in steps:
                srv.set_mode(mode)
                await srv.run_for(seconds)
            path = srv.recorder.path
            srv.end_session()
            return path
    return asyncio.run(main())


def _runs(names):
    """[(name, count)] of consecutive equal names."""
    out = []
    for n in names:
        if out and out[-1][0] == n:
            out[-1][1] += 1
        else:
            out.append([n, 1])
    return [tuple(r) for r in out]


def test_a_new_recording_decodes_its_mode_column_in_a_process_that_never_ran_those_modes(tmp_path):
    path = _session(tmp_path, [("hold", 0.2), ("gravity", 0.2), ("manual", 0.1)])
    # a fresh interpreter that imports only the reader (no loop, no modes registered beforehand)
    code = ("import json, sys; from server.storage import reading; d = reading.read(sys.argv[1]); "
            "print(json.dumps({'names': d.modes(), 'inferred': d.mode_names_inferred, 'arms': d.arms, "
            "'registry_loaded': 'controller.modes' in sys.modules and bool(sys.modules['controller.modes'].REGISTRY)}))")
    r = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=ROOT), check=True)
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert not got["inferred"] and got["arms"] == ["right"]
    assert _runs(got["names"]) == [("hold", 200), ("gravity", 200), ("manual", 100)]
    info = subprocess.run([sys.executable, "-m", "server.app.cli", "recording", "info", str(path)],
                          capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT))
    assert info.returncode == 0, info.stderr
    assert "mode column: 0 = manual, 1 = gravity, 2 = hold" in info.stdout and "inferred" not in info.stdout


def test_a_recording_from_before_the_per_arm_layout_still_opens():
    d = reading.read(OLD)
    assert d.complete and len(d.ticks) == 500 and d.arms == ("right",)
    # its own layout (seq second, mode after brakes), read by name
    assert np.all(np.diff(d.column("seq")) == 1) and d.column("q_rad").shape == (500, 7)
    assert d.mode_names_inferred
    assert _runs(d.modes()) == [("gravity", 200), ("hold", 200), ("manual", 100)]
    info = reading.info(OLD)
    assert info["mode_index"] == {"0": "gravity", "1": "hold", "2": "manual"} and info["mode_index_inferred"]
    from protocols import metrics

    assert metrics.analyse(d).trials == []  # analysable: no trials (no enable press), no error


@pytest.fixture
def mode_with_data():
    """A mode that carries an array parameter from the patient's fits (registered for this test)."""
    seen = []

    def step(state, est, p, data, cmd):
        seen.append(np.array(data["mouth_point_m"]))
        cmd.gravity_support = p["gravity_support"]
        return state

    mode = M.register(M.Mode("test-data", "Test: a mode with data", "records the mouth point it is given",
                             (M.Param("gravity_support", 1.0, 0.0, 1.0),), lambda est, p, d: None, step,
                             data=(M.DataParam("mouth_point_m", (3,), -1.0, 1.0, "m", "the mouth point",
                                               source="mouth.point_m"),)))
    yield mode, seen
    del M.REGISTRY[mode.name]


def test_a_modes_array_parameters_come_from_the_patients_accepted_fit(tmp_path, mode_with_data):
    mode, seen = mode_with_data

    async def main():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=str(tmp_path),
                                             device_options={"patient": "p01_mild"})) as srv:
            srv.add_patient(patient_id="FIT-01", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3,
                            forearm_m=0.27, device_height_m=0.86)
            srv.select_patient("FIT-01")
            with pytest.raises(Exception, match="mouth_point_m.*no accepted 'mouth' fit"):
                srv.set_mode("test-data")  # none stored yet: refused, with the reason
            v = srv.store.add_fit("FIT-01", "mouth", {"point_m": [-0.17, 0.09, 0.16]}, 0.9)
            srv.store.accept_fit("FIT-01", "mouth", v)
            srv.set_mode("test-data", gravity_support=0.8)
            await srv.run_for(0.05)
            with pytest.raises(Exception, match="mouth_point_m.*range"):
                srv.set_mode("test-data", data={"mouth_point_m": [0.0, 5.0, 0.0]})
            path = srv.recorder.path
            srv.end_session()
            return path
    path = asyncio.run(main())
    assert seen and np.allclose(seen[-1], [-0.17, 0.09, 0.16])
    ev = next(e for e in reading.read(path).events if e.get("kind") == "mode" and e["mode"] == "test-data")
    assert ev["data"] == {"mouth_point_m": [-0.17, 0.09, 0.16]} and ev["params"] == {"gravity_support": 0.8}
    # a mode registered after the session began: its index comes with its event
    assert reading.read(path).mode_names[ev["index"]] == "test-data"
