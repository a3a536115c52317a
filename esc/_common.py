"""Shared pieces of the ESC classes: parameter validation, bounds and the streaming filter.

Every ESC in this package follows the ask/tell contract of DESIGN.md §4.1; the helpers here keep
the validation messages uniform ("<name>=<value> must be <allowed range>") and hold the one
filter primitive the algorithms use: a ``scipy.signal`` second-order-section filter whose state
(``zi``) is kept between calls, so that a filter can be fed one sample per ESC iteration.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

FloatArray = NDArray[np.float64]


class ExtremumSeeker(Protocol):
    """The ask/tell interface shared by every ESC (DESIGN.md §4.1, contract)."""

    def ask(self) -> FloatArray: ...

    def tell(self, J: ArrayLike) -> None: ...

    @property
    def theta(self) -> FloatArray: ...

    @property
    def iteration(self) -> int: ...

    @property
    def state(self) -> dict: ...

    def reset(self) -> None: ...


def _fmt(value: object) -> str:
    arr = np.asarray(value)
    if arr.ndim == 0:
        return f"{arr.item()!r}"
    return np.array2string(arr, separator=", ", precision=6)


def as_vector(name: str, value: ArrayLike) -> FloatArray:
    """``value`` as a finite 1-D float vector (a scalar becomes length 1)."""
    try:
        arr = np.atleast_1d(np.asarray(value, dtype=float)).astype(float).copy()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}={value!r} must be a number or a 1-D array of numbers") from exc
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name}={_fmt(value)} must be a non-empty number or 1-D array")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}={_fmt(value)} must be finite")
    return arr


def broadcast_param(name: str, value: ArrayLike, n: int) -> FloatArray:
    """A per-parameter setting: a scalar (shared) or a vector of length ``n``."""
    arr = as_vector(name, value)
    if arr.size == 1:
        return np.full(n, arr[0])
    if arr.size != n:
        raise ValueError(f"{name}={_fmt(value)} must be a scalar or have {n} entries (one per parameter)")
    return arr


def require(name: str, value: object, ok: np.ndarray | bool, allowed: str) -> None:
    """Raise ``ValueError("<name>=<value> must be <allowed>")`` unless ``ok`` holds everywhere."""
    if not np.all(ok):
        raise ValueError(f"{name}={_fmt(value)} must be {allowed}")


def parse_bounds(bounds: ArrayLike | None, n: int, theta0: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """Bounds as (lower, upper) vectors of length ``n``, checked to contain ``theta0``.

    ``bounds`` is ``(lower, upper)`` shared by every parameter, or a sequence of ``(lower,
    upper)`` pairs, one per parameter (the ``scipy.optimize`` convention).
    """
    if bounds is None:
        return None
    try:
        arr = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"bounds={bounds!r} must be (lower, upper) or one (lower, upper) pair per parameter") from exc
    if arr.shape == (2,):
        lo, hi = np.full(n, arr[0]), np.full(n, arr[1])
    elif arr.shape == (n, 2):
        lo, hi = arr[:, 0].copy(), arr[:, 1].copy()
    else:
        raise ValueError(
            f"bounds={_fmt(bounds)} must be (lower, upper) or {n} (lower, upper) pairs, got shape {arr.shape}"
        )
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"bounds={_fmt(bounds)} must be finite")
    if np.any(lo >= hi):
        raise ValueError(f"bounds={_fmt(bounds)} must have lower < upper for every parameter")
    if np.any(theta0 < lo) or np.any(theta0 > hi):
        raise ValueError(f"theta0={_fmt(theta0)} must lie within bounds [{_fmt(lo)}, {_fmt(hi)}]")
    return lo, hi


def clip(x: FloatArray, bounds: tuple[FloatArray, FloatArray] | None) -> FloatArray:
    """``x`` clipped to ``bounds`` (unchanged when there are none)."""
    if bounds is None:
        return x
    return np.clip(x, bounds[0], bounds[1])


def objective_vector(J: ArrayLike, n: int, sign: float) -> FloatArray:
    """One objective per parameter loop: a scalar is shared, a vector must have ``n`` entries."""
    arr = np.atleast_1d(np.asarray(J, dtype=float))
    if arr.ndim != 1 or arr.size not in (1, n):
        raise ValueError(f"J={_fmt(J)} must be a scalar or have {n} entries (one per parameter)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"J={_fmt(J)} must be finite")
    return sign * (np.full(n, arr[0]) if arr.size == 1 else arr.copy())


class StreamingSOS:
    """A ``scipy.signal`` SOS filter fed sample by sample, its state ``zi`` kept between calls.

    The filter design stays apart from its use (``sos`` from ``butter``/``cont2discrete``, then
    ``y, zi = sosfilt(sos, x, zi=zi)``), as in python-control and scipy.signal practice. Blocks go
    through ``scipy.signal.sosfilt``. A single sample takes a fast path that runs the same
    transposed direct-form-II recursion on the same ``zi`` layout as ``sosfilt`` (one
    ``sosfilt`` call costs ~80 µs here, which would dominate an ESC told at 1 kHz); the two are
    checked equal in ``tests/test_esc_objectives.py``.
    """

    def __init__(self, sos: np.ndarray) -> None:
        self.sos = np.atleast_2d(np.asarray(sos, dtype=float))
        if self.sos.shape[1] != 6 or np.any(self.sos[:, 3] != 1.0):
            raise ValueError(f"sos must have rows [b0, b1, b2, 1, a1, a2], got shape {self.sos.shape}")
        self._rows = [tuple(float(v) for v in row) for row in self.sos]
        self.reset()

    @property
    def zi(self) -> np.ndarray:
        """Filter state in ``scipy.signal.sosfilt``'s layout, shape (n_sections, 2)."""
        return np.array(self._z, dtype=float).reshape(-1, 2)

    @zi.setter
    def zi(self, value: ArrayLike) -> None:
        arr = np.asarray(value, dtype=float).reshape(len(self._rows), 2)
        self._z = [[float(a), float(b)] for a, b in arr]

    def reset(self) -> None:
        """Zero state; the next sample may prime the filter at steady state (``prime``)."""
        self._z = [[0.0, 0.0] for _ in self._rows]
        self.primed = False

    def prime(self, x0: float) -> None:
        """Set the state to the steady state of a constant input ``x0`` (no start-up transient)."""
        self.zi = signal.sosfilt_zi(self.sos) * float(x0)
        self.primed = True

    def step(self, x: float) -> float:
        """Filter one sample and return the output."""
        y = float(x)
        for (b0, b1, b2, _, a1, a2), z in zip(self._rows, self._z):
            xin = y
            y = b0 * xin + z[0]
            z[0] = b1 * xin - a1 * y + z[1]
            z[1] = b2 * xin - a2 * y
        self.primed = True
        return y

    def process(self, x: ArrayLike) -> FloatArray:
        """Filter a block of samples with ``sosfilt`` (state carried over), return the outputs."""
        xs = np.asarray(x, dtype=float).ravel()
        if xs.size == 0:
            return xs
        y, zf = signal.sosfilt(self.sos, xs, zi=self.zi)
        self.zi = zf
        self.primed = True
        return y


