"""The CAN driver end to end against the mock device exposed as CAN nodes (CiA 402 drives as
canopen LocalNodes, sensors and the I/O node as frame producers) on python-can's virtual bus.
Set EXO_CAN_INTERFACE=socketcan and EXO_CAN_CHANNELS=vcan0,vcan1,vcan2 to run the same tests on
vcan where a kernel has it."""

import itertools
import logging
import os
import struct
import time

import numpy as np
import pytest

from controller.errors import DeviceFault, InputError
from server.devices.clock import SimClock
from server.devices.base import DriveState
from server.devices.can import DEFAULT_CHANNELS, DEFAULT_COUNTS_PER_RAD, DEFAULT_RATED_TORQUE_NM, CanDevice
from server.devices.can import cia402
from server.devices.can import layout as L
from server.devices.can.emulator import EmulatedExo
from server.sim import MockDevice

RATE_HZ = 500.0
ENCODER_ZERO = np.array([1000, -2000, 3000, 400, -500, 600, 70000])
FRAMES_PER_CYCLE = 7 * 2 + 4 * 2 + 1  # TPDO1 + TPDO2 per drive, two frames per sensor, the switch
_names = itertools.count()


def channels():
    """Fresh virtual channels per test (or the vcan interfaces named in the environment)."""
    iface = os.environ.get("EXO_CAN_INTERFACE", "virtual")
    if iface == "virtual":
        n = next(_names)
        return [dict(c, channel=f"{c['channel']}-{os.getpid()}-{n}") for c in DEFAULT_CHANNELS]
    names = os.environ["EXO_CAN_CHANNELS"].split(",")
    return [dict(c, interface=iface, channel=name) for c, name in zip(DEFAULT_CHANNELS, names)]


@pytest.fixture
def rig():
    ch = channels()
    mock = MockDevice(patient=None, clock=SimClock())
    emu = EmulatedExo(mock, ch, RATE_HZ, DEFAULT_COUNTS_PER_RAD, DEFAULT_RATED_TORQUE_NM, ENCODER_ZERO)
    dev = CanDevice(channels=ch, rate_hz=RATE_HZ, home_offset_counts=(-ENCODER_ZERO).tolist())
    yield mock, emu, dev
    dev.close()
    emu.close()


def cycle(dev, n=1, tau=None, settle_s=0.05):
    """n loop ticks: write, let the emulated nodes answer (up to settle_s of wall time, which a
    loaded 2-core machine needs; a full answer ends the wait at once), read."""
    s = None
    for _ in range(n):
        f0 = dev.feedback_frames
        dev.write(np.zeros(7) if tau is None else tau)
        deadline = time.perf_counter() + settle_s
        while time.perf_counter() < deadline and dev.feedback_frames - f0 < FRAMES_PER_CYCLE:
            time.sleep(0.0002)
            dev._drain()
        s = dev.read()
    return s


def quiesce(dev, quiet_s=0.05):
    """Wait until no feedback frame has arrived for quiet_s."""
    last = -1
    while dev.feedback_frames != last:
        last = dev.feedback_frames
        time.sleep(quiet_s)
        dev._drain()


def safe(dev, s):
    assert dev.fault_reason is not None
    assert dev.brakes_cmd and np.all(dev.torque_cmd == 0.0)
    assert s.brakes_engaged


# ---------------------------------------------------------------- pure parts
def test_cia402_state_machine_walks_to_operation_enabled_and_back():
    sm = cia402.DriveStateMachine()
    seen = []
    for _ in range(5):
        seen.append(cia402.state_of(sm.statusword))
        sm.command(cia402.controlword_towards(sm.statusword))
    assert seen[:4] == [cia402.SWITCH_ON_DISABLED, cia402.READY_TO_SWITCH_ON, cia402.SWITCHED_ON,
                        cia402.OPERATION_ENABLED]
    assert DriveState.enabled(sm.statusword)
    sm.command(cia402.QUICK_STOP)
    assert cia402.state_of(sm.statusword) == cia402.QUICK_STOP_ACTIVE and not sm.enabled
    sm.fault()
    assert DriveState.faulted(sm.statusword)
    sm.command(cia402.ENABLE_OPERATION)
    assert sm.state == cia402.FAULT  # only a fault reset leaves FAULT
    sm.command(cia402.FAULT_RESET)
    assert sm.state == cia402.SWITCH_ON_DISABLED


