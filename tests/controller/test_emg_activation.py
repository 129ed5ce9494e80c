"""Section 6.1.1's activation cascade (controller/emg/activation.py): streaming equals batch,
batch equals an independent scipy design of the same cascade, the cascade does what its stages
mean (hum notched, the EMG band passed, the envelope of unit-RMS noise sqrt(2/pi)), MVC from a
recorded effort, the channel check on real and on broken EMG, and bad input refused by name."""

import math
import os

import numpy as np
import pytest
from scipy import signal

from controller.emg import activation as A
from controller.errors import InputError
from server.storage.mocap import read_c3d_analogs

HERE = os.path.dirname(os.path.abspath(__file__))
C3D = os.path.join(HERE, "..", "data", "mocap", "markers_analogs.c3d")
MUSCLES = ["Delt_ant", "Delt_med", "Delt_post", "Biceps", "Triceps", "Pec"]
FS = 2000.0


def _independent(raw, fs, notch_hz):
    """The same cascade designed and run another way: transfer functions (b, a) by lfilter,
    stage by stage, instead of second-order sections through our compiled kernel."""
    b_hp, a_hp = signal.butter(2, 20.0 / (fs / 2), "highpass")
    w0 = notch_hz / (fs / 2)
    b_n, a_n = signal.iirnotch(w0, 30.0)
    b_lp, a_lp = signal.butter(2, 5.0 / (fs / 2), "lowpass")
    x = signal.lfilter(b_n, a_n, signal.lfilter(b_hp, a_hp, raw, axis=0), axis=0)
    return signal.lfilter(b_lp, a_lp, np.abs(x), axis=0)


@pytest.mark.parametrize("notch_hz", [60.0, 50.0])
def test_streaming_equals_batch_and_batch_equals_an_independent_design(notch_hz):
    rng = np.random.default_rng(3)
    raw = rng.standard_normal((8000, 4)) * np.array([1e-4, 3e-4, 5e-5, 1e-3])
    raw += 2e-4 * np.sin(2 * np.pi * notch_hz * np.arange(len(raw)) / FS)[:, None]  # mains pickup
    mvc = np.array([2e-4, 5e-4, 1e-4, 1e-3])
    batch = A.envelope(raw, FS, mvc, notch_hz=notch_hz)
    stream = A.Envelope(FS, 4, mvc, notch_hz=notch_hz)
    got, i = [], 0
    while i < len(raw):  # blocks of the sizes the loop sees (0 to 4 samples) and a long one
        k = int(rng.integers(0, 5)) if i < 6000 else 500
        got.append(stream.push(raw[i:i + k]))
        i += k
    assert np.abs(np.vstack(got) - batch).max() < 1e-9
    ref = _independent(raw, FS, notch_hz) / mvc
    assert np.abs(ref - batch).max() < 1e-9 * max(1.0, np.abs(ref).max())
    a = A.activation(raw, FS, mvc, shape_a=0.5, notch_hz=notch_hz)  # step 6 on the clipped envelope
    u = np.clip(batch, 0, 1)
    assert np.abs(a - (0.5 ** u - 1) / (0.5 - 1)).max() < 1e-12 and a.min() >= 0 and a.max() <= 1


def test_the_cascade_notches_the_mains_passes_the_emg_band_and_scales_noise_as_a_mean_of_abs():
    pre, _ = A.cascade(FS, 60.0)
    f, h = signal.sosfreqz(pre, worN=[5.0, 60.0, 100.0, 200.0], fs=FS)
    gain_db = 20 * np.log10(np.abs(h))
    assert gain_db[0] == pytest.approx(40 * math.log10(5 / 20), abs=0.5)  # 2nd order: 40 dB a decade below 20 Hz
    assert gain_db[1] < -30  # the hum
    assert abs(gain_db[2]) < 0.5 and abs(gain_db[3]) < 0.5  # the EMG band passes
    rng = np.random.default_rng(1)
    noise = rng.standard_normal((40000, 1))  # unit RMS, white
    env = A.envelope(noise, FS)[4000:, 0]
    # white noise through the pre-filter keeps ~(1 - 20 / 1000) of its power: RMS ~0.99
    assert env.mean() == pytest.approx(A.mean_abs_gain() * math.sqrt(1 - 20 / 1000 - 2 / 1000), rel=0.03)


def test_the_nonlinear_gain_is_the_identity_at_a_one_and_bends_the_right_way():
    u = np.linspace(0, 1, 11)
    assert np.allclose(A.nonlinear_gain(u, 1.0), u)
    low, high = A.nonlinear_gain(u, 0.05), A.nonlinear_gain(u, 20.0)
    assert low[0] == 0 and high[0] == 0 and low[-1] == pytest.approx(1) and high[-1] == pytest.approx(1)
    assert np.all(low[1:-1] > u[1:-1]) and np.all(high[1:-1] < u[1:-1])  # A < 1 lifts small efforts
    assert np.all(np.diff(low) > 0) and np.all(np.diff(high) > 0)


