"""`esc_testbed.logs.report` on synthetic, seeded recordings with a planted EMG landscape."""

from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from esc_testbed.logs import Recorder
from esc_testbed.logs.report import ReportError, make_report, report_main
from esc_testbed.logs.schemas import MESSAGES

Cycle = MESSAGES["GaitCycleObjective"]
LEVERS = (0.17, 0.19, 0.21, 0.23, 0.25)
#: planted sweep optimum per speed: at the upper bound when slow, inside when fast
OPTIMUM = {1.0: 0.25, 1.5: 0.19}
TRIALS, PER_LEVER = 4, 20
MUSCLES = ["soleus_r", "tibialis_anterior_r", "soleus_l", "tibialis_anterior_l"]
PNG = b"\x89PNG\r\n\x1a\n"


def landscape(speed: float, lever: float) -> float:
    return 1.0 + 150.0 * (lever - OPTIMUM[speed]) ** 2


def cycle(t, speed, condition, trial, lever, area, *, excluded=False, it=0, stride=0):
    return Cycle(time=t, leg="right", stride=stride, duration_s=1.0, commanded_speed=speed,
                 condition=condition, trial=trial, lever_length_m=lever, excluded=excluded,
                 esc_iteration=it, names=["soleus_r", "tibialis_anterior_r"],
                 areas=[area * 0.6, area * 0.4], emg_area=area)


def write_baseline(path, *, flat=False, seed=1):
    """TRIALS trials x 5 levers x PER_LEVER cycles per speed, plus no spring; returns the
    expected paired blocks per speed (trial-major, within-trial cycle order)."""
    rng = np.random.default_rng(seed)
    blocks = {}
    t = 0.0
    with Recorder(path, run_metadata={"scenario": "exo-baseline", "seed": str(seed),
                                      "device": "ankle_exo"}, model_xml="<mujoco/>") as rec:
        for speed in OPTIMUM:
            per_trial = []
            for trial in range(TRIALS):
                cols = []
                for j, lever in enumerate(LEVERS):
                    mean = 1.0 if flat else landscape(speed, lever)
                    # one trial has 3 surplus cycles at one lever: truncated out of the tests
                    n = PER_LEVER + (3 if (trial == 1 and j == 2) else 0)
                    values = mean * (1 + 0.1 * rng.standard_normal(n))
                    # a slider-moving cycle before each lever: dropped everywhere
                    t += 1.0
                    rec.write_message("/objective/ankle_exo", t,
                                      cycle(t, speed, "baseline", trial, lever, 99.0,
                                            excluded=True))
                    for v in values:
                        t += 1.0
                        rec.write_message("/objective/ankle_exo", t,
                                          cycle(t, speed, "baseline", trial, lever, float(v)))
                    cols.append(values[:PER_LEVER])
                per_trial.append(np.column_stack(cols))
                for v in 1.6 * (1 + 0.1 * rng.standard_normal(10)):
                    t += 1.0
                    rec.write_message("/objective/ankle_exo", t,
                                      cycle(t, speed, "no_spring", trial, 0.0, float(v)))
            blocks[speed] = np.vstack(per_trial)
            # settling cycles during the ramp to the next speed: excluded, at odd speeds
            for ramp_speed in (1.23, 1.37):
                t += 1.0
                rec.write_message("/objective/ankle_exo", t,
                                  cycle(t, ramp_speed, "baseline", 0, 0.25, 50.0, excluded=True))
    return blocks


# --- ESC run: slow / fast / slow, the lever relaxes toward the planted optimum -----------------
def ta_shape(phase):
    return 0.25 * np.exp(-((phase - 0.05) / 0.06) ** 2) + 0.2 * np.exp(-((phase - 0.8) / 0.1) ** 2)


def sol_shape(phase):
    return 0.5 * np.exp(-((phase - 0.45) / 0.1) ** 2)


