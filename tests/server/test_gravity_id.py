"""The mock's model error (issue 14, build item 4), the pose mode that moves the device alone, and
gravity identification (``server.app.identify``: the procedure the real device runs) on the mock."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from controller import gravity as G
from controller import model
from controller.errors import InputError
from server.app.clinic import ClinicServer, ServerConfig
from server.app.cli import main as cli_main
from server.devices.clock import SimClock
from server.realtime.loop import TICK_LAYOUT, LoopConfig, LoopCore, SetMode
from server.realtime.runners import SimRunner
from server.sim import gravity_id
from server.sim.mock import MockDevice
from server.sim.model_error import NO_LOAD, ModelError, true_arm
from server.sim.physics import DeviceParams


def test_the_default_mock_is_off_the_model_by_its_error_and_carries_cuffs_and_peg():
    a = model.arm("right")
    err = ModelError()
    dev = MockDevice(None)
    scale, shift, friction = err.draws()
    assert np.all(np.abs(scale - 1) <= err.mass_frac) and np.all(np.abs(shift) <= err.com_m)
    # the masses: each link's scaled, plus the two cuffs and the peg (kg, exactly)
    assert dev.true_arm.link_mass_kg.sum() == pytest.approx((a.link_mass_kg * scale).sum() + 2 * err.cuff_kg + err.peg_kg,
                                                            abs=1e-12)
    assert np.array(dev.params.friction_coulomb_nm) == pytest.approx(np.array(DeviceParams().friction_coulomb_nm) * friction)
    # the geometry is the model's: same axes, points and frames
    assert np.array_equal(dev.true_arm.axes, a.axes) and np.array_equal(dev.true_arm.axis_points_m, a.axis_points_m)
    # the gravity the controller does not know: with the cuffs (0.15 kg each) and the peg (0.08 kg)
    # about a N m at the shoulder; the links' error alone a tenth of a N m or so (a few % of its 3-12 N m)
    assert (err.cuff_kg, err.peg_kg) == (0.15, 0.08)
    q = np.radians([20, 30, 10, 70, 5, 10, 5])
    gap = G.GravityModel(dev.true_arm).torque(q) - G.GravityModel(a).torque(q)
    assert 0.5 < abs(gap[0]) < 2.0 and 0.5 < abs(gap[1]) < 2.0, gap
    bare = MockDevice(None, model_error=NO_LOAD)
    gap = G.GravityModel(bare.true_arm).torque(q) - G.GravityModel(a).torque(q)
    assert 0.05 < abs(gap[0]) < 0.5 and 0.05 < abs(gap[1]) < 0.5, gap
    exact = MockDevice(None, model_error=None)
    assert exact.true_arm is exact.arm and exact.params == DeviceParams()


def test_a_point_mass_moves_the_centre_of_mass_by_the_lever_rule():
    a = model.arm("left")
    arm = true_arm(a, ModelError(mass_frac=0.0, com_m=0.0, cuff_kg=0.0, peg_kg=0.5))
    link = a.frames0["handle"][0] - 1
    at = 0.5 * (a.frames0["handle"][1][:3, 3] + a.frames0["tool"][1][:3, 3])
    m = a.link_mass_kg[link]
    assert arm.link_mass_kg[link] == pytest.approx(m + 0.5)
    assert arm.link_com0_m[link] == pytest.approx((m * a.link_com0_m[link] + 0.5 * at) / (m + 0.5), abs=1e-12)
    others = np.arange(7) != link
    assert np.array_equal(arm.link_mass_kg[others], a.link_mass_kg[others])


@pytest.mark.parametrize("option, field", [({"mass_frac": 0.7}, "model_error.mass_frac"),
                                           ({"cuff_kg": -1}, "model_error.cuff_kg"),
                                           ({"mass": 0.1}, "model_error"), ("lots", "model_error")])
def test_a_bad_model_error_is_refused_naming_the_field(option, field):
    with pytest.raises(InputError) as e:
        MockDevice(None, model_error=option)
    assert e.value.field == field


def test_identification_on_the_mock_recovers_the_mocks_gravity():
    r = gravity_id.identify_mock(n_poses=16, seed=3)
    assert r["fit"].rank == r["identifiable"] == 14
    # torques on 200 other poses (measured, one device moved between the poses: 2.4 / 1.7 / 1.7 /
    # 1.9 mN m RMS on joints 1-4; table A.3 179 / 92 / 56 / 55): within 20 mN m of the mock's own on every joint, and at least ten
    # times closer than table A.3 on joints 1-4
    assert np.all(r["rms_fit_nm"] < 0.02), r["rms_fit_nm"]
    assert np.all(r["rms_fit_nm"][:4] * 10 < r["rms_table_nm"][:4]), (r["rms_fit_nm"], r["rms_table_nm"])
    # the parameters gravity can see: within 1 % of the truth's (measured 0.04 %)
    assert r["param_error_identifiable"] < 0.01 * r["param_norm_identifiable"]


def _drift_in_gravity_mode(gravity_model) -> tuple[float, bool]:
    """The device alone, held 1.5 s (hold mode), then in gravity compensation for 3 s: how far
    (rad, the largest joint) it moved after the switch, and whether a fault came."""
    clock = SimClock()
    dev = MockDevice(None, clock=clock, start_q=np.radians([30, 40, 0, 60, 0, 0, 0]))
    dev.enable_override = True
    runner = SimRunner(LoopCore(dev.arm, LoopConfig(initial_mode="hold"), gravity=gravity_model), dev, clock)
    runner.run(1.5)
    q1 = runner.latest[TICK_LAYOUT.slices["q_rad"]].copy()
    runner.drain()
    runner.send(SetMode("gravity", {}))
    runner.run(3.0)
    rows, _, _ = runner.drain()
    q = rows[:, TICK_LAYOUT.slices["q_rad"]]
    return float(np.max(np.abs(q - q1))), bool(np.any(rows[:, TICK_LAYOUT.slices["faults"]]))


def test_the_identified_model_holds_the_device_where_the_table_lets_it_sag(tmp_path):
    out = tmp_path / "fit.json"
    assert cli_main(["--data", str(tmp_path), "identify-gravity", "--poses", "12", "--out", str(out), "--json"]) == 0
    from server.app.serve import read_gravity_fit

    params = read_gravity_fit(out)
    a = model.arm("right")
    (table, _), (fitted, fitted_fault) = _drift_in_gravity_mode(None), _drift_in_gravity_mode(G.GravityModel(a, params["right"]))
    # measured: on table A.3 it moves 31.6 mrad, on this 12-pose fit 0.25 (on the exact model 0.2)
    assert table > 0.01 and fitted < 0.003 and not fitted_fault, (table, fitted)


def test_the_clinic_runs_on_the_fit_and_records_it(tmp_path):
    from server.storage import reading

    fit = gravity_id.identify_mock(n_poses=8, seed=1)["fit"]
    cfg = ServerConfig(realtime=False, data_dir=tmp_path, gravity_params={"right": fit.params},
                       device_options={"patient": None})

    async def go():
        async with ClinicServer(cfg) as server:
            server.add_patient(patient_id="P-G", side="right", height_m=1.7, mass_kg=70, upper_arm_m=0.3,
                               forearm_m=0.27, device_height_m=0.86)
            server.select_patient("P-G")
            await server.run_for(0.2)
            return server.runner.core.channels[0].gravity.params.copy(), server.recorder.path

    params, path = asyncio.run(go())
    assert np.array_equal(params, fit.params)  # the loop's gravity model is the fit
    recorded = json.loads(reading.read(path).metadata["session"]["gravity_params"])  # read back from the MCAP
    assert recorded["right"] == pytest.approx(list(fit.params), abs=0)
    with pytest.raises(InputError) as e:
        G.models_for((model.arm("left"),), {"right": fit.params})
    assert "left" in str(e.value)


def test_a_fit_of_another_device_is_refused_before_the_server_starts(tmp_path):
    from server.app.serve import read_gravity_fit

    fit = G.GravityFit(params=2.0 * G.table_parameters(model.arm("right")), rank=14,
                       residual_rms_nm=np.zeros(7), n_poses=30)
    path = tmp_path / "double.json"
    path.write_text(json.dumps(G.fit_document({"right": fit}, "a device twice as heavy")))
    with pytest.raises(InputError) as e:
        read_gravity_fit(path)
    assert e.value.field == "--gravity-fit: params" and "within 3 N m" in str(e.value)
    path.write_text("{}")
    with pytest.raises(InputError) as e:
        read_gravity_fit(path)
    assert e.value.field == "--gravity-fit"


def _alone(start_q, mode="hold"):
    """The device alone (no patient), its switch held by the engineer, in ``mode``."""
    clock = SimClock()
    dev = MockDevice(None, clock=clock, start_q=np.asarray(start_q, dtype=float))
    runner = SimRunner(LoopCore(dev.arm, LoopConfig(initial_mode=mode)), dev, clock)
    dev.hold_enable(True)
    return dev, runner


def test_the_pose_mode_moves_the_device_alone_at_its_speed_and_holds_the_pose():
    a = model.arm("right")
    start = np.radians([10.0, 20.0, 0.0, 40.0, 0.0, 0.0, 0.0])
    goal = np.radians([50.0, 40.0, 30.0, 80.0, 20.0, -10.0, 10.0])
    dev, runner = _alone(start)
    runner.run(0.5)  # the brakes release once the motors carry the device
    runner.drain()
    runner.send(SetMode("pose", {"speed": 0.3}, {"pose_rad": goal}))
    runner.run(1.875 * np.max(np.abs(goal - start)) / 0.3 + 2.0)  # the move, and 2 s held
    rows, _, _ = runner.drain()
    sl = TICK_LAYOUT.slices
    assert not np.any(rows[:, sl["faults"]]) and not np.any(rows[:, sl["brakes"]])
    qd = rows[:, sl["qd_radps"]]
    assert np.max(np.abs(qd)) < 0.3 * 1.1, np.max(np.abs(qd), axis=0)  # the fastest joint at its peak speed
    assert np.max(np.abs(qd)) > 0.3 * 0.9
    assert np.max(np.abs(rows[-1, sl["q_rad"]] - goal)) < 0.005  # held there (the PID's integral)
    # a pose past a joint limit is kept inside it
    past = goal.copy()
    past[3] = a.joint_limits_rad[3, 1] + 0.3
    runner.send(SetMode("pose", {"speed": 0.5}, {"pose_rad": past}))
    runner.run(4.0)
    q = runner.latest[sl["q_rad"]]
    assert a.joint_limits_rad[3, 1] - 0.06 < q[3] < a.joint_limits_rad[3, 1] - 0.04


def test_releasing_the_switch_stops_the_pose_mode_and_a_press_moves_on_from_where_it_stopped():
    start = np.radians([10.0, 20.0, 0.0, 40.0, 0.0, 0.0, 0.0])
    goal = np.radians([60.0, 20.0, 0.0, 40.0, 0.0, 0.0, 0.0])
    dev, runner = _alone(start)
    runner.run(0.5)
    runner.send(SetMode("pose", {"speed": 0.3}, {"pose_rad": goal}))
    runner.run(2.5)  # mid-move (5.5 s in all)
    dev.hold_enable(False)
    runner.run(1.0)
    sl = TICK_LAYOUT.slices
    stopped = runner.latest[sl["q_rad"]].copy()
    assert runner.latest[sl["brakes"]] and 0.1 < stopped[0] - start[0] < 0.6  # braked part of the way
    runner.drain()
    dev.hold_enable(True)
    runner.run(1.875 * (goal[0] - stopped[0]) / 0.3 + 1.5)
    rows, _, _ = runner.drain()
    on = rows[:, sl["brakes"]] == 0
    first = np.argmax(on)
    assert np.max(np.abs(rows[first, sl["q_des_rad"]] - stopped)) < 0.01  # from where it stopped: no jump
    assert not np.any(rows[:, sl["faults"]]) and np.max(np.abs(rows[:, sl["qd_radps"]])) < 0.33
    assert abs(rows[-1, sl["q_rad"]][0] - goal[0]) < 0.005


def test_a_pose_of_the_wrong_shape_is_refused_naming_it():
    from controller import modes as M

    with pytest.raises(InputError) as e:
        M.get("pose").check_data({"pose_rad": [0.1] * 6})
    assert e.value.field == "pose_rad" and "(7)" in str(e.value)
    with pytest.raises(InputError, match="speed.*0.05.*0.5"):
        M.get("pose").check_params({"speed": 2.0})


def test_the_identification_stops_naming_the_pose_when_the_switch_is_released(tmp_path):
    from server.app import identify as I

    a = model.arm("right")
    targets = I.poses(a, 8, seed=5)

    async def go():
        options = {"patient": None, "start_q": targets[0]}
        async with ClinicServer(ServerConfig(realtime=False, data_dir=tmp_path, device_options=options)) as server:
            server.set_mode("hold")
            server.device_call("hold_enable", True)

            def after(i, n):
                if i == 2:  # the engineer lets go after the second pose
                    server.device_call("hold_enable", False)

            with pytest.raises(I.IdentificationError) as e:
                await I.measure(server, targets, settle_s=1.0, progress=after)
            return str(e.value), server.snapshot()

    message, snap = asyncio.run(go())
    assert "pose 3 of 8" in message and "enable switch is up" in message and "2 poses measured" in message, message
    assert snap["brakes"]  # the device in its safe state
