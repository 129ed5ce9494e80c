"""Neural activation module, section 6.1.1: raw EMG -> muscle activation.

The cascade of the dissertation, per channel: 1) 20 Hz high-pass, 2) 60 Hz notch (50 Hz where
the mains is), 3) full-wave rectification, 4) 5 Hz low-pass, 5) normalisation to the maximal
voluntary contraction (MVC), 6) the non-linear gain a = (A^u - 1) / (A - 1).

The dissertation gives the corner frequencies but not the filter orders; the code uses 2nd-order
Butterworth sections (high-pass and low-pass) and an IIR notch with Q = 30 (a 2 Hz wide
notch), from scipy.signal. ``Envelope`` runs the cascade on blocks with carried filter state,
for the 1 kHz loop; ``envelope`` runs it on a whole recording; ``activation`` is steps 1-6 on a
whole recording, ``mvc_from_effort`` the MVC from a recorded maximal effort, and
``check_channels`` finds a channel not worth fitting on (flat, saturated, mostly mains hum,
mostly drift).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from controller import jit, validate
from controller.errors import InputError

HIGH_PASS_HZ = 20.0
NOTCH_HZ = 60.0
MAINS_HZ = (50.0, 60.0)
NOTCH_Q = 30.0
LOW_PASS_HZ = 5.0
CHECK_WINDOW_S = 3.0  # the raw EMG the electrode check reads before a mode that uses the EMG starts


def _notch(notch_hz: float) -> float:
    if notch_hz not in MAINS_HZ:
        raise InputError("notch_hz", f"is {notch_hz!r}", "50 or 60 Hz (the mains frequency)")
    return float(notch_hz)


def cascade(rate_hz: float, notch_hz: float = NOTCH_HZ):
    """The (pre-rectification sos, post-rectification sos) filters for a sampling rate."""
    rate_hz = validate.scalar(rate_hz, "rate_hz", 2 * 3 * NOTCH_HZ, 1e6, " Hz")
    hp = signal.butter(2, HIGH_PASS_HZ, "highpass", fs=rate_hz, output="sos")
    b, a = signal.iirnotch(_notch(notch_hz), NOTCH_Q, fs=rate_hz)
    pre = np.vstack([hp, signal.tf2sos(b, a)])
    post = signal.butter(2, LOW_PASS_HZ, "lowpass", fs=rate_hz, output="sos")
    return pre, post


def nonlinear_gain(u, shape_a: float) -> np.ndarray:
    """Section 6.1.1 step 6: a = (A^u - 1) / (A - 1), A > 0; A = 1 is the identity (its limit)."""
    shape_a = validate.scalar(shape_a, "shape_a", 1e-6, 1e6)
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    if abs(shape_a - 1.0) < 1e-9:
        return u
    return (np.power(shape_a, u) - 1.0) / (shape_a - 1.0)


def _raw(raw_v) -> np.ndarray:
    raw = np.asarray(raw_v, dtype=float)
    if raw.ndim != 2 or raw.shape[0] == 0:
        raise InputError("raw_v", f"has shape {raw.shape}", "(samples, channels), at least one sample")
    if not np.all(np.isfinite(raw)):
        raise InputError("raw_v", "holds NaN or infinite samples", "finite volts")
    return raw


def envelope(raw_v: np.ndarray, rate_hz: float, mvc_v=None, notch_hz: float = NOTCH_HZ) -> np.ndarray:
    """Steps 1-5 on a whole recording (samples x channels): the normalised envelope u(t).

    ``mvc_v``: each channel's envelope at maximal voluntary contraction; None leaves it in volts."""
    raw = _raw(raw_v)
    pre, post = cascade(rate_hz, notch_hz)
    env = signal.sosfilt(post, np.abs(signal.sosfilt(pre, raw, axis=0)), axis=0)
    if mvc_v is not None:
        env = env / validate.vector(mvc_v, "mvc_v", raw.shape[1])
    return env


@jit.inline
def _sample(pre, post, zi_pre, zi_post, x, c) -> float:
    """One raw sample of channel ``c`` through steps 1-4 with carried state: each second-order
    section in scipy's direct form II transposed (``sosfilt``: y = b0 x + z0; z0 = b1 x - a1 y + z1;
    z1 = b2 x - a2 y), rectification between the two cascades."""
    for k in range(pre.shape[0]):
        y = pre[k, 0] * x + zi_pre[k, 0, c]
        zi_pre[k, 0, c] = pre[k, 1] * x - pre[k, 4] * y + zi_pre[k, 1, c]
        zi_pre[k, 1, c] = pre[k, 2] * x - pre[k, 5] * y
        x = y
    x = abs(x)
    for k in range(post.shape[0]):
        y = post[k, 0] * x + zi_post[k, 0, c]
        zi_post[k, 0, c] = post[k, 1] * x - post[k, 4] * y + zi_post[k, 1, c]
        zi_post[k, 1, c] = post[k, 2] * x - post[k, 5] * y
        x = y
    return x


