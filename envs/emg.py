"""EMG model (DESIGN.md §5 "EMG"): muscle activation stands in for EMG.

Two paths, selected by `source`:
- ``"activation"``: the envelope is the activation itself (0–1, already MVC-normalised).
- ``"raw"``: raw EMG as activation-modulated Gaussian noise plus sensor noise (seeded), full-wave
  rectified and low-pass filtered (2nd-order Butterworth, the usual 4–10 Hz linear envelope of
  surface EMG; Winter 2009, *Biomechanics and Motor Control of Human Movement*, §10.3), then
  divided by the envelope of a maximum voluntary contraction (MVC).

The raw path runs in a compiled kernel (envs/_kernels.py) with SciPy's `lfilter` arithmetic, on
Gaussian noise drawn ahead from the model's own generator in large blocks: per call the same
numbers in the same order as one `standard_normal((2, samples, channels))` draw per call, so the
output is that of the former lfilter code for the same calls (~28 -> ~7 µs per 2-sample call).
The noise layout follows the calls, so grouping the same samples into other blocks gives other
(equally distributed) noise.

The MVC reference is the expected rectified raw signal at full activation,
E|x| = σ·sqrt(2/π) with σ = sqrt(1 + noise_ratio²); this is what an MVC trial of the same model
would measure, so an MVC-normalised envelope reads ≈ activation plus a noise floor.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from scipy import signal

from esc_testbed.envs import _kernels

#: Order of the envelope low-pass filter (Winter 2009 §10.3 uses 2nd-order Butterworth). One
#: biquad, so the transfer-function form is well conditioned and `lfilter`'s direct form II
#: transposed (compiled: envs/_kernels.emg_envelope) runs it.
ENVELOPE_FILTER_ORDER = 2
#: Samples of noise (per channel, per noise source) drawn ahead at a time.
NOISE_BLOCK_SAMPLES = 256


class EmgModel:
    """Streaming EMG of `n_muscles` channels sampled at `sample_rate_hz`."""

    def __init__(self, n_muscles: int, sample_rate_hz: float, rng: np.random.Generator,
                 source: Literal["raw", "activation"] = "raw", noise_ratio: float = 0.05,
                 envelope_cutoff_hz: float = 6.0) -> None:
        if envelope_cutoff_hz >= sample_rate_hz / 2:
            raise ValueError(f"envelope_cutoff_hz = {envelope_cutoff_hz}: must be below the Nyquist "
                             f"frequency {sample_rate_hz / 2:g} Hz")
        self.source = source
        self.noise_ratio = float(noise_ratio)
        self._rng = rng  # the model's own: it draws ahead of use
        self._noise = np.zeros(0)  # drawn ahead, not yet used (kept across reset)
        self._noise_used = 0
        self._b, self._a = signal.butter(ENVELOPE_FILTER_ORDER, envelope_cutoff_hz, fs=sample_rate_hz)
        self._coef = _kernels.biquad_coefficients(self._b, self._a)
        self._mvc_envelope = float(np.sqrt(2.0 / np.pi) * np.sqrt(1.0 + noise_ratio**2))
        self._n = n_muscles
        self.reset()

    def reset(self) -> None:
        # Filter state for a signal that has been at the noise floor forever.
        floor = np.sqrt(2.0 / np.pi) * self.noise_ratio
        zi = signal.lfilter_zi(self._b, self._a)  # steady state for a unit step
        self._zi = zi[:, None] * floor * np.ones(self._n)[None, :]
        self.raw = np.zeros(self._n)
        self.envelope = np.zeros(self._n)

    def update(self, activation: np.ndarray, calls: Sequence[int] | None = None) -> np.ndarray:
        """Advance over a block of samples, activation shape (samples, n_muscles).

        Returns the MVC-normalised envelope of every sample; the last sample is kept in
        `.envelope` and the raw EMG in `.raw`. Processing in blocks keeps the per-sample cost low.
        ``calls``: the sample counts of the consecutive calls the block stands for (default one
        call): the output is theirs, noise included, in one pass.
        """
        if type(activation) is not np.ndarray or activation.dtype != np.float64 or activation.ndim != 2:
            activation = np.atleast_2d(np.asarray(activation, dtype=float))
        if activation.ndim != 2 or activation.shape[1] != self._n:
            raise ValueError(f"activation shape {activation.shape}: expected (samples, {self._n})")
        if self.source == "activation":
            self.raw = activation
            self.envelope = activation[-1].copy()
            return activation
        if not activation.flags.c_contiguous:
            activation = np.ascontiguousarray(activation)
        calls = np.array([len(activation)] if calls is None else calls, dtype=np.int64)
        if calls.sum() != len(activation) or np.any(calls < 0):
            raise ValueError(f"calls {calls.tolist()} do not add up to {len(activation)} samples")
        count = 2 * activation.size
        start = self._noise_used
        if start + count > len(self._noise):  # draw ahead: the same stream as per-call draws
            ahead = max(count, 2 * NOISE_BLOCK_SAMPLES * self._n)
            self._noise = np.concatenate((self._noise[start:], self._rng.standard_normal(ahead)))
            start = 0
        self._noise_used = start + count
        out = np.empty((2, *activation.shape))
        _kernels.emg_envelope(activation, calls, self._noise, start, self.noise_ratio, self._coef,
                              self._zi, self._mvc_envelope, out)
        self.raw, envelopes = out
        self.envelope = envelopes[-1]
        return envelopes
