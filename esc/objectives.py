"""Objective blocks that turn measured signals into the J an ESC is told.

- ``AmplitudeDetector``: HPF -> square -> high-order Butterworth LPF (paper 001 §III-B).
- ``RateLimiter``: rise/fall rate limits on the tracking error (paper 001 §III-A).
- ``discomfort_barrier`` and ``convex_sum``: paper 001 eqs. (15)-(16); ``JointObjective`` holds them.
- ``emg_area`` and ``EmgAreaAggregator``: EMG area per gait cycle by rectangular integration,
  summed over N cycles per ESC iteration (paper 000 §II-E).
- ``saturate``: ``sat_beta`` of paper 002 eq. (3).

Papers: 000 = Kumar et al., IEEE RA-L 2020 (``ankle_exo_variable_lever_esc.md``); 001 = Kumar et
al., IEEE TCST 2020 (``knee_ankle_prosthesis_gain_esc.md``); 002 = Tulsky et al.
(``cable_afo_soleus_perturbation_esc.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import signal

from ._common import FloatArray, StreamingSOS

# Paper 001 §III-B: amplitude detector corners and LPF order.
PAPER001_DETECTOR_HPF_HZ = 0.1  # first-order HPF cut-off, Hz
PAPER001_DETECTOR_LPF_HZ = 0.35  # LPF cut-off, Hz
PAPER001_DETECTOR_LPF_ORDER = 8  # "eighth order LPF"
# Paper 001 §III-A: ankle tracking-error rate limits, deg/s.
PAPER001_RATE_RISE_DEG_S = 10.0
PAPER001_RATE_FALL_DEG_S = -5.0
# Paper 001 §III-B: scaling of J_err to bring it onto J_dcmf's scale.
PAPER001_ERR_SCALE_KNEE = 0.01
PAPER001_ERR_SCALE_ANKLE = 1.0
# Paper 000 §II-E: rectangular integration step (EMG sampled at 30 Hz, §III-A), cycles per iteration.
PAPER000_EMG_DT_S = 0.033
PAPER000_CYCLES_PER_ITERATION = 3


def saturate(x: ArrayLike, beta: float) -> FloatArray | float:
    """``sat_beta(x)``: ``x`` where ``|x| <= beta``, ``sgn(x)*beta`` elsewhere (paper 002 eq. (3))."""
    if not np.isfinite(beta) or beta <= 0:
        raise ValueError(f"beta={beta!r} must be a finite number > 0 (saturation limit)")
    out = np.clip(np.asarray(x, dtype=float), -beta, beta)
    return float(out) if out.ndim == 0 else out


class AmplitudeDetector:
    """Streaming amplitude detector: first-order HPF, square, Butterworth LPF (paper 001 §III-B).

    For an input ``y0 + r*sin(omega0*t)`` with ``omega0`` well above both corners the output
    settles to ``r**2/2`` (``amplitude()`` returns ``r``). Filters are ``scipy.signal.butter``
    SOS designs run with ``sosfilt`` and kept state.

    Args:
        fs: sample rate of the input, Hz, > 0.
        f_hpf: HPF cut-off, Hz (paper 001: 0.1), in (0, fs/2).
        f_lpf: LPF cut-off, Hz (paper 001: 0.35), in (0, fs/2).
        lpf_order: LPF order, >= 1 (paper 001: 8).
    """

    def __init__(
        self,
        fs: float,
        f_hpf: float = PAPER001_DETECTOR_HPF_HZ,
        f_lpf: float = PAPER001_DETECTOR_LPF_HZ,
        lpf_order: int = PAPER001_DETECTOR_LPF_ORDER,
    ) -> None:
        if not np.isfinite(fs) or fs <= 0:
            raise ValueError(f"fs={fs!r} must be > 0 Hz")
        for name, f in (("f_hpf", f_hpf), ("f_lpf", f_lpf)):
            if not (0 < f < fs / 2):
                raise ValueError(f"{name}={f!r} must be in (0, {fs / 2!r}) Hz (below Nyquist)")
        if int(lpf_order) != lpf_order or lpf_order < 1:
            raise ValueError(f"lpf_order={lpf_order!r} must be an integer >= 1")
        self.fs, self.f_hpf, self.f_lpf, self.lpf_order = float(fs), float(f_hpf), float(f_lpf), int(lpf_order)
        self._hpf = StreamingSOS(signal.butter(1, f_hpf, "highpass", fs=fs, output="sos"))
        self._lpf = StreamingSOS(signal.butter(self.lpf_order, f_lpf, "lowpass", fs=fs, output="sos"))
        self._out = 0.0

    def reset(self) -> None:
        self._hpf.reset()
        self._lpf.reset()
        self._out = 0.0

    def step(self, x: float) -> float:
        """Feed one sample, return the detector output (``~ r**2/2``)."""
        hp = self._hpf.step(x)
        self._out = self._lpf.step(hp * hp)
        return self._out

    def process(self, x: ArrayLike) -> FloatArray:
        """Feed a block of samples, return the outputs."""
        hp = self._hpf.process(x)
        out = self._lpf.process(hp * hp)
        if out.size:
            self._out = float(out[-1])
        return out

    @property
    def output(self) -> float:
        return self._out

    def envelope_response(self, f_hz: float) -> complex:
        """LPF response at an amplitude-modulation frequency ``f_hz`` (e.g. an ESC dither).

        A slow change of ``r**2`` reaches the output through the LPF, so an ESC dither at
        ``f_hz`` arrives with this gain and phase. With the paper's 8th-order 0.35 Hz LPF the
        0.2 Hz dither of Table I lags by ~175 deg: the error term's gradient reaches the ESC
        inverted unless the demodulation is phase-compensated (see esc/README.md).
        """
        _, h = signal.sosfreqz(self._lpf.sos, worN=[float(f_hz)], fs=self.fs)
        return complex(h[0])

    def amplitude(self) -> float:
        """Amplitude estimate ``r = sqrt(2*output)``."""
        return float(np.sqrt(max(2.0 * self._out, 0.0)))

    @property
    def state(self) -> dict:
        return {"output": self._out, "hpf_zi": self._hpf.zi.copy(), "lpf_zi": self._lpf.zi.copy()}


class RateLimiter:
    """Limits the rate of change of a signal (paper 001 §III-A: +10 / -5 deg/s on the ankle error).

    ``y[n] = y[n-1] + clip(x[n] - y[n-1], fall*dt, rise*dt)``; the first sample passes through
    unless ``y0`` is given. A rate limiter is nonlinear, so it is not a ``scipy.signal`` filter.

    Args:
        rise: largest rate of increase, units/s, > 0.
        fall: largest rate of decrease, units/s, < 0.
        dt: sample period, s, > 0.
        y0: initial output (None: the first input).
    """

    def __init__(self, rise: float, fall: float, dt: float, y0: float | None = None) -> None:
        if not np.isfinite(rise) or rise <= 0:
            raise ValueError(f"rise={rise!r} must be > 0 (units/s)")
        if not np.isfinite(fall) or fall >= 0:
            raise ValueError(f"fall={fall!r} must be < 0 (units/s)")
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt={dt!r} must be > 0 s")
        self.rise, self.fall, self.dt, self.y0 = float(rise), float(fall), float(dt), y0
        self.reset()

    def reset(self) -> None:
        self._y = None if self.y0 is None else float(self.y0)

    def step(self, x: float) -> float:
        x = float(x)
        if self._y is None:
            self._y = x
        else:
            self._y += min(max(x - self._y, self.fall * self.dt), self.rise * self.dt)
        return self._y

    def process(self, x: ArrayLike) -> FloatArray:
        return np.array([self.step(v) for v in np.asarray(x, dtype=float).ravel()])

    @property
    def output(self) -> float | None:
        return self._y


def discomfort_barrier(kp: ArrayLike, kp_bar: ArrayLike, weight: float = 1.0) -> FloatArray | float:
    """``weight/(Kp - Kp_bar)**2`` (paper 001 eq. (15), weight 1); ``inf`` at ``Kp == Kp_bar``.

    ``Kp_bar`` is the largest proportional gain the user tolerates (paper 001 §V-C) or the upper
    bound for stable operation (§III-B).
    """
    d = np.asarray(kp, dtype=float) - np.asarray(kp_bar, dtype=float)
    with np.errstate(divide="ignore"):
        out = weight / (d * d)
    return float(out) if np.ndim(out) == 0 else out


def convex_sum(j_err: ArrayLike, j_dcmf: ArrayLike, w_err: float, err_scale: float = 1.0) -> FloatArray | float:
    """``w_err*err_scale*J_err + (1 - w_err)*J_dcmf`` (paper 001 eq. (16), per-term scaling §III-B).

    ``w_err`` in [0, 1]; ``err_scale`` brings ``J_err`` onto ``J_dcmf``'s scale (paper 001: knee
    0.01, ankle 1).
    """
    if not (0.0 <= w_err <= 1.0):
        raise ValueError(f"w_err={w_err!r} must be in [0, 1] (convex weight)")
    if not np.isfinite(err_scale) or err_scale <= 0:
        raise ValueError(f"err_scale={err_scale!r} must be > 0")
    out = w_err * err_scale * np.asarray(j_err, dtype=float) + (1.0 - w_err) * np.asarray(j_dcmf, dtype=float)
    return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class JointObjective:
    """Paper 001's per-joint objective: ``J = w_err*s*J_err + (1 - w_err)/(Kp - Kp_bar)**2``.

    Attributes:
        kp_bar: barrier location, the largest tolerated gain (paper 001: knee 7, ankle 17).
        w_err: weight on the tracking error in [0, 1] (paper 001 walking: knee 0.5, ankle 0.7).
        err_scale: scaling of ``J_err`` (paper 001: knee 0.01, ankle 1).
    """

    kp_bar: float
    w_err: float
    err_scale: float = 1.0

    def __post_init__(self) -> None:
        convex_sum(0.0, 0.0, self.w_err, self.err_scale)  # validates w_err and err_scale

    def __call__(self, j_err: float, kp: float) -> float:
        return float(convex_sum(j_err, discomfort_barrier(kp, self.kp_bar), self.w_err, self.err_scale))


def emg_area(samples: ArrayLike, dt: float = PAPER000_EMG_DT_S) -> float:
    """Rectangular integral of rectified EMG: ``dt * sum |x|`` (summed over muscles if 2-D)."""
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt={dt!r} must be > 0 s")
    return float(dt * np.sum(np.abs(np.asarray(samples, dtype=float))))


class EmgAreaAggregator:
    """EMG area per gait cycle, summed over ``n_cycles`` cycles per ESC iteration (paper 000 §II-E).

    Feed each sample (one value, or one per muscle: the rectified readings are summed) with
    ``add``; call ``end_cycle`` at each detected gait cycle. Every ``n_cycles``-th call returns the
    aggregated area (the objective for ``tell``), the others return ``None``.

    Args:
        dt: rectangular integration step, s (paper 000: 0.033).
        n_cycles: gait cycles per ESC iteration, >= 1 (paper 000: 3).
    """

    def __init__(self, dt: float = PAPER000_EMG_DT_S, n_cycles: int = PAPER000_CYCLES_PER_ITERATION) -> None:
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt={dt!r} must be > 0 s")
        if int(n_cycles) != n_cycles or n_cycles < 1:
            raise ValueError(f"n_cycles={n_cycles!r} must be an integer >= 1")
        self.dt, self.n_cycles = float(dt), int(n_cycles)
        self.reset()

    def reset(self) -> None:
        self._cycle_area = 0.0
        self._areas: list[float] = []
        self.last_objective: float | None = None

    def add(self, emg: ArrayLike) -> None:
        """One sample of rectified EMG (scalar or per muscle)."""
        self._cycle_area += self.dt * float(np.sum(np.abs(np.asarray(emg, dtype=float))))

    def end_cycle(self) -> float | None:
        """Close a gait cycle; return the aggregated area after every ``n_cycles`` cycles."""
        self._areas.append(self._cycle_area)
        self._cycle_area = 0.0
        if len(self._areas) < self.n_cycles:
            return None
        self.last_objective = float(np.sum(self._areas))
        self._areas = []
        return self.last_objective

    @property
    def cycle_area(self) -> float:
        """Area of the cycle in progress."""
        return self._cycle_area

    @property
    def state(self) -> dict:
        return {"cycle_area": self._cycle_area, "cycle_areas": list(self._areas), "last_objective": self.last_objective}
