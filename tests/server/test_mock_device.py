"""The mock device's physics, patient, sensors and EMG, on simulated time."""

import math

import numpy as np
import pytest
from scipy import signal

from controller import kinematics as K
from controller.emg import activation as emg_activation
from controller.decoupling import Decoupler
from controller.errors import InputError
from controller.gravity import GravityModel
from protocols import spec
from server.devices.clock import SimClock
from server.devices import open_device
from server.devices.base import Device, DriveState
from server.sim import DeviceParams, MockDevice, Move, Plate
from server.sim import config as patient_config

RAISED_Q = np.radians([70, 30, 40, 60, 20, 10, 10])


def run(dev: MockDevice, clock: SimClock, seconds: float, torque=None, every=None):
    """Tick the device at 1 kHz; ``torque(sample) -> motor torques``; ``every(sample)``."""
    sample = None
    for _ in range(int(round(seconds * 1000))):
        clock.advance(0.001)
        sample = dev.read()
        if torque is not None:
            dev.write(torque(sample))
        if every is not None:
            every(sample)
    return sample


def test_mock_is_a_device_and_opens_by_name():
    dev = open_device("mock", patient=None, clock=SimClock())
    assert isinstance(dev, Device)
    s = dev.read()
    assert s.angle_motor_rad.shape == (7,) and s.wrenches_in_sensor.shape == (4, 6)
    assert all(DriveState.enabled(w) for w in s.drive_status)
    with pytest.raises(InputError, match="device.*'mock' or 'mock-process' or 'mock-bilateral' or 'mock-bilateral-process' or 'can-pair' or 'can'"):
        open_device("serial")


def test_motors_off_falls_onto_its_stops_and_comes_to_rest():
    clock = SimClock()
    dev = MockDevice(patient=None, clock=clock, start_q=RAISED_Q)
    start_wrist = K.forward(dev.arm, RAISED_Q).wrist
    dev.set_brakes(False)
    speeds = []
    run(dev, clock, 10.0, every=lambda s: speeds.append(float(np.max(np.abs(dev.world.vd)))))
    q = dev.world.qd
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(dev.world.vd))
    assert max(speeds) > 1.0  # it really fell
    assert max(speeds[-1000:]) < 0.02  # and is at rest for the last second
    lo, hi = dev.arm.joint_limits_rad.T
    assert np.all(q > lo - math.radians(3)) and np.all(q < hi + math.radians(3))  # stops hold
    assert K.forward(dev.arm, q).wrist[2] < start_wrist[2] - 0.1


def test_gravity_compensation_holds_the_wrist_within_1_mm_for_10_s():
    clock = SimClock()
    dev = MockDevice(patient=None, clock=clock, start_q=RAISED_Q)
    # the simulated device's own gravity (its model error included): the physics agrees with it
    dec, grav = Decoupler(dev.arm), GravityModel(dev.true_arm)
    start = K.forward(dev.arm, RAISED_Q).wrist
    dev.set_brakes(False)
    drift = []

    def compensate(sample):
        q = dec.joint_angles(sample.angle_motor_rad)
        drift.append(float(np.linalg.norm(K.forward(dev.arm, dev.world.qd).wrist - start)))
        return dec.motor_torques(grav.torque(q))

    run(dev, clock, 10.0, torque=compensate)
    print(f"gravity compensation: worst wrist drift {max(drift) * 1000:.3f} mm over 10 s")
    assert max(drift) < 1e-3


def test_brakes_hold_even_against_motor_torque():
    clock = SimClock()
    dev = MockDevice(patient=None, clock=clock, start_q=RAISED_Q)
    dev.write(np.full(7, 0.05))
    run(dev, clock, 2.0)
    np.testing.assert_array_equal(dev.world.qd, RAISED_Q)


def test_free_device_conserves_energy_without_friction_and_damping():
    clock = SimClock()
    dev = MockDevice(patient=None, clock=clock, start_q=RAISED_Q, params=DeviceParams().without_losses())
    dev.set_brakes(False)
    e0 = dev.world.energy()
    rest = MockDevice(patient=None, clock=SimClock(), start_q=np.zeros(7)).world.energy()
    errors = []
    run(dev, clock, 10.0, every=lambda s: errors.append(abs(dev.world.energy() - e0)))
    relative = max(errors) / (e0 - rest)
    print(f"energy: worst deviation {relative:.4%} of the {e0 - rest:.2f} J available to motion over 10 s")
    assert relative < 0.005


