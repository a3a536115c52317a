"""Summary on a synthetic gait with known cadence, stride length, stance and GRF peaks."""

from __future__ import annotations

import io
import json
import re

import numpy as np
import pytest

from esc_testbed.logs import Recorder, read_recording
from esc_testbed.logs.summary import G, format_summary, segments, summarize

MASS = 75.0
BW = MASS * G
DT = 0.01
STANCE = 0.6
# (until s, speed m/s, stride time s); stride length = speed * stride time
PROFILE = [(10.0, 1.0, 1.0), (20.0, 1.5, 0.8)]
# vertical GRF over one stance (phase 0..1), body weights: peaks 1.2 and 1.1, valley 0.8
GRF_PHASE, GRF_BW = [0.0, 0.25, 0.5, 0.75, 1.0], [0.0, 1.2, 0.8, 1.1, 0.0]
JOINTS = ("hip_r", "knee_r", "ankle_r")
# right leg: ankle 0 -> 20 -> 0 deg over each stance, knee at 10 deg in stance and flexing to
# 60 deg mid-swing
ANKLE_RANGE_DEG, KNEE_PEAK_DEG = 20.0, 60.0
STANCE_KNEE_DEG = 10.0  # knee flexion held through each stance, so also at heel strike


SOLEUS_PEAK_PHASE = 0.45  # right soleus activation peaks here in every stride


def right_phase(t: float) -> float:
    start = 0.0
    for until, _, stride_t in PROFILE:
        if t < until:
            break
        start = until
    return ((t - start) % stride_t) / stride_t


def right_leg_angles(t: float) -> list[float]:
    phase = right_phase(t)
    if phase < STANCE:
        return [0.0, -np.radians(STANCE_KNEE_DEG),
                np.radians(ANKLE_RANGE_DEG) * np.sin(np.pi * phase / STANCE)]
    swing = (phase - STANCE) / (1 - STANCE)
    knee_deg = STANCE_KNEE_DEG + (KNEE_PEAK_DEG - STANCE_KNEE_DEG) * np.sin(np.pi * swing)
    return [0.0, -np.radians(knee_deg), 0.0]


def synthetic(fall_at: float | None = 15.3) -> bytes:
    """Walk PROFILE: heel strikes every stride time, left half a stride after right."""
    events = []  # (t, leg, kind, stride)
    start = 0.0
    for until, _, stride_t in PROFILE:
        for k in range(round((until - start) / stride_t)):
            for leg, shift in (("right", 0.0), ("left", 0.5)):
                hs = start + (k + shift) * stride_t
                events.append((round(hs, 6), leg, "heel_strike", k))
                events.append((round(hs + STANCE * stride_t, 6), leg, "toe_off", k))
        start = until
    events.sort()
    n = round(PROFILE[-1][0] / DT)
    t = np.arange(n) * DT
    speed = np.where(t < PROFILE[0][0], PROFILE[0][1], PROFILE[1][1])
    x = np.cumsum(speed) * DT - speed[0] * DT
    forces = {"right": np.zeros(n), "left": np.zeros(n)}
    for leg in forces:
        hs = [e[0] for e in events if e[1] == leg and e[2] == "heel_strike"]
        to = [e[0] for e in events if e[1] == leg and e[2] == "toe_off"]
        for a, b in zip(hs, to):
            sel = (t >= a - 1e-9) & (t <= b + 1e-9)
            forces[leg][sel] = BW * np.interp((t[sel] - a) / (b - a), GRF_PHASE, GRF_BW)
    buf = io.BytesIO()
    with Recorder(buf, run_metadata={"scenario": "synthetic", "body_mass_kg": str(MASS)},
                  model_xml="<mujoco/>") as rec:
        pending = list(events)
        for i in range(n):
            while pending and pending[0][0] <= t[i] + 1e-9:
                rec.write_gait_event(*pending.pop(0))
            rec.write_walker_state(t[i], speed[i], x[i], 0.95, 0.0, speed[i], JOINTS,
                                   right_leg_angles(t[i]), [0, 0, 0])
            soleus = np.exp(-((right_phase(t[i]) - SOLEUS_PEAK_PHASE) / 0.05) ** 2)
            rec.write_muscles(t[i], ("soleus_r",), [soleus], [soleus], [1000 * soleus])
            fr, fl = forces["right"][i], forces["left"][i]
            # heel carries the first half of each stance, the toe the rest: only sums matter
            rec.write_contacts(t[i], ("heel_r", "toe_r", "heel_l", "toe_l"),
                               [0.5 * fr, 0.5 * fr, 0.3 * fl, 0.7 * fl], [0, 0, 0, 0])
            net = np.array([10.0, 20.0, 30.0]) * np.sin(2 * np.pi * t[i])
            rec.write_torques(t[i], JOINTS, net, [0, 0, 0], net * [0.05, 0.1, 0.02], net)
        if fall_at is not None:
            rec.write_gait_event(fall_at, "right", "fall", 0)
        rec.write_metadata("run_end", {"real_time_factor": "42.000", "stop_reason": "completed",
                                       "sim_time_s": "20.0"})
    return buf.getvalue()


@pytest.fixture(scope="module")
def summary():
    return summarize(read_recording(synthetic()))


def test_segments_split_at_the_speed_step(summary):
    segs = summary["segments"]
    assert [(s["start_s"], s["end_s"], s["commanded_speed"], s["ramp"]) for s in segs] == \
        [(0.0, pytest.approx(10.0), 1.0, False), (pytest.approx(10.0), pytest.approx(20.0), 1.5,
                                                  False)]