def first_order_sos(kind: str, omega_c: float, dt: float) -> np.ndarray:
    """Exact (zero-order-hold) discretisation of a first-order filter, as one SOS row.

    ``kind="high"``: ``s/(s + omega_c)``; ``kind="low"``: ``omega_c/(s + omega_c)``, with
    ``omega_c`` in rad/s and ``dt`` the sample period in s. The discrete pole is
    ``exp(-omega_c*dt)`` (``scipy.signal.cont2discrete``, method ``"zoh"``), so the filter stays
    stable and keeps its corner for any ``dt``, unlike a forward-Euler difference equation. For the
    low-pass the ZOH one-sample delay is removed (output at the end of the held interval), so the
    output responds to the current input, like the continuous filter integrated over the interval.
    """
    if kind == "high":
        num, den = [1.0, 0.0], [1.0, omega_c]
    elif kind == "low":
        num, den = [omega_c], [1.0, omega_c]
    else:  # pragma: no cover - internal misuse
        raise ValueError(f"kind={kind!r} must be 'high' or 'low'")
    numd, dend, _ = signal.cont2discrete((num, den), dt, method="zoh")
    b = np.trim_zeros(np.atleast_1d(np.squeeze(numd)), "f") if kind == "low" else np.squeeze(numd)
    b = np.concatenate([np.atleast_1d(b), np.zeros(3 - np.atleast_1d(b).size)])
    a = np.concatenate([np.asarray(dend, dtype=float), np.zeros(3 - len(dend))])
    return np.concatenate([b, a])[None, :]