@pytest.fixture(scope="module")
def manual_reach():
    """Patient p01 rests for 2 s, then reaches to chapter 4's target 1 with the motors off
    (manual mode; the enable switch releases the brakes, as in chapter 4)."""
    clock = SimClock()
    dev = MockDevice("p01_mild", clock=clock)
    cfg = dev.cfg
    rest_emg = []
    run(dev, clock, 2.0, every=lambda s: rest_emg.append(s.emg_v))
    end = dev.perform([Move(spec.peg_target(1, cfg.device_height_m, cfg.side, standoff_m=0.03)), Move(None)])
    rec = {"force": [], "torque": [], "enable": [], "emg": [], "act": []}

    def log(s):
        dev.set_brakes(not s.enable)
        rec["force"].append(np.linalg.norm(s.wrenches_in_sensor[:, :3] - dev.sensor_bias[:, :3], axis=1))
        rec["torque"].append(np.linalg.norm(s.wrenches_in_sensor[:, 3:] - dev.sensor_bias[:, 3:], axis=1))
        rec["enable"].append(s.enable)
        rec["emg"].append(s.emg_v)
        rec["act"].append(np.repeat(dev.patient.activation[None], len(s.emg_v), axis=0))

    run(dev, clock, end - dev.t + 1.0, every=log)
    out = {k: (np.vstack(v) if k in ("emg", "act") else np.array(v)) for k, v in rec.items()}
    out["rest_emg"] = np.vstack(rest_emg)
    return dev, out


def test_manual_reach_needs_tens_of_newtons_at_the_straps(manual_reach):
    dev, rec = manual_reach
    on = rec["enable"]
    assert on.sum() > 2000  # pressed for the trial, released at its end
    assert not on[-100:].any()
    mean, peak = rec["force"][on].mean(axis=0), rec["force"][on].max(axis=0)
    torque = rec["torque"][on].mean(axis=0)
    print("manual reach to target 1: mean force (N) upper %.1f forearm %.1f handle %.1f tip %.1f; "
          "max %.0f %.0f %.0f %.0f; mean torque (N m) %.2f %.2f %.2f %.2f" % (*mean, *peak, *torque))
    assert np.all(mean[:3] > 5.0) and np.all(peak[:3] > 15.0)  # tens of newtons carrying the device
    assert mean[:3].sum() > 30.0
    assert mean[3] < 1.0  # nothing touches the tip


def test_the_emg_hum_has_its_configured_amplitude():
    """The 60 Hz line: a peak in the resting spectrum with the configured amplitude. The shipped
    patients' hum (1 % of the MVC per 10 kOhm) hides under a resting muscle's own EMG, so this
    patient has fifty times more, as an unshielded room would give."""
    from dataclasses import replace

    from server.sim import config as patient_config

    clock = SimClock()
    dev = MockDevice(replace(patient_config.load("p01_mild"), emg_hum_v=0.50), clock=clock)
    rest_emg = []
    run(dev, clock, 2.0, every=lambda s: rest_emg.append(s.emg_v))
    rest = np.vstack(rest_emg)
    fs = dev.emg.rate_hz
    rest_f, rest_psd = signal.welch(rest, fs=fs, nperseg=2048, axis=0)
    near = (np.abs(rest_f - 60.0) > 3) & (np.abs(rest_f - 60.0) < 15)
    phasor = np.exp(-2j * np.pi * 60.0 * np.arange(len(rest)) / fs)
    expected = dev.cfg.emg_hum_v * np.array([m.electrode_impedance_kohm for m in dev.cfg.muscles]) / 10.0
    for ch in range(rest.shape[1]):
        line = rest_psd[np.argmin(np.abs(rest_f - 60.0)), ch]
        assert line > 2 * np.median(rest_psd[near, ch]), "the 60 Hz hum line"
        amplitude = 2 * abs(np.mean(rest[:, ch] * phasor))
        # the EMG itself adds noise to this estimate: std about 2 rms(x) / sqrt(2 N)
        noise = 2 * np.std(rest[:, ch]) / np.sqrt(2 * len(rest))
        assert abs(amplitude - expected[ch]) < 4 * noise + 0.1 * expected[ch]