def test_bus_budget_one_classic_bus_does_not_fit_and_the_chosen_layouts_do():
    """docs/can.md's table: worst-case stuffed frames; a bus should stay below 75 % worst-case load."""
    b1k, b500 = L.budget(1000.0)["layouts"], L.budget(500.0)["layouts"]
    assert b1k["one classic bus"][0].load > 3.0 and b500["one classic bus"][0].load > 1.0  # never fits
    assert max(c.load for c in b1k["three classic buses"]) > 1.0  # 1 kHz: over the physical limit
    assert max(c.load for c in b500["three classic buses"]) < 0.75  # the default: 500 Hz, three buses
    assert max(c.load for c in b1k["six classic buses"]) < 0.75  # 1 kHz needs six
    assert b500["one CAN FD bus"][0].load < 0.75 < b1k["one CAN FD bus"][0].load
    assert L.frame_bits(8) == 47 + 64 + (34 + 64 - 1) // 4  # classic, worst-case stuffing
    assert b500["three classic buses"][0].frames_per_tick == 1 + 4 * 3


# ---------------------------------------------------------------- end to end
def test_the_driver_configures_over_sdo_and_enables_every_drive(rig):
    mock, emu, dev = rig
    for d in emu.drives.values():
        assert struct.unpack("<b", d.node.get_data(L.MODES_OF_OPERATION, 0)[:1])[0] == L.CST_MODE
        assert d.u(0x1A00, 0, "<B") == 3 and d.u(0x1A00, 2) == L.map_entry(L.POSITION_ACTUAL, 0, 32)
        assert d.node.nmt.state == "OPERATIONAL" and d.sm.enabled
    s = cycle(dev, 3)
    assert all(DriveState.enabled(w) for w in s.drive_status) and dev.fault_reason is None
    # the home offsets took: the driver reads the mock's motor angles, not the raw encoders
    truth = mock.read().angle_motor_rad
    assert np.allclose(s.angle_motor_rad, truth, atol=2 / DEFAULT_COUNTS_PER_RAD)


def test_a_10_s_torque_loop_at_500_hz_loses_no_frames(rig):
    """5,000 cycles of 2 ms (10 s of device time at 500 Hz): a joint-space PD hold through the
    drives' torque mode, each cycle's torques computed from that cycle's feedback. The device
    steps on simulated time, one cycle per SYNC, so the test waits for every answer instead of
    racing the wall clock: on this 2-core machine the emulated nodes and the driver, both Python
    in one process, need about 2 ms of CPU per cycle together (docs/can.md)."""
    mock, emu, dev = rig
    s = cycle(dev, 3)
    quiesce(dev)  # no answer of the warm-up cycles still in flight when the count starts
    hold = s.angle_motor_rad.copy()
    n = int(10 * RATE_HZ)
    seq0, cycles0, frames0 = s.seq, dev.cycle, dev.feedback_frames
    for _ in range(n):
        tau = np.clip(0.5 * (hold - s.angle_motor_rad) - 0.01 * s.velocity_motor_radps, -0.3, 0.3)
        s = cycle(dev, 1, tau=tau)
        assert dev.fault_reason is None, dev.errors[:5]
    cycles = dev.cycle - cycles0
    assert cycles == n and dev.feedback_frames - frames0 == n * FRAMES_PER_CYCLE  # not one lost
    assert emu.steps == dev.cycle and s.seq - seq0 == n
    assert mock.clock.now() == pytest.approx(dev.cycle / RATE_HZ)  # 10 s of device time
    assert np.all(np.abs(s.angle_motor_rad - hold) < 0.05)  # the hold held
    # (the round trip and the wall-clock pace are bench/can_driver.py's, not a test's)


def test_a_drive_fault_and_its_emcy_bring_the_safe_state(rig, caplog):
    mock, emu, dev = rig
    cycle(dev, 3)
    with caplog.at_level(logging.ERROR, logger="exo.can"):
        emu.drive_fault(4)
        s = cycle(dev, 3, tau=np.full(7, 0.2))
    safe(dev, s)
    assert DriveState.faulted(s.drive_status[3])
    assert any("drive 4 EMCY 0x3210" in r.message for r in caplog.records)
    assert all(d.target_permille == 0 for d in emu.drives.values())  # zero torque on the bus
    assert emu.brakes and mock.world.brakes


