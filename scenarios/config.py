"""Scenario files (DESIGN.md §4.3): TOML → validated `Scenario`, with one-line errors.

Validation is done by pydantic models with ``extra="forbid"``, so an unknown key, a wrong type or
an out-of-range value is reported with its dotted key, e.g.
``walk.toml: speed.1.speed = 3.0: must be <= 2.5 m/s``.
"""
from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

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
        default=0.02, ge=0.0, le=0.2,
        description="relative step-to-step variability of the walking controller (seeded)")


class EmgConfig(_Strict):
    source: Literal["raw", "activation"] = Field(
        default="raw", description="'raw': noisy EMG → rectified → envelope; 'activation': envelope = activation")
    noise_ratio: float = Field(default=0.05, ge=0.0, le=1.0,
                               description="sensor noise RMS relative to the raw EMG RMS at full activation")
    envelope_cutoff_hz: float = Field(default=6.0, gt=0.0, le=50.0,
                                      description="low-pass cut-off of the envelope filter, Hz")


class DeviceConfig(_Strict):
    kind: Literal["none", "ankle_exo", "prosthesis", "afo"] = "none"


class EscConfig(_Strict):
    algorithm: Literal["none", "discrete", "perturbation", "state_dither"] = "none"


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
    speed: list[SpeedSegment] = Field(min_length=1)
    walker: WalkerConfig = WalkerConfig()
    emg: EmgConfig = EmgConfig()
    device: DeviceConfig = DeviceConfig()
    esc: EscConfig = EscConfig()
    log: LogConfig = LogConfig()

    @model_validator(mode="after")
    def _check_profile(self) -> "Scenario":
        start = 0.0
        for index, segment in enumerate(self.speed):
            if segment.until <= start:
                raise ValueError(f"speed.{index}.until = {segment.until}: must be > {start} "
                                 "(segments end in increasing order)")
            if segment.ramp > segment.until - start:
                raise ValueError(f"speed.{index}.ramp = {segment.ramp}: longer than its segment "
                                 f"({segment.until - start:g} s)")
            start = segment.until
        if self.device.kind != "none":
            raise ValueError(f"device.kind = {self.device.kind!r}: not available yet, only 'none' is")
        if self.esc.algorithm != "none":
            raise ValueError(f"esc.algorithm = {self.esc.algorithm!r}: needs a device, only 'none' is")
        return self

    @property
    def duration_s(self) -> float:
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


def _describe(error: dict[str, Any]) -> str:
    key = ".".join(str(part) for part in error["loc"])
    message = error["msg"].removeprefix("Value error, ")
    if error["type"] == "extra_forbidden":
        return f"{key}: unknown key"
    if error["type"] == "missing":
        return f"{key}: missing"
    if error["type"] == "value_error" and not key:
        return message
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