@pytest.mark.parametrize("k", [0, 1])
def test_known_gait_numbers(summary, k):
    seg = summary["segments"][k]
    _, speed, stride_t = PROFILE[k]
    assert seg["achieved_speed"] == pytest.approx(speed, rel=1e-6)
    assert seg["stride_speed_min"] == pytest.approx(speed, rel=1e-6)
    assert seg["cadence_steps_per_min"] == pytest.approx(120.0 / stride_t, rel=1e-6)
    assert seg["stride_length_m"] == pytest.approx(speed * stride_t, rel=1e-6)
    assert seg["stance_fraction"] == pytest.approx(STANCE, rel=1e-6)
    assert seg["grf_peak1_bw"] == pytest.approx(1.2, abs=1e-6)
    assert seg["grf_peak2_bw"] == pytest.approx(1.1, abs=1e-6)
    assert seg["grf_two_peaks_fraction"] == 1.0
    assert seg["reserve_share"] == {"hip_r": pytest.approx(0.05), "knee_r": pytest.approx(0.1),
                                    "ankle_r": pytest.approx(0.02)}
    assert seg["strides_within_5pct"] == 1.0
    assert seg["stance_ankle_range_deg"] == pytest.approx(ANKLE_RANGE_DEG, abs=0.5)
    assert seg["toe_off_ankle_deg"] == pytest.approx(0.0, abs=2.0)  # 0 -> 20 -> 0 deg
    assert seg["swing_knee_flexion_peak_deg"] == pytest.approx(KNEE_PEAK_DEG, abs=0.5)
    assert seg["heel_strike_knee_flexion_deg"] == pytest.approx(STANCE_KNEE_DEG, abs=0.5)
    assert seg["heel_strike_ankle_deg"] == pytest.approx(0.0, abs=0.5)
    assert seg["activation_peak_phase"] == {"soleus": pytest.approx(SOLEUS_PEAK_PHASE, abs=0.02)}
    # the bump's top, 1, give or take the sample grid: exp(-(DT / 2 / stride_t / 0.05)^2)
    assert seg["activation_peak_value"] == {"soleus": pytest.approx(1.0, abs=0.01)}
    # the soleus bump exp(-((phase - 0.45) / 0.05)^2) is >= 0.95 over 2 * 0.05 * sqrt(-ln 0.95)
    # of each stride, give or take the 1.5 samples a stride can add or drop
    assert seg["activation_saturation"]["soleus_r"] == pytest.approx(
        2 * 0.05 * np.sqrt(-np.log(0.95)), abs=1.5 * DT / stride_t)
    # whole strides only: those crossing the speed change or the end do not count
    assert seg["strides"] >= 2 * (10.0 / stride_t - 2)


def test_falls_and_real_time_factor(summary):
    assert summary["falls"] == 1 and summary["fall_times_s"] == [15.3]
    assert [s["falls"] for s in summary["segments"]] == [0, 1]
    assert summary["real_time_factor"] == 42.0 and summary["body_mass_kg"] == MASS


def test_summary_is_json_and_formats_as_a_table(summary):
    json.dumps(summary, default=float)
    text = format_summary(summary)
    assert "42.0x" in text and "falls: 1 at 15.30 s" in text
    assert "120.0" in text and "150.0" in text  # cadences
    assert "hip_r 5.0%" in text
    assert re.search(r"soleus \d+% \(1\.00\)", text)  # peak phase and the peak's activation
    assert re.search(r"saturated \(activation ≥ 0.95\), share of the segment: soleus_r \d%", text)


def test_ramp_is_its_own_segment():
    t = np.arange(0, 12, DT)
    speed = np.interp(t, [0, 5, 7, 12], [1.0, 1.0, 1.5, 1.5])
    segs = segments(t, speed)
    assert [s["ramp"] for s in segs] == [False, True, False]
    assert segs[1]["commanded_from"] == pytest.approx(1.0, abs=0.01)
    assert segs[1]["commanded_to"] == pytest.approx(1.5, abs=0.01)
    assert segs[0]["end_s"] == segs[1]["start_s"] and segs[1]["end_s"] == segs[2]["start_s"]
    assert segs[2]["commanded_speed"] == 1.5


def test_short_constant_run_alone_is_not_a_ramp():
    t = np.arange(0, 0.5, DT)
    (seg,) = segments(t, np.full_like(t, 1.2))
    assert not seg["ramp"] and seg["commanded_speed"] == 1.2


def test_recording_without_gait_still_summarises():
    buf = io.BytesIO()
    with Recorder(buf, run_metadata={}, model_xml="") as rec:
        rec.write_walker_state(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, (), [], [])
    summary = summarize(read_recording(buf.getvalue()))
    assert summary["segments"][0]["achieved_speed"] is None
    assert "falls: 0" in format_summary(summary)


def test_settle_time_drops_early_strides():
    rec = read_recording(synthetic())
    full, settled = summarize(rec), summarize(rec, settle_s=5.0)
    for a, b in zip(full["segments"], settled["segments"]):
        assert b["strides"] < a["strides"]
        assert b["cadence_steps_per_min"] == pytest.approx(a["cadence_steps_per_min"])
        assert b["stride_length_m"] == pytest.approx(a["stride_length_m"])
    assert [s["falls"] for s in settled["segments"]] == [0, 1]