def test_feedback_stopping_for_three_cycles_brings_the_safe_state(rig, caplog):
    mock, emu, dev = rig
    cycle(dev, 3)
    emu.silence(6)
    with caplog.at_level(logging.ERROR, logger="exo.can"):
        s = cycle(dev, 2)  # two cycles without drive 6's answer: not yet a fault
        assert dev.fault_reason is None and not DriveState.faulted(s.drive_status[5])
        s = cycle(dev, 1)  # the third: the safe state
    safe(dev, s)
    assert DriveState.faulted(s.drive_status[5])
    assert any("drive 6: no feedback for 3 cycles" in r.message for r in caplog.records)


@pytest.mark.parametrize("channel,cob,data,expect", [
    (0, L.TPDO1_BASE + 2, b"\x27\x00\x00", "TPDO1 has 3 bytes"),                      # short
    (0, L.TPDO2_BASE + 1, b"\x00" * 7, "TPDO2 has 7 bytes"),                          # malformed length
    (2, L.FORCE_BASE + 1, b"\x00\x00", "sensor 1 force frame malformed"),            # short sensor frame
    (2, L.FORCE_BASE + 2, L.SENSOR.pack(1, 2, 3, 200, 0), "out of order"),           # sequence jump
    (1, 0x1E5, b"\x00" * 8, "unknown CAN id 0x1e5"),                                   # unknown node
    (0, L.TPDO1_BASE + 6, L.TPDO1.pack(0x27, 0, 0), "drive 6 answered on channel 0"),  # drive on the wrong bus
    (2, L.TORQUE_BASE + 3, L.SENSOR.pack(L.NO_VALUE, 0, 0, 0, 0), "no value (NaN)"),  # NaN count
    (2, L.FORCE_BASE + 0, L.SENSOR.pack(0, L.SATURATED, 0, 0, 0), "out of range"),    # saturated count
    (1, L.EMCY_BASE + 7, L.EMCY.pack(0x8611, 0x20, b"\0" * 5), "drive 7 EMCY 0x8611"),  # following error
])
def test_bad_frames_are_logged_and_bring_the_safe_state_without_an_exception(rig, caplog, channel, cob, data, expect):
    mock, emu, dev = rig
    cycle(dev, 3)
    assert dev.fault_reason is None
    with caplog.at_level(logging.ERROR, logger="exo.can"):
        emu.send(channel, cob, data)
        s = cycle(dev, 2, tau=np.full(7, 0.2))
    assert any(expect in r.message for r in caplog.records), [r.message for r in caplog.records]
    safe(dev, s)
    if "sensor" in expect or "NaN" in expect or "range" in expect or "order" in expect:
        assert np.any(np.isnan(s.wrenches_in_sensor))
    s = cycle(dev, 2)  # and the loop goes on reading
    assert s.seq > 0


def test_after_a_deliberate_reset_the_drives_come_back_to_operation_enabled(rig):
    mock, emu, dev = rig
    cycle(dev, 3)
    emu.drive_fault(2)
    s = cycle(dev, 3)
    safe(dev, s)
    assert emu.drives[2].sm.state == cia402.FAULT  # a drive stays in FAULT until reset
    dev.reset()  # what the loop's Reset command calls
    s = cycle(dev, 8)  # fault reset, shutdown, switch on, enable operation
    assert dev.fault_reason is None, dev.errors
    assert all(DriveState.enabled(w) for w in s.drive_status)
    assert all(d.sm.enabled for d in emu.drives.values())


def test_a_bad_torque_command_is_refused_into_the_safe_state(rig, caplog):
    mock, emu, dev = rig
    cycle(dev, 2)
    with caplog.at_level(logging.ERROR, logger="exo.can"):
        dev.write(np.array([0.1, np.nan, 0, 0, 0, 0, 0]))
    assert "not 7 finite numbers" in caplog.text
    safe(dev, cycle(dev, 1))


def test_a_drive_that_never_enables_is_named():
    ch = channels()
    mock = MockDevice(patient=None, clock=SimClock())
    emu = EmulatedExo(mock, ch, RATE_HZ, DEFAULT_COUNTS_PER_RAD, DEFAULT_RATED_TORQUE_NM, ENCODER_ZERO)
    emu.drives[3].sm.command = lambda cw: None  # drive 3 ignores its controlword
    try:
        with pytest.raises(DeviceFault, match="drive 3: SWITCH ON DISABLED"):
            CanDevice(channels=ch, rate_hz=RATE_HZ)
    finally:
        emu.close()


