"""Scenario files: every built-in validates, bad input names the key, overrides apply."""
import pytest

from esc_testbed.scenarios.config import (ScenarioError, builtin_scenarios, commanded_speed,
                                          load_scenario)

REQUIRED_BUILTINS = {"walk-sfs", "walk-fsf", "walk-slow-fast", "walk-fast-slow", "walk-smoke"}


def test_builtins_present_and_valid():
    assert REQUIRED_BUILTINS <= set(builtin_scenarios())
    for name in builtin_scenarios():
        scenario, text = load_scenario(name)
        assert scenario.name == name and text


def test_paper_protocols():
    sfs, _ = load_scenario("walk-sfs")
    assert [(s.until, s.speed) for s in sfs.speed] == [(300, 1.0), (600, 1.5), (900, 1.0)]
    slow_fast, _ = load_scenario("walk-slow-fast")
    assert commanded_speed(slow_fast.speed, 49.9) == 0.89
    assert commanded_speed(slow_fast.speed, 50.0) == 1.34
    assert slow_fast.duration_s == 100


def test_ramp_is_linear():
    scenario, _ = load_scenario("walk-smoke", ["speed.1.ramp=2.0"])
    start = scenario.speed[0].until
    middle = commanded_speed(scenario.speed, start + 1.0)
    assert middle == pytest.approx((scenario.speed[0].speed + scenario.speed[1].speed) / 2)


@pytest.mark.parametrize("scenario, override, message", [
    ("walk-smoke", "speed.0.speed=3.0", "speed.0.speed = 3.0"),
    ("walk-smoke", "speed.0.speed=0.1", "speed.0.speed = 0.1"),
    ("walk-smoke", "walker.stride=1", "walker.stride: unknown key"),
    ("walk-smoke", "seed='x'", "seed = 'x'"),
    ("walk-smoke", "speed.1.until=1.0", "speed.1.until = 1.0"),
    ("walk-smoke", "emg.source=surface", "emg.source = 'surface'"),
    ("exo-sfs", "esc.demodulation_phase='auto'", "esc.demodulation_phase = 'auto': must be a number (rad) or 'hpf'"),
    ("exo-sfs", "esc.demodulation_phase=0.1745", "esc.demodulation_phase=0.1745 must be at least 0.05 from quadrature"),
    ("exo-sfs", "esc.gamma=0", "esc.gamma = 0: must be non-zero"),
    ("exo-sfs", "esc.theta_margin=0.05", "esc.theta_margin=0.05 must be >= 0 and below the dither amplitude"),
    ("exo-sfs", "esc.theta_margin=-0.01", "esc.theta_margin = -0.01: Input should be greater than or equal to 0"),
    ("walk-smoke", "esc.a=0.02", "esc.algorithm: missing, needed with the other esc keys (one of 'none', 'discrete'"),
    ("walk-smoke", "device.lever_length_m=0.2", "device.kind: missing, needed with the other device keys (one of 'none', 'ankle_exo'"),
    ("walk-smoke", "esc.algorithm='newton'", "esc.algorithm = 'newton': not one of 'none', 'discrete'"),
    ("walk-smoke", "device.kind='exo'", "device.kind = 'exo': not one of 'none', 'ankle_exo'"),
])
def test_bad_values_name_the_key(scenario, override, message):
    with pytest.raises(ScenarioError) as error:
        load_scenario(scenario, [override])
    assert message in str(error.value)
    assert "\n" not in str(error.value)


def test_exo_esc_demodulates_in_phase_with_the_hpf_unless_told_otherwise():
    scenario, _ = load_scenario("exo-sfs")
    assert scenario.esc.demodulation_phase == "hpf"
    printed, _ = load_scenario("exo-sfs", ["esc.demodulation_phase=0"])
    assert printed.esc.demodulation_phase == 0.0


def test_exo_esc_theta_margin_defaults_to_half_the_dither():
    scenario, _ = load_scenario("exo-sfs")
    assert scenario.esc.theta_margin == pytest.approx(scenario.esc.a / 2)
    smaller, _ = load_scenario("exo-sfs", ["esc.a=0.01"])
    assert smaller.esc.theta_margin == pytest.approx(0.005)
    held, _ = load_scenario("exo-sfs", ["esc.theta_margin=0"])
    assert held.esc.theta_margin == 0.0


def test_malformed_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="malformed TOML"):
        load_scenario(str(bad))
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario(str(tmp_path / "absent.toml"))
