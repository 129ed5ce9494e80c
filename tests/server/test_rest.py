"""Bringing the arm back to rest (server/app/rest.py) on a clinic server with the mock, in
simulated time: the weak patient p02's arm stopped by an E-STOP half-way up a reach is carried down
to the rest posture without a fault; a return is refused while a fault is latched; an E-STOP
during the return stops it there and gives the switch back to the patient; the two-arm device
refuses it (the pose mode is one arm's)."""

import asyncio

import numpy as np
import pytest

from controller.errors import InputError
from controller.model import REST_Q_RAD
from protocols.runner import ProtocolRunner
from protocols.spec import load
from server.app import rest
from server.app.clinic import ClinicServer, ServerConfig
from server.sim import config as PC

CFG = PC.load("p02_moderate")
RAISED_RAD = 1.2  # joint 1 (shoulder) this far up when the E-STOP comes


async def _raised(srv) -> np.ndarray:
    """p02 reaches for the peg-in-hole's target 3 in gravity mode; an E-STOP with joint 1 past
    RAISED_RAD brakes the arm there. Returns the braked pose."""
    srv.add_patient(patient_id=CFG.id, side=CFG.side, height_m=CFG.height_m, mass_kg=CFG.mass_kg,
                    upper_arm_m=CFG.upper_arm_m, forearm_m=CFG.forearm_m, device_height_m=CFG.device_height_m)
    srv.select_patient(CFG.id)
    srv.set_mode("gravity")
    runner = ProtocolRunner(srv, load("peg-in-hole"), 0, CFG.device_height_m, CFG.side)
    srv.device_call("perform", runner.moves("3"))
    assert await srv.run_until(lambda s: s["q_rad"][0] > RAISED_RAD, 10.0)
    srv.estop("test")
    assert await srv.run_until(lambda s: s.get("enable") == 0.0, 5.0)  # the patient lets go of the switch
    return np.array(srv.snapshot()["q_rad"])


def _server(tmp_path):
    return ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path, device_options={"patient": CFG.source}))


def test_a_braked_raised_arm_is_carried_down_to_rest_without_a_fault(tmp_path):
    async def go():
        async with _server(tmp_path) as srv:
            braked = await _raised(srv)
            with pytest.raises(InputError, match="Reset faults"):  # the E-STOP is latched
                rest.begin(srv, hold_switch=True)
            srv.reset()
            await srv.run_for(0.1)
            fastest = []
            srv.tick_hooks.append(lambda row: fastest.append(np.max(np.abs(row[srv.layout.slices["qd_radps"]]))))
            outcome = await rest.return_to_rest(srv, hold_switch=True)
            await srv.run_for(0.5)
            return braked, outcome, srv.snapshot(), max(fastest), [e["kind"] for e in srv.events]

    braked, outcome, after, fastest, kinds = asyncio.run(go())
    assert braked[0] > RAISED_RAD
    assert outcome == {"arrived": True, "stopped": None, "faults": []}, outcome
    assert np.max(np.abs(np.array(after["q_rad"]) - REST_Q_RAD)) < rest.RETURNED_RAD + 0.005, np.degrees(after["q_rad"])
    # the pose mode's speed: its fastest joint peaks at 0.3 rad/s (measured 0.303; the PID's lag and the patient's push)
    assert fastest < 0.35, fastest
    assert after["enable"] == 0.0 and not after["faults"]  # the switch is the patient's again; nothing latched
    assert "returned_to_rest" in kinds


def test_an_estop_during_the_return_stops_it_where_the_arm_is(tmp_path):
    async def go():
        async with _server(tmp_path) as srv:
            await _raised(srv)
            srv.reset()
            await srv.run_for(0.1)
            task = rest.begin(srv, hold_switch=True)
            await srv.run_for(1.5)
            moving = np.array(srv.snapshot()["q_rad"])
            srv.estop("test")
            outcome = await task
            await srv.run_for(0.5)
            return moving, outcome, srv.snapshot()

    moving, outcome, after = asyncio.run(go())
    assert outcome["arrived"] is False and outcome["stopped"] == "fault" and "estop" in outcome["faults"], outcome
    assert after["brakes"] == 1.0 and after["enable"] == 0.0  # braked, the switch no longer held
    assert np.max(np.abs(np.array(after["q_rad"]) - moving)) < 0.05  # stopped near where the E-STOP found it
    assert np.max(np.abs(np.array(after["q_rad"]) - REST_Q_RAD)) > 0.2  # not at rest


def test_the_two_arm_device_refuses_it_before_anything_moves(tmp_path):
    async def go():
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path, device="mock-bilateral",
                                             device_options={})) as srv:
            with pytest.raises(InputError, match="is for one arm; this device has 2"):
                rest.begin(srv, hold_switch=True)
            await srv.run_for(0.1)
            return srv.status.get("mode")

    assert asyncio.run(go()) != "pose"
