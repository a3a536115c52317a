"""EMG area per gait cycle of the device leg (paper 000 §II-E), the ESC's objective.

Each gait cycle runs from one heel strike of the device leg to the next. Inside it the
MVC-normalised envelopes of the chosen muscles (paper 000: soleus and tibialis anterior) are
sampled every `emg_step_s` (paper 000: 0.033 s, its 30-Hz EMG sensors) and integrated with the
rectangle rule. A cycle during which the slider moved is flagged `excluded` (paper 000 §III-B
drops those steps).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from esc_testbed.esc import emg_area

#: Paper 000 §III-A: EMG at 30 Hz; §II-E: rectangular integration at 0.033 s.
PAPER000_EMG_STEP_S = 0.033


@dataclass(frozen=True)
class GaitCycle:
    """One completed gait cycle of the device leg and its EMG areas."""

    end_time_s: float
    stride: int
    duration_s: float
    areas: np.ndarray  # per muscle, MVC-normalised envelope × s
    excluded: bool

    @property
    def emg_area(self) -> float:
        return float(self.areas.sum())


class GaitCycleObjective:
    """Streams EMG samples and heel strikes; yields one `GaitCycle` per heel strike."""

    def __init__(self, muscle_indices: np.ndarray, emg_step_s: float = PAPER000_EMG_STEP_S) -> None:
        self.muscle_indices = np.asarray(muscle_indices, dtype=int)
        self.emg_step_s = emg_step_s
        self.reset()

    def reset(self) -> None:
        self._start_time: float | None = None
        self._samples: list[np.ndarray] = []
        self._sample_times: list[float] = []
        self._next_sample_s = 0.0
        self._moved = False

    def sample_due(self, time_s: float) -> bool:
        return time_s >= self._next_sample_s

    def add_sample(self, time_s: float, envelope: np.ndarray) -> None:
        """Rectangle rule: the envelope at a sampling instant counts for one `emg_step_s`."""
        self._samples.append(envelope[self.muscle_indices].copy())
        self._sample_times.append(time_s)
        self._next_sample_s = (np.floor(time_s / self.emg_step_s) + 1) * self.emg_step_s

    def mark_moving(self) -> None:
        self._moved = True

    def heel_strike(self, time_s: float, stride: int) -> GaitCycle | None:
        """Close the cycle in progress at ``time_s`` (None for the first heel strike) and start
        the next. The detector reports a heel strike a little after it happened
        (``gait_events.CONFIRM_S``): samples taken since ``time_s`` go to the new cycle."""
        split = int(np.searchsorted(self._sample_times, time_s - 1e-9))
        cycle = None
        if self._start_time is not None:
            samples = np.array(self._samples[:split]).reshape(-1, len(self.muscle_indices))
            areas = np.array([emg_area(samples[:, i], self.emg_step_s) for i in range(samples.shape[1])])
            cycle = GaitCycle(time_s, stride, time_s - self._start_time, areas, self._moved)
        self._start_time = time_s
        del self._samples[:split], self._sample_times[:split]
        self._moved = False
        return cycle
