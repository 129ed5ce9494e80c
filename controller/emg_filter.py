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

from controller import jit, validate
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


@jit.kernel
def envelope_last_kernel(pre, post, zi_pre, zi_post, block, inv_mvc, last) -> None:
    """``envelope_kernel`` keeping only the block's last envelope value per channel (``last``)."""
    for i in range(block.shape[0]):
        for c in range(block.shape[1]):
            x = block[i, c]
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
            last[c] = x * inv_mvc[c]


@jit.kernel
def envelope_kernel(pre, post, zi_pre, zi_post, block, inv_mvc, out) -> None:
    """Steps 1-5 on a block (samples x channels) with carried state: each second-order section
    in scipy's direct form II transposed (``sosfilt``: y = b0 x + z0; z0 = b1 x - a1 y + z1;
    z1 = b2 x - a2 y), rectification between the two cascades, 1 / MVC after. Writes the
    envelope of the block's samples into ``out`` (samples x channels)."""
    for i in range(block.shape[0]):
        for c in range(block.shape[1]):
            x = block[i, c]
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
            out[i, c] = x * inv_mvc[c]


class Envelope:
    """The cascade on consecutive blocks (steps 1-5), state carried between calls (compiled:
    ``envelope_kernel``; equal to ``envelope`` on the whole signal, tests)."""

    def __init__(self, rate_hz: float, channels: int, mvc_v=None):
        self.pre, self.post = cascade(rate_hz)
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