def test_a_configuration_file_drives_the_device_and_a_misspelt_key_is_refused(tmp_path):
    ch = channels()
    lines = ["[can]", "rate_hz = 500.0", f"home_offset_counts = {(-ENCODER_ZERO).tolist()}"]
    for c in ch:
        lines += ["[[can.channels]]"] + [f"{k} = {v!r}".replace("'", '"').replace("True", "true")
                                         for k, v in c.items()]
    good = tmp_path / "exo-can.toml"
    good.write_text("\n".join(lines) + "\n")
    mock = MockDevice(patient=None, clock=SimClock())
    emu = EmulatedExo(mock, ch, RATE_HZ, DEFAULT_COUNTS_PER_RAD, DEFAULT_RATED_TORQUE_NM, ENCODER_ZERO)
    try:
        dev = CanDevice(config=str(good))
        try:
            s = cycle(dev, 3)
            assert dev.rate_hz == 500.0 and all(DriveState.enabled(w) for w in s.drive_status)
            assert np.allclose(s.angle_motor_rad, mock.read().angle_motor_rad, atol=2 / DEFAULT_COUNTS_PER_RAD)
        finally:
            dev.close()
    finally:
        emu.close()
    bad = tmp_path / "typo.toml"
    bad.write_text("[can]\nrate_hzz = 1000.0\n")
    with pytest.raises(InputError, match=r"\[can\]\.rate_hzz.*rate_hz"):
        CanDevice(config=str(bad))
    with pytest.raises(InputError, match="--device-config"):
        CanDevice(config=str(tmp_path / "missing.toml"))


def test_a_silent_master_faults_every_drive_and_brakes_and_a_reset_recovers(rig, caplog):
    """The drives must stop by themselves if this process dies or hangs: the driver configures
    each drive to watch its heartbeat (0x1016) and to fault on a miss (0x6007 = 1); the emulated
    drives and I/O node react as the real firmware does, on wall time."""
    mock, emu, dev = rig
    for node_id, d in emu.drives.items():
        assert d.u(L.CONSUMER_HEARTBEAT_TIME, 1) == (L.MASTER_NODE_ID << 16) | L.MASTER_LOST_AFTER_MS, node_id
        assert d.u(L.ABORT_CONNECTION_OPTION, 0, "<h") == L.ABORT_FAULT, node_id
    dev.set_brakes(False)
    s = cycle(dev, 20, tau=np.full(7, 0.05))  # heartbeats flow with the cycles: nothing trips
    assert dev.fault_reason is None, dev.errors
    assert all(d.sm.enabled for d in emu.drives.values()) and not emu.brakes
    time.sleep(3 * L.MASTER_LOST_AFTER_MS / 1000.0)  # the master falls silent (no SYNC, no heartbeat)
    with emu.lock:
        assert all(d.sm.state == cia402.FAULT for d in emu.drives.values())
        assert all(d.target_permille == 0 for d in emu.drives.values())
        assert emu.brakes and mock.world.brakes
    with caplog.at_level(logging.ERROR, logger="exo.can"):
        s = cycle(dev, 3)  # the master comes back: it reads the drives' EMCYs and FAULT states
    safe(dev, s)
    assert any(f"EMCY 0x{L.EMCY_HEARTBEAT_LOST:04x}" in e for e in dev.errors), dev.errors
    dev.reset()
    s = cycle(dev, 8)
    assert dev.fault_reason is None, dev.errors
    assert all(DriveState.enabled(w) for w in s.drive_status)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return f'"{v}"' if isinstance(v, str) else repr(v)