def write_esc(path, *, speeds=(1.0, 1.5, 1.0), regime_s=130.0, rate=50.0, emg=True, seed=2,
              tau=15.0, theta_offset_m=0.0):
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    total = regime_s * len(speeds)
    t = np.arange(0.0, total, dt)
    k = np.minimum((t // regime_s).astype(int), len(speeds) - 1)
    v = np.array(speeds)[k]
    # lever: exponential approach to the optimum of the current speed
    lever = np.empty_like(t)
    cur = 0.21
    for i in range(len(t)):
        cur += (OPTIMUM[v[i]] - cur) * dt / tau
        lever[i] = cur
    period = np.where(v < 1.2, 1.2, 1.0)
    phase_total = np.cumsum(dt / period)
    phase = phase_total % 1.0
    hs_idx = np.flatnonzero(np.diff(np.floor(phase_total)) > 0) + 1
    amp = 1.0 + 20.0 * np.abs(lever - np.vectorize(OPTIMUM.get)(v))
    ta = ta_shape(phase) * amp
    sol = sol_shape(phase) * (1.0 + 0.3 * (amp - 1.0))
    left = (phase + 0.5) % 1.0
    with Recorder(path, run_metadata={"scenario": "exo-sfs", "seed": str(seed),
                                      "device": "ankle_exo"}, model_xml="<mujoco/>") as rec:
        hs_set = set(hs_idx.tolist())
        stride, it, acc, last_hs, skip = 0, 0, [], None, False
        for i, ti in enumerate(t):
            rec.write_walker_state(ti, v[i], 0.0, 0.9, 0.0, v[i], ["hip_r"], [0.0], [0.0])
            rec.write_ankle_exo(ti, lever[i], lever[i], False, 100.0, 10.0, 0.1)
            if emg:
                env = np.array([sol[i], ta[i], sol_shape(left[i]), ta_shape(left[i])])
                rec.write_emg(ti, MUSCLES, env * (1 + 0.05 * rng.standard_normal(4)))
            if i in hs_set:
                rec.write_gait_event(ti, "right", "heel_strike", stride)
                if last_hs is not None:
                    a = slice(last_hs, i)
                    area = float((ta[a].sum() + sol[a].sum()) * dt)
                    moved, skip = skip, False  # slider moving: excluded, not in the objective
                    rec.write_message("/objective/ankle_exo", ti,
                                      cycle(ti, v[i], "esc", 0, float(lever[i]),
                                            10 * area if moved else area, excluded=moved,
                                            it=it, stride=stride))
                    if not moved:
                        acc.append(area)
                    if len(acc) == 3:
                        rec.write_esc("ankle_exo", ti, it, ["lever_length_m"], [lever[i] + theta_offset_m],
                                      [lever[i] + 0.002 * math.cos(0.55 * it)], sum(acc),
                                      [0.0])
                        it, acc, skip = it + 1, [], it % 2 == 0
                last_hs = i
                stride += 1
            elif i - 1 in hs_set:
                rec.write_gait_event(ti + 0.5 * period[i], "left", "heel_strike", stride)
    return path


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    out = {"baseline": d / "baseline.mcap", "flat": d / "flat.mcap", "esc": d / "sfs.mcap",
           "esc_no_emg": d / "sfs_no_emg.mcap"}
    out["blocks"] = write_baseline(out["baseline"])
    out["flat_blocks"] = write_baseline(out["flat"], flat=True, seed=5)
    write_esc(out["esc"])
    write_esc(out["esc_no_emg"], speeds=(1.0, 1.5), regime_s=40.0, emg=False)
    return out


@pytest.fixture(scope="module")
def full(recordings, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return make_report([str(recordings["baseline"]), str(recordings["esc"])], str(out))


def test_sweep_optimum_is_the_planted_one(full):
    assert set(full.optimum_m) == set(OPTIMUM)
    for speed, lever in OPTIMUM.items():
        assert full.optimum_m[speed] == pytest.approx(lever)
    assert full.sweeps[1.0].optimum_at_bound and not full.sweeps[1.5].optimum_at_bound


def test_per_muscle_areas_split_the_objective(full):
    """The planted cycles carry soleus 60 % and TA 40 % of each area: their medians per lever
    and with no spring are those shares of the sweep's medians, in the CSV and the report."""
    with open(full.tables["muscle_areas"]) as f:
        rows = list(csv.DictReader(f))
    for speed, sw in full.sweeps.items():
        assert set(sw.muscle_areas) == {"soleus", "tibialis_anterior"}
        for group, share in (("soleus", 0.6), ("tibialis_anterior", 0.4)):
            for mm, median in sw.medians.items():
                assert np.median(sw.muscle_areas[group][mm]) == pytest.approx(share * median)
            assert np.median(sw.muscle_areas[group][None]) == pytest.approx(
                share * np.median(sw.no_spring))
        assert sum(float(r["speed_m_s"]) == speed for r in rows) == 2 * (len(sw.levers_m) + 1)
    assert "### EMG area per muscle" in open(full.report_md).read()


def test_friedman_and_bonferroni_wilcoxon_on_the_paired_blocks(full, recordings):
    with open(full.tables["table1_wilcoxon"]) as f:
        csv_rows = {(float(r["speed_m_s"]), float(r["lever_a_m"]), float(r["lever_b_m"])): r
                    for r in csv.DictReader(f)}
    for speed, expected in recordings["blocks"].items():
        sw = full.sweeps[speed]
        # paired by trial and within-trial order, the 3 surplus cycles truncated away
        np.testing.assert_array_equal(sw.blocks, expected)
        assert sw.truncated_cycles == 3 and sw.excluded_cycles == TRIALS * len(LEVERS)
        assert sw.friedman_p < 0.01
        assert sw.friedman_p == pytest.approx(stats.friedmanchisquare(*expected.T).pvalue)
        pairs = list(itertools.combinations(range(len(LEVERS)), 2))
        assert len(sw.pairs) == len(pairs) == 10
        for a, b in pairs:
            p = stats.wilcoxon(expected[:, a], expected[:, b]).pvalue
            got = sw.pair(LEVERS[a], LEVERS[b])
            assert got.p == pytest.approx(p)
            assert got.p_bonferroni == pytest.approx(min(1.0, p * len(pairs)))
            row = csv_rows[(speed, LEVERS[a], LEVERS[b])]
            assert float(row["p_bonferroni"]) == pytest.approx(min(1.0, p * len(pairs)))
            assert row["significant"] == str(min(1.0, p * len(pairs)) < 0.05)
        # variance (Table II) over all kept cycles, surplus included
        v = sw.samples[210]
        assert len(v) == TRIALS * PER_LEVER + 3


def test_flat_landscape_is_not_significant(recordings, tmp_path):
    res = make_report([str(recordings["flat"])], str(tmp_path))
    for speed, sw in res.sweeps.items():
        assert sw.friedman_p > 0.05
        capped = [p.p_bonferroni for p in sw.pairs if p.p * len(sw.pairs) >= 1]
        assert all(c == 1.0 for c in capped)


def test_every_figure_is_a_png_and_listed(full):
    names = set(full.figures)
    assert {"fig5_baseline_1p00ms", "fig5_baseline_1p50ms", "fig6_esc_exo-sfs",
            "fig7_envelopes_exo-sfs", "fig8_correlation_1p00ms", "fig8_correlation_1p50ms"} <= names
    md = open(full.report_md).read()
    for path in list(full.figures.values()) + list(full.tables.values()):
        with open(path, "rb") as f:
            head = f.read(8)
        if path.endswith(".png"):
            assert head == PNG
        assert path.rsplit("/", 1)[-1] in md
    for table in ("sweep_optimum", "table1_friedman", "table1_wilcoxon", "table2_variance",
                  "esc_regimes", "esc_summary", "rms_change", "table1_bonferroni_1p00ms",
                  "table1_bonferroni_1p50ms"):
        assert table in full.tables
    assert "Friedman" in md and "Bonferroni" in md and not full.skipped


def test_fig8_correlation_signs_follow_the_planted_landscape(full):
    # planted: EMG area falls towards 25 cm at 1.0 m/s, and is lowest at 19 cm at 1.5 m/s
    slow = [rho for *_, rho in full.sweeps[1.0].successive_correlations()]
    fast = {(a, b): rho for a, b, _, rho in full.sweeps[1.5].successive_correlations()}
    assert len(slow) == len(LEVERS) - 1 and all(rho < 0 for rho in slow)
    assert fast[(0.17, 0.19)] < 0 and all(rho > 0 for (a, _), rho in fast.items() if a >= 0.19)
    with open(full.tables["fig8_correlations"]) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * (len(LEVERS) - 1)
    assert float(rows[0]["pearson_rho"]) == pytest.approx(slow[0], abs=1e-4)


def test_esc_regimes_levers_and_rms(full):
    (run,) = full.esc_runs
    assert [r.speed for r in run.regimes] == [1.0, 1.5, 1.0]
    assert len(run.change_iterations) == 2
    for r in run.regimes:
        assert r.optimum_m == pytest.approx(OPTIMUM[r.speed])
        assert abs(r.distance_m) < 0.005 and r.within_tolerance
        assert r.objective_decreased and r.objective_first_min < 0.3  # excluded cycles out
    assert all(r.heads_toward for r in run.regimes[1:])
    # two slow regimes x TA and soleus; the planted TA falls more than the soleus
    assert len(run.rms) == 4 and set(run.envelopes) == {0, 2}
    for c in run.rms:
        assert c.percent < 0 and c.cycles_first >= 40
    ta = [c.percent for c in run.rms if c.muscle == "TA"]
    sol = [c.percent for c in run.rms if c.muscle == "soleus"]
    assert min(ta) < max(sol) and np.mean(ta) < np.mean(sol)


def test_esc_summary_counts_the_regimes_of_every_run(full):
    with open(full.tables["esc_summary"]) as f:
        rows = {row["speed_m_s"]: row for row in csv.DictReader(f)}
    assert set(rows) == {"1.0", "1.5", "all"}
    every = rows["all"]
    assert (every["regimes"], every["with_sweep_optimum"], every["within_1cm"]) == ("3", "3", "3")
    assert (every["speed_changes"], every["heads_toward_optimum"]) == ("2", "2")
    assert (every["objective_compared"], every["objective_decreased"]) == ("3", "3")
    assert rows["1.0"]["regimes"] == "2" and rows["1.5"]["speed_changes"] == "1"
    (run,) = full.esc_runs
    assert float(every["max_distance_m"]) == pytest.approx(max(abs(r.distance_m) for r in run.regimes), abs=1e-4)
    md = open(full.report_md).read()
    assert "| all | 3 | 3 of 3 |" in md
    # the one slow regime entered from another speed carries the mean RMS change
    after = [c.percent for c in run.rms if c.regime > 0 and c.muscle == "TA"]
    assert f"TA {np.mean(after):+.1f} % (1)" in md


def test_heading_reads_theta_on_the_travel(recordings, tmp_path):
    # θ may lie past a stop (esc.theta_margin); the lever's dither centre is θ clipped to the
    # travel, and the heading compares those. Planted: θ 2 cm above the lever, which ends the
    # first regime on the 25-cm stop.
    path = write_esc(tmp_path / "past.mcap", theta_offset_m=0.02)
    res = make_report([str(recordings["baseline"]), str(path)], str(tmp_path / "out"))
    (run,) = res.esc_runs
    assert max(run.iterations["theta"]) > 0.26
    changes = run.regimes[1:]
    assert all(0.17 <= r.heading_from_m <= 0.25 and 0.17 <= r.heading_after_m <= 0.25 for r in changes)
    assert changes[0].heading_from_m == pytest.approx(0.25)
    assert all(r.heads_toward for r in changes)


def test_baseline_only_says_so(recordings, tmp_path, capsys):
    assert report_main([str(recordings["baseline"])], str(tmp_path)) == 0
    printed = capsys.readouterr().out
    assert "report.md" in printed and "baseline part only" in printed
    md = (tmp_path / "report.md").read_text()
    assert "baseline part only" in md and "fig6" not in md
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "fig5_baseline_1p00ms.png", "fig5_baseline_1p50ms.png",
        "fig8_correlation_1p00ms.png", "fig8_correlation_1p50ms.png"]


def test_default_out_dir_is_next_to_the_first_recording(recordings):
    assert report_main([str(recordings["flat"])]) == 0
    assert (recordings["flat"].parent / "flat_report" / "report.md").is_file()


def test_missing_emg_skips_fig7_only(recordings, tmp_path):
    res = make_report([str(recordings["esc_no_emg"])], str(tmp_path))
    assert "fig6_esc_exo-sfs" in res.figures
    assert not any(n.startswith("fig7") for n in res.figures)
    md = (tmp_path / "report.md").read_text()
    assert "no /walker/emg topic" in md and "no recording has baseline" in md
    # no sweep given: the regime table has no optimum to compare with
    assert all(r.optimum_m is None for r in res.esc_runs[0].regimes)
    assert f"| all | {len(res.esc_runs[0].regimes)} | — (no baseline) | — | — |" in md


@pytest.mark.parametrize("bad", ["missing.mcap", "notmcap.txt", "empty"])
def test_bad_input_is_a_one_line_error(bad, tmp_path):
    if bad == "notmcap.txt":
        (tmp_path / bad).write_text("hello")
    paths = [] if bad == "empty" else [str(tmp_path / bad)]
    with pytest.raises(ReportError) as err:
        make_report(paths, str(tmp_path / "out"))
    assert isinstance(err.value, ValueError) and "\n" not in str(err.value)


def test_no_usable_data_is_an_error(tmp_path):
    path = tmp_path / "walk.mcap"
    with Recorder(path, run_metadata={"scenario": "walk"}, model_xml="<mujoco/>") as rec:
        rec.write_walker_state(0.0, 1.0, 0.0, 0.9, 0.0, 1.0, ["hip_r"], [0.0], [0.0])
    with pytest.raises(ReportError, match="no usable data"):
        make_report([str(path)], str(tmp_path / "out"))


def test_saturation_of_the_objective_muscles(tmp_path):
    """TA of the exo leg saturated for the first quarter of each 17-cm cycle and never with no
    spring; the other leg's TA (always saturated) and an excluded cycle do not count."""
    path = tmp_path / "saturated.mcap"
    plan = [("baseline", 0.17, False)] * 4 + [("baseline", 0.17, True)] + [("no_spring", 0.0, False)] * 3
    with Recorder(path, run_metadata={"scenario": "exo-baseline", "device": "ankle_exo"},
                  model_xml="<mujoco/>") as rec:
        for k, (condition, lever, excluded) in enumerate(plan):
            for j in range(100):  # 100 Hz over the cycle from k to k + 1 s
                saturated = condition == "baseline" and (j < 25 or excluded)
                ta_r = 1.0 if saturated else 0.1
                rec.write_muscles(k + j / 100, MUSCLES, [0.2, ta_r, 0.2, 1.0],
                                  [0.2, ta_r, 0.2, 1.0], [0.0] * 4)
            rec.write_message("/objective/ankle_exo", k + 1.0,
                              cycle(k + 1.0, 1.0, condition, 0, lever, 1.0, excluded=excluded))
    res = make_report([str(path)], str(tmp_path / "report"))
    got = {(x.speed, x.condition): (x.cycles, x.share) for x in res.saturation}
    assert got == {(1.0, "17 cm"): (4, {"soleus": 0.0, "tibialis_anterior": pytest.approx(0.25)}),
                   (1.0, "NS"): (3, {"soleus": 0.0, "tibialis_anterior": 0.0})}
    assert "objective_saturation" in res.tables
    text = Path(res.report_md).read_text()
    assert "| 1.00 | 17 cm | 4 | 0.0% | 25.0% |" in text
    # no run_end record, but not truncated either: nothing to warn about
    assert "| no run_end record |" in text and "stopped before the end" not in text


def test_a_run_that_fell_says_so(tmp_path):
    """The recordings table carries each run's run_end record; an early stop gets a warning."""
    path = tmp_path / "fell.mcap"
    with Recorder(path, run_metadata={"scenario": "exo-baseline", "device": "ankle_exo"},
                  model_xml="<mujoco/>") as rec:
        for k, lever in enumerate([0.17] * 3 + [0.21] * 3 + [0.25] * 3):
            rec.write_message("/objective/ankle_exo", k + 1.0,
                              cycle(k + 1.0, 1.0, "baseline", 0, lever, 1.0 + lever))
        rec.write_metadata("run_end", {"stop_reason": "fell", "sim_time_s": "9.500000",
                                       "message": "walker fell: trunk pitched 61°"})
    res = make_report([str(path)], str(tmp_path / "report"))
    text = Path(res.report_md).read_text()
    assert "| walker fell: trunk pitched 61° (9.5 s simulated) |" in text
    assert "Recording(s) 1 stopped before the end of their protocol" in text
