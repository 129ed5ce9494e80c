"""A headless run after a fault (no therapist): the fault is reset once the switch is released,
the device carries the arm back to rest as a therapist would, and the next trial starts there.
On the mock, simulated time; the weak patient p02, manual mode."""

import asyncio
import dataclasses

import numpy as np

from protocols import metrics
from protocols.runner import ProtocolRunner
from server.app.rest import RETURNED_RAD
from protocols.spec import load
from server.app.clinic import ClinicServer, ServerConfig
from server.sim import config as PC
from server.sim.patient import REST_Q_RAD
from server.storage import reading


CFG = PC.load("p02_moderate")


def _protocol():
    """The peg-in-hole's targets 1 then 3, manual mode, once."""
    p = load("peg-in-hole")
    return dataclasses.replace(p, name="recovery", modes=("manual",), repetitions=1, randomise=False,
                               targets=tuple(t for t in p.targets if t.name in ("1", "3")))


def _session(srv) -> None:
    srv.add_patient(patient_id=CFG.id, side=CFG.side, height_m=CFG.height_m, mass_kg=CFG.mass_kg,
                    upper_arm_m=CFG.upper_arm_m, forearm_m=CFG.forearm_m, device_height_m=CFG.device_height_m)
    srv.select_patient(CFG.id)


def _run(tmp_path, rest_q_rad):
    """p02, manual, targets 1 then 3; an E-STOP once joint 1 passes 2 rad in the first trial (its
    arm raised higher than this weak patient can hold it). Returns (the trials' results, the
    events, the recording)."""
    stopped = {}

    async def go():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path,
                                             device_options={"patient": CFG.source})) as srv:
            _session(srv)
            q = srv.layout.slices["q_rad"]

            def estop_when_raised(row):  # the therapist's E-STOP with the arm up in the first trial
                if not stopped and row[q][0] > 2.0:
                    stopped["q_rad"] = row[q].copy()
                    srv.estop("test")

            srv.tick_hooks.append(estop_when_raised)
            runner = ProtocolRunner(srv, _protocol(), 0, CFG.device_height_m, CFG.side, auto_reset=True,
                                    rest_q_rad=rest_q_rad)
            await runner.run()
            return runner.results, srv.recorder.path

    results, path = asyncio.run(go())
    rec = reading.read(path)
    ev = [e for e in rec.events if e["kind"] in ("trial_start", "trial_end", "fault", "returned_to_rest")]
    assert stopped and stopped["q_rad"][0] > 2.0
    return results, ev, rec


def test_after_a_fault_with_the_arm_raised_the_arm_is_brought_to_rest_and_the_next_trial_completes(tmp_path):
    results, ev, rec = _run(tmp_path, REST_Q_RAD)
    assert [r["status"] for r in results] == ["fault", "complete"], (results, ev)
    back = [e for e in ev if e["kind"] == "returned_to_rest"]
    assert len(back) == 1 and back[0]["arrived"] and not back[0]["faults"], back
    assert [e["code"] for e in ev if e["kind"] == "fault"] == ["estop"]  # the return and the next trial: none
    # the second trial starts from rest: every joint within RETURNED_RAD of the rest pose
    t1 = [e["t_s"] for e in ev if e["kind"] == "trial_start"][1]
    q0 = rec.column("q_rad")[int(np.searchsorted(rec.column("t_s"), t1))]
    assert np.max(np.abs(q0 - REST_Q_RAD)) < RETURNED_RAD + 0.005, np.degrees(q0)
    # the report counts the protocol's two trials, not the return's press (the switch held for it)
    analysis = metrics.analyse(rec)
    assert [(x.target, x.status) for x in analysis.trials] == [("1", "fault"), ("3", "complete")]
    assert not [i for i in analysis.issues if "outside the protocol's trials" in i], analysis.issues


def test_without_the_return_the_next_press_drops_the_arm_into_a_fault(tmp_path):
    """What the return is for: the same run reset where the brakes stopped it faults the next
    trial as soon as manual mode lets go of the arm (measured: joint 3 at -593 rad/s^2)."""
    results, ev, _ = _run(tmp_path, None)
    assert [r["status"] for r in results] == ["fault", "fault"], (results, ev)
    assert not [e for e in ev if e["kind"] == "returned_to_rest"]


def test_a_mode_the_therapist_chose_while_paused_is_not_what_the_next_trial_runs_in(tmp_path):
    """With a therapist: paused after the fault, they choose hold to carry the arm, reset, resume.
    The next trial is the protocol's manual trial, run in manual mode (before, it ran in hold and
    was recorded as manual)."""

    async def go():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path,
                                             device_options={"patient": CFG.source})) as srv:
            _session(srv)
            runner = ProtocolRunner(srv, _protocol(), 0, CFG.device_height_m, CFG.side)
            srv.protocol = runner
            task = asyncio.ensure_future(runner.run())
            await srv.run_until(lambda s: s.get("enable") == 1.0, 10.0)
            await srv.run_for(1.0)
            srv.estop("test")
            while runner.state != "paused":
                await asyncio.sleep(0)
            message = runner.pause_reason
            srv.set_mode("hold")  # the therapist carries the arm
            await srv.run_for(0.5)
            srv.reset()
            await srv.run_for(0.5)
            runner.resume()
            modes_in_trial = []
            srv.tick_hooks.append(lambda row: modes_in_trial.append(srv.status.get("mode"))
                                  if runner.trial and row[srv.layout.slices["enable"]] > 0.5 else None)
            await task
            return runner.results, message, set(modes_in_trial)

    results, message, modes = asyncio.run(go())
    assert "choose Hold pose" in message and "in manual again" in message, message
    assert [r["status"] for r in results] == ["fault", "complete"], results
    assert modes == {"manual"}, modes
    rec = reading.read(next(tmp_path.rglob("*.mcap")))
    restored = [e for e in rec.events if e["kind"] == "mode_restored"]
    assert [(e["mode"], e["was"]) for e in restored] == [("manual", "hold")], restored
