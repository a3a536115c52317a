"""EMG model (DESIGN.md §5 "EMG"): muscle activation stands in for EMG.

Two paths, selected by `source`:
- ``"activation"``: the envelope is the activation itself (0–1, already MVC-normalised).
- ``"raw"``: raw EMG as activation-modulated Gaussian noise plus sensor noise (seeded), full-wave
  rectified and low-pass filtered (2nd-order Butterworth, the usual 4–10 Hz linear envelope of
  surface EMG; Winter 2009, *Biomechanics and Motor Control of Human Movement*, §10.3), then
  divided by the envelope of a maximum voluntary contraction (MVC).

The MVC reference is the expected rectified raw signal at full activation,
E|x| = σ·sqrt(2/π) with σ = sqrt(1 + noise_ratio²); this is what an MVC trial of the same model
would measure, so an MVC-normalised envelope reads ≈ activation plus a noise floor.
"""
from __future__ import annotations

from typing import Literal

import numpy as np
from scipy import signal

#: Order of the envelope low-pass filter (Winter 2009 §10.3 uses 2nd-order Butterworth). One
#: biquad, so the transfer-function form is well conditioned and `lfilter` (4× cheaper per call
#: than `sosfilt` on these short blocks) can run it.
ENVELOPE_FILTER_ORDER = 2


class EmgModel:
    """Streaming EMG of `n_muscles` channels sampled at `sample_rate_hz`."""

    def __init__(self, n_muscles: int, sample_rate_hz: float, rng: np.random.Generator,
                 source: Literal["raw", "activation"] = "raw", noise_ratio: float = 0.05,
                 envelope_cutoff_hz: float = 6.0) -> None:
        if envelope_cutoff_hz >= sample_rate_hz / 2:
            raise ValueError(f"envelope_cutoff_hz = {envelope_cutoff_hz}: must be below the Nyquist "
                             f"frequency {sample_rate_hz / 2:g} Hz")
        self.source = source
        self.noise_ratio = noise_ratio
        self._rng = rng
        self._b, self._a = signal.butter(ENVELOPE_FILTER_ORDER, envelope_cutoff_hz, fs=sample_rate_hz)
        self._mvc_envelope = np.sqrt(2.0 / np.pi) * np.sqrt(1.0 + noise_ratio**2)
        self._n = n_muscles
        self.reset()

    def reset(self) -> None:
        # Filter state for a signal that has been at the noise floor forever.
        floor = np.sqrt(2.0 / np.pi) * self.noise_ratio
        zi = signal.lfilter_zi(self._b, self._a)  # steady state for a unit step
        self._zi = zi[:, None] * floor * np.ones(self._n)[None, :]
        self.raw = np.zeros(self._n)
        self.envelope = np.zeros(self._n)

    def update(self, activation: np.ndarray) -> np.ndarray:
        """Advance over a block of samples, activation shape (samples, n_muscles).

        Returns the MVC-normalised envelope of every sample; the last sample is kept in
        `.envelope` and the raw EMG in `.raw`. Processing in blocks keeps the per-sample cost low.
        """
        activation = np.atleast_2d(np.asarray(activation, dtype=float))
        if self.source == "activation":
            self.raw = activation
            self.envelope = activation[-1].copy()
            return activation
        noise = self._rng.standard_normal((2, *activation.shape))
        self.raw = activation * noise[0] + self.noise_ratio * noise[1]
        rectified, self._zi = signal.lfilter(self._b, self._a, np.abs(self.raw), axis=0, zi=self._zi)
        envelopes = rectified / self._mvc_envelope
        self.envelope = envelopes[-1]
        return envelopes
