"""Scenario files (DESIGN.md §4.3): TOML → validated `Scenario`, with one-line errors.

Validation is done by pydantic models with ``extra="forbid"``, so an unknown key, a wrong type or
an out-of-range value is reported with its dotted key, e.g.
``walk.toml: speed.1.speed = 3.0: must be <= 2.5 m/s``.
"""
from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..esc.discrete import COMPENSATE_HPF, DiscreteESC

#: Walking speeds a scenario may command (m/s); issue 2, "Bad input and faults".
MIN_SPEED_M_S = 0.5
MAX_SPEED_M_S = 2.5


class ScenarioError(ValueError):
    """A user mistake in a scenario file or override; its message is one line."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class SpeedSegment(_Strict):
    """Hold `speed` until `until`; if `ramp` > 0, reach it linearly over the segment's first `ramp` s."""

    until: float = Field(gt=0, description="end of the segment, s from the start of the run")
    speed: float = Field(ge=MIN_SPEED_M_S, le=MAX_SPEED_M_S, description="commanded speed, m/s")
    ramp: float = Field(default=0.0, ge=0, description="duration of the linear ramp into this segment, s")


class WalkerConfig(_Strict):
    step_variability: float = Field(
        default=0.005, ge=0.0, le=0.01,
        description="SD of the per-step swing-thigh target perturbation, rad (seeded); "
                    "at 0.0075 and 0.01 walk-sfs and walk-fsf complete (seeds 0-2; "
                    "models/walker/TUNING_LOG.md); with the ankle exo, exo-sfs completes at "
                    "0.0075 and falls at 0.01 (models/ankle_exo/TUNING_LOG.md)")
    soleus_shares_device_torque: bool = Field(
        default=True,
        description="true: the soleus drive drops by the device's plantarflexing ankle torque (as "
                    "in people wearing ankle exoskeletons; the peak net ankle moment ends 14 % lower "
                    "at 1.0 m/s and L = 0.25 m); false: the reflexes ignore the device "
                    "(models/ankle_exo/TUNING_LOG.md)")


class EmgConfig(_Strict):
    source: Literal["raw", "activation"] = Field(
        default="raw", description="'raw': noisy EMG → rectified → envelope; 'activation': envelope = activation")
    noise_ratio: float = Field(default=0.05, ge=0.0, le=1.0,
                               description="sensor noise RMS relative to the raw EMG RMS at full activation")
    envelope_cutoff_hz: float = Field(default=6.0, gt=0.0, le=50.0,
                                      description="low-pass cut-off of the envelope filter, Hz")


#: Lever travel of the ankle exoskeleton, m (paper 000 §II-B: 17–25 cm from the ankle axis).
LEVER_MIN_M, LEVER_MAX_M = 0.17, 0.25
#: Cable slack (m), the scenarios' default: the spring engages at 11-13 deg of dorsiflexion, from
#: this walker's mid stance to pre-swing and hardly in its swing (models/ankle_exo/TUNING_LOG.md,
#: "Cable slack and the human's soleus"). Every row of the device gait table was tuned at it
#: (sessions 8 and 15); the rows before session 7 were tuned at 0.025 m.
ANKLE_EXO_CABLE_SLACK_M = 0.045


#: Upper bound on one gait cycle plus its share of slider moves in a sweep, s (a human cycle at
#: 1.0 m/s lasts ≈ 1.1 s; Winter 2009). Only sizes the run's time limit.
BASELINE_MAX_CYCLE_S = 3.0


class NoDevice(_Strict):
    kind: Literal["none"] = "none"


class AnkleExoConfig(_Strict):
    """Quasi-passive ankle exoskeleton with a variable-stiffness lever (paper 000 §II)."""

    kind: Literal["ankle_exo"]
    lever_length_m: float = Field(default=0.21, ge=LEVER_MIN_M, le=LEVER_MAX_M,
                                  description="initial lever length (slider distance from the ankle axis), m")
    spring: bool = Field(default=True, description="false: the paper's no-spring (NS) control condition")
    cable_slack_m: float = Field(default=ANKLE_EXO_CABLE_SLACK_M, ge=-0.02, le=0.06,
                                 description="cable slack at ankle angle 0 and L = 0.21 m, m "
                                             "(> 0 engages the spring only in dorsiflexion); the "
                                             "default is the slack the walker's device table was "
                                             "tuned at (models/ankle_exo/README.md)")