def test_mvc_from_a_sustained_effort_is_its_envelope_and_a_spike_does_not_set_it():
    rng = np.random.default_rng(5)
    n = int(4 * FS)
    amp = np.full(n, 1e-5)
    amp[int(1.5 * FS):int(2.5 * FS)] = 1e-3  # a 1 s maximal effort, 1 mV RMS
    raw = rng.standard_normal((n, 1)) * amp[:, None]
    raw[int(3.5 * FS)] += 0.05  # one 50 mV artefact
    mvc = A.mvc_from_effort(raw, FS, window_s=0.5)
    assert mvc[0] == pytest.approx(1e-3 * A.mean_abs_gain(), rel=0.08)
    with pytest.raises(InputError, match="show no effort") as e:
        A.mvc_from_effort(np.zeros((n, 2)), FS)
    assert e.value.field == "raw_v"


def test_real_emg_envelopes_are_within_zero_and_one_after_mvc_and_its_dead_channel_is_found():
    """The pyomeca box lift (Delsys, 2 kHz): six muscles, normalised by each one's largest
    half-second in the recording (it holds no MVC trial), and one channel with nothing on it."""
    rate, names, volts = read_c3d_analogs(C3D, MUSCLES + ["Sensor 12"])
    assert rate == FS and volts.shape == (11600, 7)
    checks = A.check_channels(volts, rate, names)
    assert [c["ok"] for c in checks] == [True] * 6 + [False]
    assert "flat" in checks[-1]["problems"][0]
    emg = volts[:, :6]
    mvc = A.mvc_from_effort(emg, rate)
    a = A.activation(emg, rate, mvc, shape_a=0.5)
    assert a.min() >= 0.0 and a.max() <= 1.0
    u = A.envelope(emg, rate, mvc)
    assert np.mean(u < 0) < 0.02 and u.min() > -0.05  # the low-pass's ringing, clipped by activation
    assert np.all(u.max(axis=0) > 0.9)  # each muscle's effort reaches its calibration


def test_the_channel_check_finds_hum_saturation_and_drift_and_passes_clean_emg():
    rng = np.random.default_rng(2)
    t = np.arange(int(3 * FS)) / FS
    emg = signal.sosfilt(signal.butter(4, [30, 300], "bandpass", fs=FS, output="sos"), rng.standard_normal(len(t)))
    emg *= 1e-4 / emg.std()
    hum = emg * 0.1 + 1e-3 * np.sin(2 * np.pi * 60 * t)
    clipped = np.clip(emg * 8, -3e-4, 3e-4)
    drift = emg * 0.2 + 2e-3 * np.sin(2 * np.pi * 0.7 * t)
    checks = A.check_channels(np.column_stack([emg, hum, clipped, drift]), FS, ["ok", "hum", "clip", "drift"])
    by = {c["channel"]: c for c in checks}
    assert by["ok"]["ok"] and not by["ok"]["problems"]
    assert not by["hum"]["ok"] and "mains hum" in by["hum"]["problems"][0]
    assert not by["clip"]["ok"] and "saturated" in by["clip"]["problems"][0]
    assert not by["drift"]["ok"] and "drift" in by["drift"]["problems"][0]
    # on 50 Hz mains the 60 Hz line is not hum
    assert A.check_channels(hum[:, None], FS, notch_hz=50.0)[0]["mains_fraction"] < 0.1


@pytest.mark.parametrize("call, field", [
    (lambda: A.envelope(np.zeros(10), FS), "raw_v"),
    (lambda: A.envelope(np.full((10, 2), np.nan), FS), "raw_v"),
    (lambda: A.envelope(np.zeros((10, 2)), FS, notch_hz=55.0), "notch_hz"),
    (lambda: A.envelope(np.zeros((10, 2)), 100.0), "rate_hz"),
    (lambda: A.mvc_from_effort(np.ones((10, 2)), FS, window_s=0.5), "raw_v"),
    (lambda: A.check_channels(np.zeros((100, 2)), FS, names=["one"]), "names"),
])
def test_bad_input_is_refused_naming_the_field(call, field):
    with pytest.raises(InputError) as e:
        call()
    assert e.value.field == field


def test_at_rest_only_the_channel_whose_hum_stands_out_is_refused():
    """A resting patient's channels are the amplifier's noise and some hum, so "mostly hum" says
    nothing; an electrode half off picks up many times the others' hum (its impedance)."""
    rng = np.random.default_rng(3)
    t = np.arange(int(3 * FS)) / FS
    noise = 5e-3 * rng.standard_normal((len(t), 5))
    hum = np.sin(2 * np.pi * 60 * t + rng.uniform(0, 6, (5, 1))).T * np.array([6e-3, 8e-3, 5e-3, 7e-3, 0.15])
    checks = A.check_channels(noise + hum, FS, ["a", "b", "c", "d", "off"], resting=True)
    assert [c["ok"] for c in checks] == [True] * 4 + [False]
    assert "times the other channels'" in checks[-1]["problems"][0] and checks[-1]["hum_ratio"] > 15
    # not at rest, every channel here is mostly hum: refused
    assert not any(c["ok"] for c in A.check_channels(noise + hum, FS))
