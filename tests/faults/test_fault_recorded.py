"""The fault matrix's faults through the whole server (issue 17, item 2: "recorded in the MCAP file
and shown in the UI"): each fault injected mid-reach into a session of the clinic server on
simulated time, its recorder writing the MCAP file. Read back, the file has the fault event with
its message, and the fault's bit in the tick rows comes with the safe state (brakes on, zero
motor torque) and keeps it; the server's snapshot, in the words the UI shows
(``clinic_ui.words``), names the cause; a deliberate reset after the cause is gone puts the device
under power again. The reaction time in ticks is the matrix's (test_fault_matrix.py); the browser
itself shows a fault in tests/ui/test_clinic_ui.py."""

import asyncio

import numpy as np
import pytest

from clinic_ui import words
from protocols import spec
from server.app.clinic import ClinicServer, ServerConfig
from server.realtime.safety import FAULT_BIT
from server.sim import Move
from server.storage import reading

from .test_fault_matrix import FAULTS

PATIENT = dict(patient_id="P-FLT", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3, forearm_m=0.27,
               device_height_m=0.86)


@pytest.mark.parametrize("fault", FAULTS, ids=[f.name for f in FAULTS])
def test_each_fault_is_in_the_recording_and_in_the_therapists_words(fault, tmp_path):
    async def session():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path,
                                             device_options={"patient": "p01_mild"})) as srv:
            srv.add_patient(**PATIENT)
            srv.select_patient("P-FLT")
            srv.set_mode("gravity")
            dev = srv.device
            dev.enable_override = True  # the enable button held: the device under power
            srv.device_call("perform", [Move(spec.peg_target(3, 0.86, "right", 0.05)), Move(None)])
            await srv.run_for(1.4)
            assert srv.latest[srv.layout.slices["brakes"]] == 0.0, "under power before the fault"
            t_fault = srv.runner.core.t_s
            fault.cause(srv.runner, dev)
            await srv.run_until(lambda row: srv.status.get("faults"), timeout_s=fault.ticks / 1000 + 0.5)
            await srv.run_for(0.05)
            shown = words.faults_in_words(srv.snapshot()["status"]["faults"], srv.health.get("overruns", 0))
            fault.clear(srv.runner, dev)
            if fault.code == "joint_velocity":
                dev.world.v[:] = 0.0
            await srv.run_for(0.5 if fault.code == "joint_position" else 0.05)
            srv.reset()
            await srv.run_for(0.2)
            recovered = not srv.status.get("faults") and srv.latest[srv.layout.slices["brakes"]] == 0.0
            path = srv.recorder.path
        return path, t_fault, shown, recovered

    path, t_fault, shown, recovered = asyncio.run(session())
    rec = reading.read(path)
    assert rec.complete
    events = [e for e in rec.events if e.get("kind") == "fault" and e["code"] == fault.code]
    assert events and events[0]["message"], [e for e in rec.events if e.get("kind") == "fault"]
    sl = rec.tick_layout.slices
    latched = (rec.column("faults").astype(np.int64) & FAULT_BIT[fault.code]) != 0
    k = int(np.argmax(latched))
    assert latched[k] and rec.column("t_s")[k] >= t_fault - 0.01, "the fault's bit in the recorded rows"
    rows = rec.ticks[k:k + 50]  # from the first row that has the fault: the safe state, and it stays
    assert np.all(rows[:, sl["brakes"]] == 1.0) and not np.any(rows[:, sl["tau_motor_nm"]])
    cause = words.CAUSE[fault.code].split("{")[0]  # the loop_overrun words carry a count
    assert any(line.startswith(cause) for line in shown), shown
    assert recovered, "a deliberate reset after the cause is gone puts the device under power"
