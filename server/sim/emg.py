"""Raw surface EMG synthesised from muscle activations (the mock's amplifier output, volts).

Per channel: v(t) = A_mvc a(t) n(t) + hum(t) + baseline(t), where
- n(t): unit-RMS band-limited Gaussian noise, white noise through a 2nd-order high-pass at
  40 Hz and a 2nd-order low-pass at 150 Hz, so the spectrum peaks near 80 Hz (surface EMG's
  power sits in 50-150 Hz);
- hum(t): 60 Hz mains pickup, amplitude hum_v x (electrode impedance / 10 kOhm), its own phase;
- baseline(t): white amplifier noise, baseline_v RMS.
The noise is generated in 0.1 s blocks (independent of the activation), so each physics
step only scales and adds.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from controller import jit
from server.sim.config import PatientConfig

_HP_HZ, _LP_HZ = 40.0, 150.0
BLOCK_S = 0.1  # noise is made 0.1 s at a time (small blocks: no long step in a 1 kHz loop)


class EmgSynth:
    def __init__(self, cfg: PatientConfig, rng: np.random.Generator):
        self.rate_hz = cfg.emg_rate_hz
        self.n = len(cfg.muscles)
        self.mvc_v = np.array([m.emg_mvc_v for m in cfg.muscles])
        self.hum_v = cfg.emg_hum_v * np.array([m.electrode_impedance_kohm for m in cfg.muscles]) / 10.0
        self.baseline_v = cfg.emg_baseline_v
        self.phase = rng.uniform(0, 2 * math.pi, self.n)
        self.rng = rng
        self.sos = np.vstack([signal.butter(2, _HP_HZ, "highpass", fs=self.rate_hz, output="sos"),
                              signal.butter(2, _LP_HZ, "lowpass", fs=self.rate_hz, output="sos")])
        self.zi = np.zeros((self.sos.shape[0], 2, self.n))
        probe = signal.sosfilt(self.sos, rng.standard_normal(200_000))
        self.unit = 1.0 / float(np.std(probe[1000:]))
        self.block = np.empty((0, self.n))
        self.pos = 0
        self.sample_index = 0  # samples emitted so far (sets the hum's phase)

    def _noise(self, k: int) -> np.ndarray:
        if self.pos + k > len(self.block):
            white = self.rng.standard_normal((max(k, int(self.rate_hz * BLOCK_S)), self.n))
            fresh, self.zi = signal.sosfilt(self.sos, white, axis=0, zi=self.zi)
            self.block = np.vstack([self.block[self.pos:], fresh * self.unit])
            self.pos = 0
        out = self.block[self.pos:self.pos + k]
        self.pos += k
        return out

    def samples(self, activation: np.ndarray, k: int) -> np.ndarray:
        """``k`` raw samples (k, channels) at the given activation (held over the samples)."""
        start = self.sample_index
        self.sample_index += k
        base = self.rng.standard_normal((k, self.n))  # drawn before a new noise block, as always
        out = np.empty((k, self.n))
        emg_kernel(self.mvc_v, activation, self._noise(k), self.hum_v, self.phase, float(start), self.rate_hz,
                   self.baseline_v, base, out)
        return out


@jit.kernel
def emg_kernel(mvc_v, activation, noise, hum_v, phase, start, rate_hz, baseline_v, base, out) -> None:
    """v = A_mvc a n + hum + baseline, per sample and channel (the module's model)."""
    w = 2 * math.pi * 60.0
    for i in range(out.shape[0]):
        t = (start + i) / rate_hz
        for c in range(out.shape[1]):
            out[i, c] = mvc_v[c] * activation[c] * noise[i, c] + hum_v[c] * math.sin(w * t + phase[c]) + \
                baseline_v * base[i, c]


@jit.warms
def _warm() -> None:
    z = np.zeros(2)
    emg_kernel(z, z, np.zeros((1, 2)), z, z, 0.0, 2000.0, 0.0, np.zeros((1, 2)), np.zeros((1, 2)))
