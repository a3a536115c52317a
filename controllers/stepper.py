"""Stepper motor driving a ball screw: the lever's linear actuator (paper
``ankle_exo_variable_lever_esc.md`` §II-B, §II-D).

Open loop, as on the paper's Arduino: the motor takes a *change* of position (§II-D: "it accepts a
change in the motor location as an input command"), steps toward it at a fixed maximum step rate,
and its true position is its step count (no encoder; no lost steps modelled). Pure Python, no
simulator: ``AnkleExoController`` hands its position to the slider servo.

Quantisation. §II-B: 2-mm lead, 200 steps/rev, 0.085 m of travel with 8500 discrete positions.
Lead / steps = 0.002 / 200 = 10 um per full step, and 0.085 m / 10 um = 8500: the 8500 positions
are the full steps of the screw's whole travel. The lever range used, 0.17-0.25 m, is 0.08 m of
it, i.e. 8000 steps (8001 positions); the other 5 mm are end margin. This module follows the
10-um step (8500 positions would not fit 0.08 m with this screw: 9.4 um each).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["BALL_SCREW_LEAD_M", "STEPS_PER_REV", "STEP_M", "SCREW_TRAVEL_M", "SCREW_POSITIONS",
           "MAX_STEP_RATE_HZ", "BallScrewSpec", "BallScrewStepper"]

# Paper 000 §II-B: MiSUMi ball screw, 2-mm lead; QSH2818 stepper, 200 steps/rev (full steps);
# travel 0.085 m with 8500 discrete positions.
BALL_SCREW_LEAD_M = 0.002
STEPS_PER_REV = 200
STEP_M = BALL_SCREW_LEAD_M / STEPS_PER_REV  # 1e-5 m
SCREW_TRAVEL_M = 0.085
SCREW_POSITIONS = 8500
# Untuned, conservative: 1000 full steps/s = 300 rpm = 10 mm/s of slider (a full 8-cm sweep in 8 s,
# a 2-cm baseline move in 2 s). The paper gives no rate. Bounds: software step pulses from a
# 16-MHz AVR (the paper's Arduino Mega 2560) top out near 4000 steps/s (AccelStepper
# documentation, M. McCauley), less while the same loop samples EMG and FSRs (§II-C); and a
# 28-mm hybrid stepper's pull-out torque falls steeply above ~1-2 kHz full-step.
MAX_STEP_RATE_HZ = 1000.0
# Paper 000 §II-B: lever-arm 0.17-0.25 m (soft limits of the motion).
_LEVER_MIN_M = 0.17
_LEVER_MAX_M = 0.25


@dataclass(frozen=True)
class BallScrewSpec:
    """Stepper + ball screw. Positions are ``min_position_m + n * step_m``, n = 0 … n_steps."""
    lead_m: float = BALL_SCREW_LEAD_M
    steps_per_rev: int = STEPS_PER_REV
    max_step_rate_hz: float = MAX_STEP_RATE_HZ
    min_position_m: float = _LEVER_MIN_M
    max_position_m: float = _LEVER_MAX_M

    def __post_init__(self) -> None:
        if not (self.lead_m > 0 and self.steps_per_rev > 0 and self.max_step_rate_hz > 0):
            raise ValueError(f"lead_m={self.lead_m!r}, steps_per_rev={self.steps_per_rev!r} and "
                             f"max_step_rate_hz={self.max_step_rate_hz!r} must be positive")
        if not self.max_position_m > self.min_position_m:
            raise ValueError(f"max_position_m={self.max_position_m!r} must exceed "
                             f"min_position_m={self.min_position_m!r}")

    @property
    def step_m(self) -> float:
        """Slider travel per full step (m): lead / steps per revolution."""
        return self.lead_m / self.steps_per_rev

    @property
    def n_steps(self) -> int:
        """Steps between the two position limits (8000 for the paper's lever)."""
        return round((self.max_position_m - self.min_position_m) / self.step_m)

    @property
    def max_speed_m_per_s(self) -> float:
        return self.max_step_rate_hz * self.step_m


class BallScrewStepper:
    """Open-loop stepper on a ball screw, moving at ``max_step_rate_hz`` toward its target.

    The commanded position (``command_m``) integrates the commanded changes (clipped to the
    limits, so it cannot wind up past an end), the target is the nearest step to it, and the
    true position moves one step every ``1 / max_step_rate_hz`` s until it is there. Sub-step
    changes accumulate in the command rather than being lost to rounding.
    """

    def __init__(self, position_m: float, spec: BallScrewSpec = BallScrewSpec()) -> None:
        self.spec = spec
        self._position_steps = self._steps_of(position_m, "position_m")
        self._command_m = self.position_m
        self._target_steps = self._position_steps
        self._step_credit = 0.0  # fraction of the next step's period already elapsed
        self._steps_last_advance = 0
        self.total_steps = 0  # steps taken since construction (either direction)

    # -- commands ------------------------------------------------------------------------------
    def command_change(self, delta_m: float) -> None:
        """Move the target by ``delta_m`` (m): the ESC's Δθ(k) of paper eqs. (6)-(7)."""
        if not math.isfinite(delta_m):
            raise ValueError(f"delta_m={delta_m!r} is not finite")
        self._set_command(self._command_m + delta_m)

    def command_position(self, position_m: float) -> None:
        """Move the target to ``position_m`` (m), clipped to the limits (for the baseline sweep)."""
        if not math.isfinite(position_m):
            raise ValueError(f"position_m={position_m!r} is not finite")
        self._set_command(position_m)

    def advance(self, dt_s: float) -> int:
        """Run the motor for ``dt_s`` seconds; returns the signed number of steps taken."""
        if not (dt_s >= 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s={dt_s!r} must be finite and >= 0")
        remaining = self._target_steps - self._position_steps
        if remaining == 0:
            self._step_credit = 0.0
            self._steps_last_advance = 0
            return 0
        self._step_credit += dt_s * self.spec.max_step_rate_hz
        # 1e-9 guards against dt * rate landing a hair under an integer (e.g. 0.002 * 1000)
        n = min(int(self._step_credit + 1e-9), abs(remaining))
        self._step_credit = max(self._step_credit - n, 0.0)
        taken = n if remaining > 0 else -n
        self._position_steps += taken
        self.total_steps += n
        if self._position_steps == self._target_steps:
            self._step_credit = 0.0
        self._steps_last_advance = taken
        return taken

    # -- state ---------------------------------------------------------------------------------
    @property
    def position_m(self) -> float:
        """True position (m): the step count times the step (open loop, no lost steps)."""
        return self.spec.min_position_m + self._position_steps * self.spec.step_m

    @property
    def position_steps(self) -> int:
        """True position in steps from ``min_position_m``."""
        return self._position_steps

    @property
    def command_m(self) -> float:
        """Commanded position (m), unquantised: the integral of the commanded changes."""
        return self._command_m

    @property
    def target_m(self) -> float:
        """The step the motor is heading to (m): ``command_m`` rounded to the step grid."""
        return self.spec.min_position_m + self._target_steps * self.spec.step_m

    @property
    def moving(self) -> bool:
        """True if the motor stepped during the last ``advance`` or has not reached its target."""
        return self._steps_last_advance != 0 or self._position_steps != self._target_steps

    def _set_command(self, position_m: float) -> None:
        spec = self.spec
        self._command_m = min(max(position_m, spec.min_position_m), spec.max_position_m)
        self._target_steps = round((self._command_m - spec.min_position_m) / spec.step_m)

    def _steps_of(self, position_m: float, name: str) -> int:
        spec = self.spec
        half_step = 0.5 * spec.step_m  # float round-off of min + n * step stays accepted
        if not (math.isfinite(position_m)
                and spec.min_position_m - half_step <= position_m <= spec.max_position_m + half_step):
            raise ValueError(f"{name}={position_m!r} is outside [{spec.min_position_m}, "
                             f"{spec.max_position_m}] m")
        return min(max(round((position_m - spec.min_position_m) / spec.step_m), 0), spec.n_steps)
