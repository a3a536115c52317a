"""`logs.gait_check`: a segment's gait measures against issue 2's normative bands."""

from __future__ import annotations

from esc_testbed.logs.gait_check import check_segment, check_summary, format_checks


def segment(**overrides):
    seg = {"start_s": 0.0, "end_s": 300.0, "ramp": False, "commanded_speed": 1.5,
           "strides_within_5pct": 1.0, "cadence_steps_per_min": 120.0, "stance_fraction": 0.6,
           "grf_two_peaks_fraction": 1.0, "grf_peak1_bw": 1.2, "grf_peak2_bw": 1.1,
           "stance_ankle_range_deg": 20.0, "swing_knee_flexion_peak_deg": 60.0,
           "reserve_share": {"hip_r": 0.02, "knee_r": 0.04}, "falls": 0,
           "activation_peak_phase": {"tibialis_anterior": 0.98, "soleus": 0.45,
                                     "gastrocnemius": 0.47, "vasti": 0.1, "glutei": 0.05,
                                     "hamstrings": 0.95, "hip_flexors": 0.6,
                                     "rectus_femoris": 0.6, "biceps_femoris_short": 0.7}}
    seg.update(overrides)
    return seg


def verdicts(seg):
    return {r["name"]: r["ok"] for r in check_segment(seg)}


def test_a_normative_segment_meets_every_band():
    rows = verdicts(segment())
    assert all(rows.values()) and "cadence at 1.5 m/s (steps/min)" in rows
    assert "largest reserve share (knee_r)" in rows


def test_each_miss_is_named():
    rows = verdicts(segment(grf_peak1_bw=1.73, strides_within_5pct=0.96, falls=1,
                            reserve_share={"hip_r": 0.02, "knee_r": 0.12}))
    missed = {name for name, ok in rows.items() if ok is False}
    assert missed == {"first vertical-GRF peak (BW)", "strides within ±5 % of the command",
                      "falls", "largest reserve share (knee_r)"}


def test_activation_peaks_are_checked_against_the_normative_windows_across_heel_strike():
    seg = segment()
    seg["activation_peak_phase"] = {**seg["activation_peak_phase"], "hamstrings": 0.5,
                                    "tibialis_anterior": 0.03}
    rows = verdicts(seg)
    assert rows["hamstrings activation peak"] is False  # mid-cycle, not terminal swing
    assert rows["tibialis_anterior activation peak"] is True  # just after heel strike
    seg["activation_peak_phase"]["tibialis_anterior"] = 0.62  # its early-swing burst
    assert verdicts(seg)["tibialis_anterior activation peak"] is True


def test_a_peak_just_past_a_window_edge_prints_outside_it():
    seg = segment()
    seg["activation_peak_phase"] = {**seg["activation_peak_phase"], "gastrocnemius": 0.502}
    assert verdicts(seg)["gastrocnemius activation peak"] is False
    line = next(line for line in format_checks(check_summary({"segments": [seg]}), 10.0).splitlines()
                if "gastrocnemius" in line)
    assert "50.2%" in line and "40%–50%" in line and line.endswith("MISSED")


def test_unmeasured_is_not_a_pass_and_cadence_only_at_the_named_speeds():
    rows = verdicts(segment(commanded_speed=1.25, grf_peak2_bw=None))
    assert rows["second vertical-GRF peak (BW)"] is None
    assert not any(name.startswith("cadence") for name in rows)


def test_ramps_are_not_checked():
    summary = {"segments": [segment(), segment(ramp=True, start_s=300.0, end_s=320.0)]}
    assert [c["start_s"] for c in check_summary(summary)] == [0.0]
