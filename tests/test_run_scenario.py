"""End-to-end scenario runs: real (short) simulations through the CLI, recorded and read back."""
from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from esc_testbed.cli import main
from esc_testbed.logs.reader import read_recording

#: DESIGN.md §4.2 topics that apply without a device, with their minimum rates (Hz; 0 = once).
REQUIRED_TOPICS = {"/world/transforms": 50, "/world/scene": 0, "/walker/state": 100,
                   "/walker/muscles": 100, "/walker/emg": 30, "/walker/torques": 10,
                   "/walker/contacts": 10, "/gait/events": 0}


@pytest.fixture(scope="module")
def smoke_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("smoke") / "walk-smoke.mcap"
    assert main(["run", "walk-smoke", "--out", str(path), "--quiet"]) == 0
    return path


def test_smoke_recording_decodes_with_mcap_protobuf_alone(smoke_recording):
    counts: dict[str, int] = {}
    last_time: dict[str, float] = {}
    with open(smoke_recording, "rb") as file:
        reader = make_reader(file, decoder_factories=[DecoderFactory()])
        metadata = {record.name: record.metadata for record in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
        for _, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            last_time[channel.topic] = message.log_time / 1e9
    assert metadata["run"]["scenario"] == "walk-smoke"
    assert metadata["run_end"]["stop_reason"] == "completed"
    assert "model.xml" in attachments
    duration = float(metadata["run_end"]["sim_time_s"])
    for topic, rate in REQUIRED_TOPICS.items():
        assert counts.get(topic, 0) >= max(1, 0.98 * rate * duration), topic


def test_smoke_walk_does_not_fall_and_tracks_speed(smoke_recording):
    recording = read_recording(smoke_recording)
    events = recording.topics["/gait/events"]
    assert "fall" not in list(events["kind"])
    state = recording.topics["/walker/state"]
    t, x, commanded = state["time"], state["pelvis_x"], state["commanded_speed"]
    steady = (t > 3.0) & (t < 8.0)  # after the start transient, before the ramp
    achieved = (x[steady][-1] - x[steady][0]) / (t[steady][-1] - t[steady][0])
    assert achieved == pytest.approx(commanded[steady].mean(), rel=0.10)


def test_info_settle_leaves_out_the_start_of_each_segment(smoke_recording, capsys):
    """The smoke walk's gait numbers, from `info --json`, with and without a settling time."""
    import json
    assert main(["info", str(smoke_recording), "--json"]) == 0
    whole = json.loads(capsys.readouterr().out)["segments"][0]
    assert main(["info", str(smoke_recording), "--json", "--settle", "3"]) == 0
    settled = json.loads(capsys.readouterr().out)["segments"][0]
    assert 0 < settled["strides"] < whole["strides"]
    assert 90 <= settled["cadence_steps_per_min"] <= 140
    assert 0.55 <= settled["stance_fraction"] <= 0.70


def test_info_check_rates_the_smoke_walk_against_the_normative_bands(smoke_recording, capsys):
    """`info --check`: the 1.0-m/s segment of the smoke walk (the 1.3-m/s one is mostly a ramp
    and too short to settle) meets its cadence, stance and reserve bands and did not fall."""
    import json
    assert main(["info", str(smoke_recording), "--settle", "3", "--check"]) == 0
    printed = capsys.readouterr().out
    assert "checks against issue 2's normative bands" in printed and " met" in printed
    assert main(["info", str(smoke_recording), "--settle", "3", "--check", "--json"]) == 0
    first = json.loads(capsys.readouterr().out)["checks"][0]
    assert first["commanded_speed"] == pytest.approx(1.0)
    rows = {r["name"]: r for r in first["rows"]}
    for name in ("cadence at 1 m/s (steps/min)", "stance fraction", "falls"):
        assert rows[name]["ok"] is True, rows[name]
    assert rows["first vertical-GRF peak (BW)"]["band"] == "0.95–1.5"
    assert all(r["ok"] is not None for r in first["rows"])


def test_info_check_measures_from_10_s_after_each_change_unless_told(smoke_recording, capsys):
    """Issue 2 judges the gait from 10 s after each change: `info --check` leaves out those
    strides by default (the smoke walk's segments are shorter, so none is left), plain `info`
    does not, and ``--settle`` overrides both."""
    import json
    assert main(["info", str(smoke_recording), "--check"]) == 0
    assert "gait measures from 10 s after each change" in capsys.readouterr().out
    assert main(["info", str(smoke_recording), "--check", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["segments"][0]["strides"] == 0
    assert main(["info", str(smoke_recording), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["segments"][0]["strides"] > 0
    assert main(["info", str(smoke_recording), "--check", "--settle", "0"]) == 0
    assert "gait measures from 0 s after each change" in capsys.readouterr().out


def test_same_seed_same_payloads(tmp_path):
    payloads = []
    for run in range(2):
        path = tmp_path / f"run{run}.mcap"
        assert main(["run", "walk-smoke", "--out", str(path), "--quiet",
                     "--set", "speed.0.until=1.0", "--set", "speed.1.until=2.0",
                     "--set", "speed.1.ramp=0.5"]) == 0
        with open(path, "rb") as file:
            payloads.append([(c.topic, m.log_time, m.data)
                             for _, c, m in make_reader(file).iter_messages()])
    assert payloads[0] == payloads[1]


@pytest.mark.parametrize("arguments, fragment", [
    (["run", "walk-smoke", "--set", "speed.0.speed=9"], "speed.0.speed = 9"),
    (["run", "no-such-scenario"], "no-such-scenario"),
    (["run", "walk-smoke", "--out", "/proc/forbidden/x.mcap"], "/proc/forbidden/x.mcap"),
    (["info", "/nonexistent/run.mcap"], "/nonexistent/run.mcap"),
])
def test_bad_input_is_one_line_exit_2(arguments, fragment):
    process = subprocess.run([sys.executable, "-m", "esc_testbed", *arguments],
                             capture_output=True, text=True, timeout=120)
    assert process.returncode == 2
    assert fragment in process.stderr
    assert len(process.stderr.strip().splitlines()) == 1
    assert "Traceback" not in process.stderr


def test_info_into_a_closed_pipe_ends_without_a_traceback(smoke_recording):
    """`esc-testbed info RUN.mcap | head`: a pipe closed before `info` writes (here by `true`,
    which reads nothing and exits while `info` is still loading) ends it without a traceback."""
    command = shlex.join([sys.executable, "-m", "esc_testbed", "info", str(smoke_recording), "--check"])
    process = subprocess.run(f"{command} | true",
                             shell=True, capture_output=True, text=True, timeout=120)
    assert "Traceback" not in process.stderr and "BrokenPipeError" not in process.stderr


def test_a_speed_outside_the_walked_range_warns_in_one_line_and_runs(tmp_path, capsys):
    """2.0 m/s is a valid command (0.5-2.5 m/s) but above the 0.8-1.8 m/s the controller is
    tested on: one warning line naming the key and the range, and the run goes ahead."""
    code = main(["run", "walk-smoke", "--out", str(tmp_path / "fast.mcap"), "--quiet",
                 "--set", "speed.0.until=0.2", "--set", "speed.1.until=0.4",
                 "--set", "speed.1.speed=2.0", "--set", "speed.1.ramp=0"])
    assert code == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1
    assert "speed.1.speed = 2 m/s" in warnings[0] and "0.8-1.8 m/s" in warnings[0]


@pytest.mark.parametrize("variability, warned", [(0.01, True), (0.0075, False)])
def test_a_device_at_more_step_variability_than_walked_warns(tmp_path, capsys, variability,
                                                              warned):
    """exo-sfs falls at 0.01 rad of step variability (all of seeds 0-2) and completes at 0.0075:
    above that, one warning line naming the key, the device and the tested limit."""
    code = main(["run", "exo-sfs", "--out", str(tmp_path / "exo.mcap"), "--quiet",
                 "--set", "speed.0.until=0.2", "--set", "speed.1.until=0.4",
                 "--set", "speed.2.until=0.6", "--set", f"walker.step_variability={variability}"])
    assert code == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == int(warned)
    if warned:
        assert ("walker.step_variability = 0.01 rad" in warnings[0]
                and "'ankle_exo'" in warnings[0] and "0.0075 rad" in warnings[0])


def test_sigterm_leaves_a_valid_recording(tmp_path):
    path = tmp_path / "terminated.mcap"
    process = subprocess.Popen([sys.executable, "-m", "esc_testbed", "run", "walk-sfs",
                                "--out", str(path), "--quiet"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 200_000):
        time.sleep(0.2)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr
    assert "terminated" in stderr
    recording = read_recording(path)
    assert recording.metadata["run_end"]["stop_reason"] == "terminated"
    sim_time = float(recording.metadata["run_end"]["sim_time_s"])
    assert sim_time > 0
    assert recording.topics["/walker/state"]["time"][-1] == pytest.approx(sim_time, abs=0.05)


@pytest.mark.parametrize("signal_number, exit_code, stop_reason", [
    (signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_a_stop_signal_inside_a_logging_flush_leaves_a_whole_recording(
        tmp_path, monkeypatch, signal_number, exit_code, stop_reason):
    """The signal arrives at the worst moment, while the EMG block is being written (the
    envelopes taken, the rows not yet): the run still stops cleanly with every EMG row it had."""
    from esc_testbed.envs import simulation as simulation_module

    kept = simulation_module.Simulation.kept_emg_envelopes
    sent = []

    def kept_then_signal(self):
        envelopes = kept(self)
        if len(envelopes) and self.time > 1.0 and not sent:
            sent.append(self.time)
            os.kill(os.getpid(), signal_number)
        return envelopes

    monkeypatch.setattr(simulation_module.Simulation, "kept_emg_envelopes", kept_then_signal)
    path = tmp_path / "stopped.mcap"
    assert main(["run", "walk-smoke", "--out", str(path), "--quiet"]) == exit_code
    recording = read_recording(path)
    assert recording.metadata["run_end"]["stop_reason"] == stop_reason
    emg_time = recording["/walker/emg"]["time"]
    assert len(sent) == 1 and emg_time[-1] >= sent[0] - 1e-9
    assert np.all(np.diff(emg_time) > 0)


def test_divergence_stops_the_run_with_a_valid_recording(tmp_path, monkeypatch):
    """A physics blow-up (here: a NaN injected into the state) ends the run with exit code 4."""
    from esc_testbed.envs import simulation as simulation_module

    tick = simulation_module.Simulation.tick

    def diverging_tick(self):
        if self.time > 1.0:
            self.data.qvel[0] = np.nan
        return tick(self)

    monkeypatch.setattr(simulation_module.Simulation, "tick", diverging_tick)
    path = tmp_path / "diverged.mcap"
    assert main(["run", "walk-smoke", "--out", str(path), "--quiet"]) == 4
    recording = read_recording(path)
    assert recording.metadata["run_end"]["stop_reason"] == "diverged"
    assert recording["/gait/events"]["kind"][-1] == "fall"
    assert recording["/walker/state"]["time"][-1] > 0.9


def test_a_walker_without_muscle_drive_falls_and_the_run_says_so(tmp_path, monkeypatch):
    """Switch the muscles off (zero excitation, zero reserves): gravity wins, exit code 3."""
    from esc_testbed.controllers.walking import WalkingController

    compute = WalkingController.compute

    def limp(self, *args, **kwargs):
        output = compute(self, *args, **kwargs)
        output.excitation[:] = 0.0
        output.reserve_torque[:] = 0.0
        return output

    monkeypatch.setattr(WalkingController, "compute", limp)
    path = tmp_path / "fell.mcap"
    assert main(["run", "walk-smoke", "--out", str(path), "--quiet"]) == 3
    recording = read_recording(path)
    assert recording.metadata["run_end"]["stop_reason"] == "fell"
    events = recording["/gait/events"]
    assert events["kind"][-1] == "fall"
    assert events["time"][-1] < 2.0