@jit.kernel
def envelope_last_kernel(pre, post, zi_pre, zi_post, block, inv_mvc, last) -> None:
    """``envelope_kernel`` keeping only the block's last envelope value per channel (``last``)."""
    for i in range(block.shape[0]):
        for c in range(block.shape[1]):
            last[c] = _sample(pre, post, zi_pre, zi_post, block[i, c], c) * inv_mvc[c]


@jit.kernel
def envelope_kernel(pre, post, zi_pre, zi_post, block, inv_mvc, out) -> None:
    """Steps 1-5 on a block (samples x channels) with carried state, 1 / MVC after: the envelope
    of the block's samples into ``out`` (samples x channels)."""
    for i in range(block.shape[0]):
        for c in range(block.shape[1]):
            out[i, c] = _sample(pre, post, zi_pre, zi_post, block[i, c], c) * inv_mvc[c]


def activation(raw_v: np.ndarray, rate_hz: float, mvc_v, shape_a: float, notch_hz: float = NOTCH_HZ) -> np.ndarray:
    """Steps 1-6 on a whole recording: a(t) in [0, 1] per channel. The envelope is clipped to
    [0, 1] before the gain: the 5 Hz low-pass rings slightly below zero after a burst, and an
    effort above the calibration's is the most the muscle gives (section 6.1.1: 1 is the
    highest voluntary contraction)."""
    return nonlinear_gain(envelope(raw_v, rate_hz, mvc_v, notch_hz), shape_a)


def mvc_from_effort(raw_v: np.ndarray, rate_hz: float, window_s: float = 0.5, notch_hz: float = NOTCH_HZ) -> np.ndarray:
    """Each channel's MVC (V): the largest mean of its envelope over ``window_s`` in a recorded
    maximal effort (a sustained contraction, so one artefact's spike does not set the scale)."""
    raw = _raw(raw_v)
    window_s = validate.scalar(window_s, "window_s", 0.05, 10.0, " s")
    n = max(1, int(round(window_s * rate_hz)))
    if raw.shape[0] < n:
        raise InputError("raw_v", f"is {raw.shape[0] / rate_hz:.2f} s long", f"at least window_s = {window_s:g} s")
    env = envelope(raw, rate_hz, notch_hz=notch_hz)
    c = np.cumsum(np.vstack([np.zeros((1, raw.shape[1])), env]), axis=0)
    mvc = ((c[n:] - c[:-n]) / n).max(axis=0)
    flat = np.nonzero(~(mvc > 1e-9))[0]
    if len(flat):
        raise InputError("raw_v", f"channel(s) {', '.join(map(str, flat))} show no effort (envelope <= 1 nV)",
                         "a recorded maximal contraction on every channel")
    return mvc


# ---------------------------------------------------------------- the channel check
FLAT_RMS_V = 1e-6  # below the amplifier's noise: nothing connected, or a dead channel
SATURATED_FRACTION = 0.01  # samples at the rails
MAINS_FRACTION = 0.5  # of the 20-450 Hz power within 1 Hz of the mains and its harmonics
DRIFT_FRACTION = 0.8  # of the whole power below 20 Hz: movement artefact, an electrode lifting
HUM_RATIO = 5.0  # a channel's hum this many times the channels' median: its electrode is off (impedance) ...
HUM_SHARE = 0.2  # ... if the hum is also this much of its EMG band (a strong muscle's own 60 Hz is not hum)