def test_emg_spectrum_and_envelope(manual_reach):
    dev, rec = manual_reach
    fs = dev.emg.rate_hz
    raw, act = rec["emg"], rec["act"]
    freqs, psd = signal.welch(raw, fs=fs, nperseg=2048, axis=0)
    for ch in range(raw.shape[1]):
        if np.std(act[int(0.5 * fs):, ch]) <= 0.02:
            continue  # a quiet muscle's channel is the amplifier's white noise
        p = psd[:, ch].copy()
        p[np.abs(freqs - 60.0) < 3] = 0.0  # without the hum line
        # surface EMG's power sits in 50-150 Hz: its median frequency there (the argmax of a
        # broad, flat-topped spectrum's estimate wanders: it was 154 Hz on one channel)
        band = (freqs >= 20.0) & (freqs <= 450.0)
        cum = np.cumsum(p[band])
        assert 50.0 <= freqs[band][np.searchsorted(cum, cum[-1] / 2)] <= 150.0
    env = emg_activation.envelope(raw, fs)
    skip = int(0.5 * fs)
    rs = []
    lags = range(0, int(0.1 * fs), int(0.005 * fs))  # the 5 Hz low-pass delays the envelope by ~45 ms
    for ch in range(raw.shape[1]):
        if np.std(act[skip:, ch]) > 0.02:
            rs.append(max(np.corrcoef(env[skip + k:, ch], act[skip:len(act) - k, ch])[0, 1] for k in lags))
    print("envelope vs activation r (best lag within 100 ms) per active channel:", np.round(rs, 3))
    # the EMG's noise is multiplicative (its envelope of a steady activation varies about 20 %
    # through a 5 Hz low-pass), so a channel whose activation varies little correlates less
    assert len(rs) >= 4 and min(rs) >= 0.85 and np.median(rs) >= 0.95


def test_tip_sensor_reads_the_plate_during_a_peg_insertion():
    """With gravity compensation on, the patient reaches target 3 and pushes the peg in."""
    clock = SimClock()
    dev = MockDevice("p01_mild", clock=clock)
    cfg = dev.cfg
    dec, grav = Decoupler(dev.arm), GravityModel(dev.arm)
    face = spec.peg_target(3, cfg.device_height_m, cfg.side)
    axis = face[:3, :3] @ np.array([0.0, 0.0, -1.0])
    dev.plates.append(Plate(center=face[:3, 3], axis=axis))
    pre = spec.peg_target(3, cfg.device_height_m, cfg.side, standoff_m=0.04)
    deep = spec.peg_target(3, cfg.device_height_m, cfg.side, standoff_m=-0.05)
    end = dev.perform([Move(pre, dwell_s=0.3), Move(deep, duration_s=1.0, dwell_s=0.3), Move(pre, duration_s=0.6),
                       Move(None)])
    tip = []

    def step(s):
        dev.set_brakes(not s.enable)
        tip.append(np.linalg.norm(s.wrenches_in_sensor[3, :3] - dev.sensor_bias[3, :3]))
        return dec.motor_torques(grav.torque(dec.joint_angles(s.angle_motor_rad)))

    run(dev, clock, end + 0.5, torque=step)
    tip = np.array(tip)
    print(f"tip sensor: peak {tip.max():.1f} N during the insertion, {tip[:500].max():.2f} N before")
    assert tip[:500].max() < 1.0
    assert tip.max() > 3.0


def test_same_seed_same_run():
    def trial():
        clock = SimClock()
        dev = MockDevice("p02_moderate", clock=clock)
        dev.perform([Move(spec.peg_target(3, 0.89, "right", 0.05)), Move(None)])
        dev.set_brakes(False)
        return run(dev, clock, 1.5)
    a, b = trial(), trial()
    np.testing.assert_array_equal(a.angle_motor_rad, b.angle_motor_rad)
    np.testing.assert_array_equal(a.emg_v, b.emg_v)


def test_every_shipped_patient_loads_and_differs():
    cfgs = [patient_config.load(n) for n in patient_config.shipped()]
    assert len(cfgs) >= 3
    assert len({c.id for c in cfgs}) == len(cfgs)
    assert {c.side for c in cfgs} == {"right", "left"}
    dev = MockDevice(cfgs[0].source, clock=SimClock())
    truth = dev.patient.ground_truth()
    assert truth["id"] == cfgs[0].id and len(truth["muscles"]) == 7


def test_bad_patient_files_name_the_field(tmp_path):
    good = (patient_config.PATIENTS_DIR / "p01_mild.toml").read_text()
    cases = {
        "upper_arm_m = 0.295": ("upper_arm_m = 0.95", "anthropometry.upper_arm_m"),
        'side = "right"': ('side = "up"', "side"),
        "emd_s = 0.070": ("emd_s = 0.3", "emg.emd_s"),
        "f_max_n = 1000": ("f_max_n = -4", "muscles.biceps.f_max_n"),
    }
    for old, (new, field) in cases.items():
        path = tmp_path / "bad.toml"
        path.write_text(good.replace(old, new, 1))
        with pytest.raises(InputError) as info:
            patient_config.load(path)
        assert info.value.field == field and "allowed" in str(info.value)
    with pytest.raises(InputError, match="patient"):
        patient_config.load("nobody")
    with pytest.raises(InputError, match="side"):
        MockDevice("p01_mild", side="left")