class UnavailableDevice(_Strict):
    kind: Literal["prosthesis", "afo"]

    @model_validator(mode="after")
    def _refuse(self) -> "UnavailableDevice":
        raise ValueError(f"device.kind = {self.kind!r}: not available yet (only 'none' and 'ankle_exo')")


class NoEsc(_Strict):
    algorithm: Literal["none"] = "none"


def _is_number(value: Any) -> bool:
    """An int or float from TOML or ``--set`` (a bool is not one)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


class DiscreteEscConfig(_Strict):
    """`DiscreteESC` (paper 000 eqs. (6)–(7)); defaults are the paper's §IV-B parameters.

    θ is the lever length in metres; paper 000's a = 2 cm is 0.02 m and, since the gradient step
    is γ·ξ·a, γ keeps its value in any length unit. ω is rad per ESC iteration, h the HPF
    coefficient (esc/README.md). `demodulation_phase = "hpf"` (default) demodulates in phase with
    the dither's component after eq. (6)'s HPF, as eq. (4) assumes; `0` is eq. (7) as printed.
    """

    algorithm: Literal["discrete"]
    a: float = Field(default=0.02, gt=0.0, le=0.04, description="dither amplitude, m")
    gamma: float = Field(default=-10.0, description="adaptation gain (paper 000: −10)")
    omega: float = Field(default=0.55, gt=0.0, lt=3.141592653589793, description="rad per iteration")
    h: float = Field(default=0.5, gt=0.0, lt=1.0, description="HPF coefficient")
    cycles_per_iteration: int = Field(default=3, ge=1, le=20, description="gait cycles per ESC iteration")
    emg_step_s: float = Field(default=0.033, gt=0.0, le=0.1,
                              description="rectangular integration step of the EMG area, s")
    structure: Literal["stepper", "conventional"] = "stepper"
    demodulation_phase: float | Literal["hpf"] = Field(
        default="hpf", description="phase of eq. (7)'s demodulation, rad, or \"hpf\" (esc/README.md)")
    # default a/2, filled in before validation (0.0 only stands in when `a` itself is invalid)
    theta_margin: float = Field(default=0.0, ge=0.0,
                                description="how far θ may pass the lever travel, m; default a/2 (esc/README.md)")

    @model_validator(mode="before")
    @classmethod
    def _theta_margin_defaults_to_half_the_dither(cls, data: Any) -> Any:
        if isinstance(data, dict) and "theta_margin" not in data:
            a = data.get("a", cls.model_fields["a"].default)
            if _is_number(a):
                data = {**data, "theta_margin": a / 2.0}
        return data

    @field_validator("demodulation_phase", mode="before")
    @classmethod
    def _phase_is_number_or_hpf(cls, value: Any) -> Any:
        if value == COMPENSATE_HPF or _is_number(value):
            return value
        raise ValueError(f"esc.demodulation_phase = {value!r}: must be a number (rad) or {COMPENSATE_HPF!r}")

    @model_validator(mode="after")
    def _gains_valid(self) -> "DiscreteEscConfig":
        if self.gamma == 0:
            raise ValueError("esc.gamma = 0: must be non-zero")
        try:
            DiscreteESC(LEVER_MIN_M, self.a, self.gamma, self.omega, self.h, bounds=(LEVER_MIN_M, LEVER_MAX_M),
                        structure=self.structure, demodulation_phase=self.demodulation_phase,
                        theta_margin=self.theta_margin)
        except ValueError as error:
            raise ValueError(f"esc.{error}") from None
        return self


class UnavailableEsc(_Strict):
    algorithm: Literal["perturbation", "state_dither"]

    @model_validator(mode="after")
    def _refuse(self) -> "UnavailableEsc":
        raise ValueError(f"esc.algorithm = {self.algorithm!r}: needs a device that is not available yet")


class BaselineConfig(_Strict):
    """Paper 000 §III-B sweep: at each speed, `trials` × (each lever length for
    `cycles_per_position` gait cycles), then `cycles_per_position` cycles without the spring."""

    speeds_m_s: list[float] = Field(min_length=1)
    lever_lengths_m: list[float] = Field(min_length=2)
    cycles_per_position: int = Field(default=30, ge=3, le=200)
    trials: int = Field(default=6, ge=1, le=20)
    no_spring: bool = True
    settle_s: float = Field(default=10.0, ge=0.0, le=60.0,
                            description="walking before the first counted cycle at each speed, s")

    @model_validator(mode="after")
    def _ranges(self) -> "BaselineConfig":
        for i, speed in enumerate(self.speeds_m_s):
            if not MIN_SPEED_M_S <= speed <= MAX_SPEED_M_S:
                raise ValueError(f"baseline.speeds_m_s.{i} = {speed}: must be in "
                                 f"{MIN_SPEED_M_S}–{MAX_SPEED_M_S} m/s")
        for i, lever in enumerate(self.lever_lengths_m):
            if not LEVER_MIN_M <= lever <= LEVER_MAX_M:
                raise ValueError(f"baseline.lever_lengths_m.{i} = {lever}: must be in "
                                 f"{LEVER_MIN_M}–{LEVER_MAX_M} m")
        return self


class LogConfig(_Strict):
    """Decimated recording rates (Hz); the minimums are those of DESIGN.md §4.2."""

    transforms_hz: float = Field(default=50.0, ge=50.0, le=500.0)
    state_hz: float = Field(default=100.0, ge=100.0, le=500.0)
    muscles_hz: float = Field(default=100.0, ge=100.0, le=500.0)
    emg_hz: float = Field(default=100.0, ge=30.0, le=500.0)
    torques_hz: float = Field(default=100.0, ge=10.0, le=500.0)
    contacts_hz: float = Field(default=100.0, ge=10.0, le=500.0)


class Scenario(_Strict):
    name: str = Field(min_length=1)
    description: str = ""
    seed: int = Field(default=0, ge=0, le=2**32 - 1)
    speed: list[SpeedSegment] = Field(default_factory=list)
    walker: WalkerConfig = WalkerConfig()
    emg: EmgConfig = EmgConfig()
    device: NoDevice | AnkleExoConfig | UnavailableDevice = Field(default=NoDevice(), discriminator="kind")
    esc: NoEsc | DiscreteEscConfig | UnavailableEsc = Field(default=NoEsc(), discriminator="algorithm")
    baseline: BaselineConfig | None = None
    log: LogConfig = LogConfig()

    @model_validator(mode="after")
    def _check_profile(self) -> "Scenario":
        if self.baseline is None and not self.speed:
            raise ValueError("speed: missing (at least one [[speed]] segment)")
        if self.baseline is not None and self.speed:
            raise ValueError("speed: not used with [baseline], whose sweep sets the speed")
        start = 0.0
        for index, segment in enumerate(self.speed):
            if segment.until <= start:
                raise ValueError(f"speed.{index}.until = {segment.until}: must be > {start} "
                                 "(segments end in increasing order)")
            if segment.ramp > segment.until - start:
                raise ValueError(f"speed.{index}.ramp = {segment.ramp}: longer than its segment "
                                 f"({segment.until - start:g} s)")
            start = segment.until
        if self.esc.algorithm != "none" and self.device.kind == "none":
            raise ValueError(f"esc.algorithm = {self.esc.algorithm!r}: needs a device (device.kind)")
        if self.baseline is not None and self.device.kind != "ankle_exo":
            raise ValueError("baseline: the lever sweep needs device.kind = 'ankle_exo'")
        if self.baseline is not None and self.esc.algorithm != "none":
            raise ValueError("baseline: a sweep holds the lever fixed; set esc.algorithm = 'none'")
        return self

    @property
    def duration_s(self) -> float:
        """The profile's length; for a baseline sweep an upper bound (it ends when the sweep does)."""
        if self.baseline is not None:
            b = self.baseline
            cycles = b.trials * b.cycles_per_position * (len(b.lever_lengths_m) + b.no_spring)
            return len(b.speeds_m_s) * (b.settle_s + cycles * BASELINE_MAX_CYCLE_S)
        return self.speed[-1].until