def check_channels(raw_v: np.ndarray, rate_hz: float, names=None, full_scale_v: float | None = None,
                   notch_hz: float = NOTCH_HZ, resting: bool = False) -> list[dict]:
    """Per channel: {"channel", "ok", "problems": [in words], "rms_v", "mains_fraction", "hum_ratio",
    "drift_fraction", "saturated_fraction"}. ``full_scale_v``: the amplifier's rails (else the
    channel's own largest magnitude stands for them, counted only if it repeats). The hum counts
    two ways: most of a channel's EMG band (with the muscles working), and, with three channels or
    more, a channel's hum ``HUM_RATIO`` times the channels' median and ``HUM_SHARE`` of its band
    (its electrode's impedance: hum pickup grows with it, section 6.1.1's 10 kOhm). ``resting``: the EMG of a patient at rest,
    where a quiet channel is mostly the amplifier's noise and the hum, so only the second counts."""
    raw = _raw(raw_v)
    rate_hz = validate.scalar(rate_hz, "rate_hz", 2 * 3 * NOTCH_HZ, 1e6, " Hz")
    mains = _notch(notch_hz)
    names = list(names) if names is not None else [f"channel {k}" for k in range(raw.shape[1])]
    if len(names) != raw.shape[1]:
        raise InputError("names", f"has {len(names)} names", f"one per channel ({raw.shape[1]})")
    f, psd = signal.welch(raw, fs=rate_hz, nperseg=min(len(raw), int(rate_hz)), axis=0)
    band = (f >= HIGH_PASS_HZ) & (f <= min(450.0, rate_hz / 2))
    hum = np.zeros_like(f, dtype=bool)
    for h in range(1, 8):
        hum |= np.abs(f - h * mains) <= 1.0
    # the hum's amplitude: the mains line's phasor (a muscle's broadband EMG adds little to it)
    phasor = np.exp(-2j * np.pi * mains * np.arange(len(raw)) / rate_hz)
    hum_amp = 2.0 * np.abs(phasor @ (raw - raw.mean(axis=0))) / len(raw)
    live = np.sqrt(np.mean((raw - raw.mean(axis=0)) ** 2, axis=0)) >= FLAT_RMS_V
    median_hum = float(np.median(hum_amp[live])) if live.sum() >= 3 else 0.0
    out = []
    for k, name in enumerate(names):
        x = raw[:, k] - raw[:, k].mean()
        rms = float(np.sqrt(np.mean(x * x)))
        p = psd[:, k]
        total, inband = float(p.sum()), float(p[band].sum())
        rails = full_scale_v if full_scale_v is not None else float(np.abs(raw[:, k]).max())
        at_rails = float(np.mean(np.abs(raw[:, k]) >= 0.999 * rails)) if rails > 0 else 0.0
        r = {"channel": name, "rms_v": rms,
             "mains_fraction": float(p[band & hum].sum() / inband) if inband > 0 else 0.0,
             "hum_ratio": float(hum_amp[k] / median_hum) if median_hum > 0 else 1.0,
             "drift_fraction": float(p[f < HIGH_PASS_HZ].sum() / total) if total > 0 else 0.0,
             "saturated_fraction": at_rails}
        problems = []
        if rms < FLAT_RMS_V:
            problems.append(f"flat (RMS {rms:.2g} V): no signal; check that the electrode is connected")
        else:
            if at_rails > SATURATED_FRACTION:
                problems.append(f"saturated ({100 * at_rails:.1f} % of samples at {rails:.3g} V): lower the gain")
            if r["mains_fraction"] > MAINS_FRACTION and not resting:
                problems.append(f"mostly mains hum ({100 * r['mains_fraction']:.0f} % of the EMG band at "
                                f"{mains:g} Hz and harmonics): the electrode is off or its skin contact poor")
            elif r["hum_ratio"] > HUM_RATIO and r["mains_fraction"] > HUM_SHARE:
                problems.append(f"mains hum {r['hum_ratio']:.0f} times the other channels' ({mains:g} Hz and "
                                "harmonics): the electrode is off or its skin contact poor")
            if r["drift_fraction"] > DRIFT_FRACTION:
                problems.append(f"mostly drift ({100 * r['drift_fraction']:.0f} % of the power below "
                                f"{HIGH_PASS_HZ:g} Hz): movement artefact or an electrode lifting")
        r["problems"], r["ok"] = problems, not problems
        out.append(r)
    return out


class Envelope:
    """The cascade on consecutive blocks (steps 1-5), state carried between calls (compiled:
    ``envelope_kernel``; equal to ``envelope`` on the whole signal, tests)."""

    def __init__(self, rate_hz: float, channels: int, mvc_v=None, notch_hz: float = NOTCH_HZ):
        self.pre, self.post = cascade(rate_hz, notch_hz)
        self.rate_hz = float(rate_hz)
        self.channels = int(channels)
        self.zi_pre = np.zeros((self.pre.shape[0], 2, channels))
        self.zi_post = np.zeros((self.post.shape[0], 2, channels))
        self.mvc = np.ones(channels) if mvc_v is None else validate.vector(mvc_v, "mvc_v", channels)
        self.inv_mvc = 1.0 / self.mvc
        self.last = np.zeros(channels)

    def push(self, block_v: np.ndarray) -> np.ndarray:
        """Filter a block (samples x channels); returns the envelope of its samples."""
        block = np.asarray(block_v, dtype=float)
        if block.size == 0:
            return np.zeros((0, self.channels))
        if block.ndim != 2 or block.shape[1] != self.channels:
            raise InputError("block_v", f"has shape {block.shape}", f"(samples, {self.channels})")
        y = np.empty(block.shape)
        envelope_kernel(self.pre, self.post, self.zi_pre, self.zi_post, np.ascontiguousarray(block), self.inv_mvc, y)
        self.last[:] = y[-1]
        return y

    def push_last(self, block_v: np.ndarray) -> None:
        """``push`` for the loop: a block (samples x channels, float64) in, only ``last`` updated
        (no new array)."""
        if len(block_v):
            envelope_last_kernel(self.pre, self.post, self.zi_pre, self.zi_post, block_v, self.inv_mvc, self.last)


def mean_abs_gain() -> float:
    """E|x| / rms(x) of Gaussian noise, sqrt(2/pi): the envelope of unit-RMS EMG."""
    return math.sqrt(2.0 / math.pi)


@jit.warms
def _warm() -> None:
    Envelope(2000.0, 7).push_last(np.zeros((2, 7)))
