"""A fault while a patient's EMG fit runs (issue 17, item 2, "during a fit"): the clinic on the mock
in real time, the patient reaching in joint admittance, the fit running as the Fits page runs it
(a child process, ``fit_emg_in_child``). A drive fault and then an E-STOP each bring the safe state
within 2 ticks of the loop's own rows, latched until a deliberate reset; the fit goes on through
them (its progress keeps coming) and is stored; nothing else faults (the server's heartbeat
survives the fit's load on the other CPU), but for a burst of overruns when the host takes the
loop's CPU, which this VM's CI once did."""

import asyncio
import threading
import time

import numpy as np
import pytest

from protocols import spec
from server.app.clinic import ClinicServer, ServerConfig
from server.app.emg_fit import record_training
from server.app.headless import fit_emg_in_child
from server.realtime.safety import FAULT_BIT
from server.sim import Move


def _safe(row, sl) -> bool:
    return row[sl["brakes"]] == 1.0 and not np.any(row[sl["tau_motor_nm"]])


@pytest.mark.skipif(len(__import__("os").sched_getaffinity(0)) < 2, reason="the real-time loop needs a CPU of its own")
def test_faults_during_an_emg_fit_are_safe_within_two_ticks_and_the_fit_completes(tmp_path):
    data = tmp_path / "d"
    session = record_training(data, "p01_mild")  # the training recording, on simulated time
    progress, fit = [], {}

    def fit_in_child():
        try:
            fit.update(fit_emg_in_child(data, session, 1500, lambda n, c: progress.append((time.monotonic(), n))))
        except Exception as e:  # reported by the assertion below
            fit["error"] = repr(e)

    async def clinic():
        srv = ClinicServer(ServerConfig(realtime=True, data_dir=data, device_options={"patient": "p01_mild"}))
        await srv.start()
        rows = []
        srv.tick_hooks.append(lambda row: rows.append(row.copy()))
        try:
            srv.select_patient(srv.patients()[0].id)
            srv.set_mode("joint-admittance")
            await asyncio.sleep(0.5)
            worker = threading.Thread(target=fit_in_child)
            worker.start()
            while not progress and worker.is_alive():  # the fit under way
                await asyncio.sleep(0.05)
            marks = {}
            for cause, code in ((("inject", "drive_fault", 3), "drive"), (("estop",), "estop")):
                srv.device_call("perform", [Move(spec.peg_target(3, 0.86, "right", 0.05)), Move(None)])
                await asyncio.sleep(1.5)  # mid-reach
                marks[code] = (len(rows), time.monotonic())
                if cause[0] == "inject":
                    srv.device_call(*cause)
                else:
                    srv.estop("the matrix")
                await asyncio.sleep(0.5)
                if code == "drive":
                    srv.device_call("inject", "clear")
                await asyncio.sleep(1.0)  # the patient lets go of the switch after the device stopped
                srv.reset()
                await asyncio.sleep(0.5)
            while worker.is_alive():
                await asyncio.sleep(0.1)
            return rows, marks, srv.layout.slices
        finally:
            await srv.stop()

    rows, marks, sl = asyncio.run(clinic())
    assert "error" not in fit, fit.get("error")
    assert fit["evaluations"] >= 1500 and fit["session"] == session and fit["version"] >= 1
    rows = np.array(rows)
    faults = rows[:, sl["faults"]].astype(int)
    for code, (start, _) in marks.items():
        bit = FAULT_BIT[code]
        hit = start + int(np.argmax(faults[start:] & bit != 0))
        assert faults[hit] & bit, f"{code} never reported"
        # the safe state in the tick that reports the fault, or within 2 ticks of it
        safe_at = next(k for k in range(hit, hit + 3) if _safe(rows[k], sl))
        assert safe_at - hit <= 2
        held = rows[hit:hit + 400]  # latched for the 0.4 s before any reset
        assert all(_safe(r, sl) for r in held)
    # no heartbeat, sensor or motion fault beside the two injected; a burst of overruns is the host
    # taking the loop's CPU (CI saw one on this 2-core VM), which the loop's accounting explains
    seen = {code for code, bit in FAULT_BIT.items() if np.any(faults & bit)} - {"loop_overrun"}
    assert seen == {"drive", "estop"}, seen
    assert faults[-1] & ~FAULT_BIT["loop_overrun"] == 0  # both recovered by a deliberate reset
    first_fault_t = min(t for _, t in marks.values())
    assert sum(1 for t, _ in progress if t > first_fault_t) > 3  # the fit went on through the faults ...
    assert progress[-1][1] >= 1400  # ... to its end