def commanded_speed(profile: list[SpeedSegment], time_s: float) -> float:
    """Piecewise constant/linear speed profile of DESIGN.md §4.3 at `time_s` (m/s)."""
    previous_speed = profile[0].speed
    start = 0.0
    for segment in profile:
        if time_s < segment.until:
            into = time_s - start
            if segment.ramp > 0 and into < segment.ramp:
                return previous_speed + (segment.speed - previous_speed) * into / segment.ramp
            return segment.speed
        previous_speed, start = segment.speed, segment.until
    return profile[-1].speed


def builtin_scenarios() -> dict[str, Path]:
    """Built-in scenario files by name."""
    folder = resources.files("esc_testbed.scenarios")
    return {Path(p.name).stem: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".toml")}


def _union_choices(field: str) -> tuple[str, tuple[str, ...]]:
    """The discriminator key of the tagged-union section ``field`` and its allowed values."""
    info = Scenario.model_fields[field]
    tag = info.discriminator
    return tag, tuple(value for member in get_args(info.annotation)
                      for value in get_args(member.model_fields[tag].annotation))


#: Per tagged-union section (device, esc): its discriminator key and allowed values.
_UNION_CHOICES = {field: _union_choices(field) for field in ("device", "esc")}
#: Tags pydantic inserts in error locations of tagged unions; not keys of the file.
_UNION_TAGS = {value for _, values in _UNION_CHOICES.values() for value in values}


