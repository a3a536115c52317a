"""Gait-event detection from foot contact forces: heel strike, toe off, stride counter, gait phase.

A leg is in stance while the vertical ground reaction force under its foot exceeds a threshold,
with hysteresis (the force-plate convention of a few per cent of body weight; e.g. Zeni et al.
2008 use 20 N, O'Connor et al. 2007 and most treadmill studies 20–50 N). Heel strike is the
swing → stance transition, toe off the reverse. A stride of a leg runs from one of its heel
strikes to the next; gait phase is the time since the last heel strike over the last stride
duration (0 at heel strike, clipped below 1).

A transition counts only once the force has stayed past its threshold for ``CONFIRM_S``; the
event is stamped at the first tick past it. MuJoCo's rigid foot contacts chatter while load
passes from heel to toe geoms (single 4-12 ms drop-outs to 0 N mid-stance, measured at 1.34 m/s),
and each would otherwise split a stance in two; real swing and stance phases last > 0.1 s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Stance starts when the foot's vertical GRF rises above this share of body weight …
STANCE_ON_BODY_WEIGHTS = 0.05
#: … and ends when it falls below this one (hysteresis against contact chatter).
STANCE_OFF_BODY_WEIGHTS = 0.02
#: Transitions closer than this to the previous one of the same leg are chatter, not events (s).
MIN_PHASE_DURATION_S = 0.08
#: A threshold crossing must hold this long to count (s): longer than the contact chatter.
CONFIRM_S = 0.02

LEGS = ("right", "left")


@dataclass(frozen=True)
class GaitEvent:
    time: float
    leg: str  # "right" / "left"
    kind: str  # "heel_strike" / "toe_off" / "fall"
    stride: int  # stride count of that leg at the event


class GaitEventDetector:
    """Streaming detector for both legs; `update` once per control tick."""

    def __init__(self, body_weight_n: float) -> None:
        self._on = STANCE_ON_BODY_WEIGHTS * body_weight_n
        self._off = STANCE_OFF_BODY_WEIGHTS * body_weight_n
        self.reset()

    def reset(self, in_stance: tuple[bool, bool] = (False, False)) -> None:
        self.in_stance = list(in_stance)
        self.stride = [0, 0]
        self._last_transition = [-np.inf, -np.inf]
        self._crossed_since = [np.nan, np.nan]   # first time past the threshold, still past it
        self._last_heel_strike = [np.nan, np.nan]
        self._stride_duration = [np.nan, np.nan]

    def update(self, time_s: float, vertical_force_n: tuple[float, float]) -> list[GaitEvent]:
        """Feed the vertical GRF under the right and left foot (N); returns new events."""
        in_stance, crossed_since = self.in_stance, self._crossed_since
        right, left = vertical_force_n
        past = (right < self._off if in_stance[0] else right > self._on,
                left < self._off if in_stance[1] else left > self._on)
        if not (past[0] or past[1]):
            crossed_since[0] = crossed_since[1] = math.nan  # most ticks: no leg past its threshold
            return []
        events = []
        for leg in range(2):
            if not past[leg]:
                crossed_since[leg] = math.nan
                continue
            if math.isnan(crossed_since[leg]):
                crossed_since[leg] = time_s
            onset = max(crossed_since[leg], self._last_transition[leg] + MIN_PHASE_DURATION_S)
            if time_s - onset < CONFIRM_S - 1e-9:
                continue
            crossed_since[leg] = math.nan
            self._last_transition[leg] = onset
            self.in_stance[leg] = not self.in_stance[leg]
            if self.in_stance[leg]:
                if not math.isnan(self._last_heel_strike[leg]):
                    self._stride_duration[leg] = onset - self._last_heel_strike[leg]
                    self.stride[leg] += 1
                self._last_heel_strike[leg] = onset
                events.append(GaitEvent(onset, LEGS[leg], "heel_strike", self.stride[leg]))
            else:
                events.append(GaitEvent(onset, LEGS[leg], "toe_off", self.stride[leg]))
        return events

    def phase(self, time_s: float) -> np.ndarray:
        """Gait phase of each leg in [0, 1); NaN before the first full stride."""
        since = time_s - np.asarray(self._last_heel_strike)
        return np.minimum(since / np.asarray(self._stride_duration), np.nextafter(1.0, 0.0))