def _pair_config(path, chans: dict, **per_arm) -> str:
    """A two-arm CAN configuration file (``[can.right]``, ``[can.left]``), as a clinic writes it."""
    lines = ["[can]", 'affected_side = "right"', "shoulder_width_m = 0.42"]
    for side, chs in chans.items():
        lines += [f"[can.{side}]"] + [f"{k} = {_toml_value(v)}" for k, v in per_arm.items()]
        for ch in chs:
            lines += [f"[[can.{side}.channels]]"] + [f"{k} = {_toml_value(v)}" for k, v in ch.items()]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_two_arms_over_can_each_on_its_own_channels_and_a_drive_fault_on_one_brakes_both(caplog, tmp_path):
    """Issue 18: the CAN driver for both arms (``can-pair``: a CanDevice per arm on its own three
    channels, node ids repeated per arm, docs/can.md), opened from a two-arm configuration file as
    ``serve --device-config`` reads it, ticked by the two-arm core: an EMCY from the left arm's
    drive 4 brakes both arms within two ticks."""
    from server.devices.can.config import read_config

    from controller import jit
    from server.devices.base import open_device
    from server.realtime.loop import LoopConfig, LoopCore

    # every kernel of the two-arm tick compiled first: on a cold cache the first tick compiled for
    # seconds, the drives heard no heartbeat for 100 ms and faulted (as the loop's process does it)
    jit.warm_up(("server.sim.mock", "server.realtime.safety", "server.realtime.loop"))
    chans = {side: [dict(c, channel=f"{c['channel']}-{side}") for c in channels()] for side in ("right", "left")}
    mocks = {side: MockDevice(patient=None, side=side, clock=SimClock()) for side in chans}
    emus = {side: EmulatedExo(mocks[side], chans[side], RATE_HZ, DEFAULT_COUNTS_PER_RAD, DEFAULT_RATED_TORQUE_NM,
                              ENCODER_ZERO) for side in chans}
    core = LoopCore((mocks["right"].arm, mocks["left"].arm), LoopConfig(rate_hz=RATE_HZ, affected_side="right"))
    options = read_config(_pair_config(tmp_path / "pair.toml", chans, rate_hz=RATE_HZ,
                                       home_offset_counts=(-ENCODER_ZERO).tolist()))
    pair = open_device("can-pair", **options)
    try:
        assert [a.side for a in pair.arms] == ["right", "left"]
        assert pair.affected_side == "right" and pair.shoulder_width_m == 0.42
        devs = [pair.devices["right"], pair.devices["left"]]

        command = {"tau": [np.zeros(7), np.zeros(7)], "brakes": [True, True]}

        def tick(n=1):
            """As ``cycle``: the last command out, the nodes' answers awaited, then the core's tick."""
            for _ in range(n):
                f0 = [d.feedback_frames for d in devs]
                pair.set_brakes(command["brakes"])
                pair.write(command["tau"])
                deadline = time.perf_counter() + 0.05
                while time.perf_counter() < deadline and any(d.feedback_frames - f < FRAMES_PER_CYCLE
                                                             for d, f in zip(devs, f0)):
                    time.sleep(0.0002)
                    for d in devs:
                        d._drain()
                tau, brakes, row = core.tick(pair.read(), period_s=1.0 / RATE_HZ)
                command["tau"], command["brakes"] = [t.copy() for t in tau], list(brakes)
            return brakes, row

        # the first arm's drives kept hearing the master (its heartbeat thread) while the second's
        # were configured over SDO: neither arm starts latched (it did: EMCY 0x8130)
        time.sleep(0.3)  # and a pause before the loop's first tick (its kernels warming) is watched too
        for _ in range(8):
            for d in devs:
                cycle(d, 1, settle_s=0.01)
        for d in devs:
            assert d.fault_reason is None and not d.errors, d.errors
        for m in mocks.values():
            m.enable_override = True  # the patient's switch, on both handles
        brakes, row = tick(20)
        assert brakes == [False, False], (core.status(), [d.fault_reason for d in devs])  # both arms released
        with caplog.at_level(logging.ERROR, logger="exo.can"):
            emus["left"].drive_fault(4)
            brakes, row = tick(2)
        sl = core.layout.slices
        assert brakes == [True, True] and row[sl["right.brakes"]] == 1.0 and row[sl["left.brakes"]] == 1.0
        assert np.all(row[sl["right.tau_motor_nm"]] == 0.0) and np.all(row[sl["left.tau_motor_nm"]] == 0.0)
        assert any("drive 4 EMCY 0x3210" in r.message for r in caplog.records)
        assert pair.devices["left"].fault_reason is not None and pair.devices["right"].fault_reason is None
    finally:
        pair.close()
        for e in emus.values():
            e.close()