def _describe(error: dict[str, Any]) -> str:
    loc = error["loc"]
    key = ".".join(str(part) for i, part in enumerate(loc)
                   if not (i == 1 and loc[0] in ("device", "esc") and part in _UNION_TAGS))
    message = error["msg"].removeprefix("Value error, ")
    if error["type"] == "extra_forbidden":
        return f"{key}: unknown key"
    if error["type"] == "missing":
        return f"{key}: missing"
    if error["type"] == "value_error" and (not key or message.startswith(key.split(".")[0])):
        return message
    if error["type"] in ("union_tag_not_found", "union_tag_invalid") and key in _UNION_CHOICES:
        tag, values = _UNION_CHOICES[key]
        choices = ", ".join(repr(v) for v in values)
        if error["type"] == "union_tag_invalid":
            return f"{key}.{tag} = {error['ctx']['tag']!r}: not one of {choices}"
        return f"{key}.{tag}: missing, needed with the other {key} keys (one of {choices})"
    return f"{key} = {error['input']!r}: {message}"


def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node: Any = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ScenarioError(f"--set {dotted}: {'.'.join(parts[:depth])} has no item {part}")
            index = int(part)
            if last:
                node[index] = value
            node = node[index]
        elif isinstance(node, dict):
            if last:
                node[part] = value
            else:
                node = node.setdefault(part, {})
        else:
            raise ScenarioError(f"--set {dotted}: {'.'.join(parts[:depth])} is not a table")


def parse_override(text: str) -> tuple[str, Any]:
    """`key=value` with a TOML value (strings may be bare): ('speed.0.speed', 1.2)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ScenarioError(f"--set {text!r}: expected dotted.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.strip(), value


def load_scenario(name_or_path: str, overrides: list[str] = ()) -> tuple[Scenario, str]:
    """Load a built-in scenario by name or a TOML file by path; returns it and the file's text."""
    builtins = builtin_scenarios()
    path = builtins.get(name_or_path, Path(name_or_path))
    if not path.is_file():
        known = ", ".join(sorted(builtins))
        raise ScenarioError(f"{name_or_path}: no such scenario file or built-in scenario (built in: {known})")
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{path}: malformed TOML: {error}") from None
    for override in overrides:
        _set_dotted(data, *parse_override(override))
    try:
        return Scenario.model_validate(data), text
    except ValidationError as error:
        raise ScenarioError(f"{path.name}: {_describe(error.errors()[0])}") from None
