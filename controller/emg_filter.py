"""Neural activation module, section 6.1.1: raw EMG -> muscle activation.

The cascade of the dissertation, per channel: 1) 20 Hz high-pass, 2) 60 Hz notch, 3) full-wave
rectification, 4) 5 Hz low-pass, 5) normalisation to the maximal voluntary contraction (MVC),
6) the non-linear gain a = (A^u - 1) / (A - 1).

The dissertation gives the corner frequencies but not the filter orders; the code uses 2nd-order
Butterworth sections (high-pass and low-pass) and an IIR notch with Q = 30 (a 2 Hz wide
notch), from scipy.signal. ``Envelope`` runs the cascade on blocks with carried filter state,
for the 1 kHz loop; ``envelope`` runs it on a whole recording.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from controller import validate
from controller.errors import InputError

HIGH_PASS_HZ = 20.0
NOTCH_HZ = 60.0
NOTCH_Q = 30.0
LOW_PASS_HZ = 5.0


def cascade(rate_hz: float):
    """The (pre-rectification sos, post-rectification sos) filters for a sampling rate."""
    rate_hz = validate.scalar(rate_hz, "rate_hz", 2 * 3 * NOTCH_HZ, 1e6, " Hz")
    hp = signal.butter(2, HIGH_PASS_HZ, "highpass", fs=rate_hz, output="sos")
    b, a = signal.iirnotch(NOTCH_HZ, NOTCH_Q, fs=rate_hz)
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


def envelope(raw_v: np.ndarray, rate_hz: float, mvc_v=None) -> np.ndarray:
    """Steps 1-5 on a whole recording (samples x channels): the normalised envelope u(t).

    ``mvc_v``: each channel's envelope at maximal voluntary contraction; None leaves it in volts."""
    raw = np.asarray(raw_v, dtype=float)
    if raw.ndim != 2:
        raise InputError("raw_v", f"has shape {raw.shape}", "(samples, channels)")
    pre, post = cascade(rate_hz)
    env = signal.sosfilt(post, np.abs(signal.sosfilt(pre, raw, axis=0)), axis=0)
    if mvc_v is not None:
        env = env / validate.vector(mvc_v, "mvc_v", raw.shape[1])
    return env


class Envelope:
    """The cascade on consecutive blocks (steps 1-5), state carried between calls."""

    def __init__(self, rate_hz: float, channels: int, mvc_v=None):
        self.pre, self.post = cascade(rate_hz)
        self.rate_hz = float(rate_hz)
        self.channels = int(channels)
        self.zi_pre = np.zeros((self.pre.shape[0], 2, channels))
        self.zi_post = np.zeros((self.post.shape[0], 2, channels))
        self.mvc = np.ones(channels) if mvc_v is None else validate.vector(mvc_v, "mvc_v", channels)
        self.last = np.zeros(channels)

    def push(self, block_v: np.ndarray) -> np.ndarray:
        """Filter a block (samples x channels); returns the envelope of its samples."""
        block = np.asarray(block_v, dtype=float)
        if block.size == 0:
            return np.zeros((0, self.channels))
        if block.ndim != 2 or block.shape[1] != self.channels:
            raise InputError("block_v", f"has shape {block.shape}", f"(samples, {self.channels})")
        x, self.zi_pre = signal.sosfilt(self.pre, block, axis=0, zi=self.zi_pre)
        y, self.zi_post = signal.sosfilt(self.post, np.abs(x), axis=0, zi=self.zi_post)
        y = y / self.mvc
        self.last = y[-1]
        return y


def mean_abs_gain() -> float:
    """E|x| / rms(x) of Gaussian noise, sqrt(2/pi): the envelope of unit-RMS EMG."""
    return math.sqrt(2.0 / math.pi)
