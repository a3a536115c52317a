"""``esc-testbed report``: the figures and tables of paper 000 from ankle-exo recordings.

``make_report(paths, out_dir)`` reads each recording (``read_recording``), splits its content by
the recording contract alone — baseline sweep cycles (``/objective/ankle_exo`` with condition
``baseline`` / ``no_spring``) and ESC runs (``/esc/ankle_exo`` or condition ``esc``) — and
writes into ``out_dir``:

- ``fig5_baseline_<speed>.png`` per speed: EMG area per lever length and no spring (Fig. 5);
- ``fig8_correlation_<speed>.png`` per speed: EMG area against lever length, Pearson's ρ over
  each two successive levers (Fig. 8);
- ``fig6_esc_<run>.png`` per ESC run: lever and objective per iteration, speed changes (Fig. 6);
- ``fig7_envelopes_<run>.png`` per ESC run: mean TA / soleus envelope over the exo leg's gait
  cycle, first vs last minute of each slowest-speed regime (Fig. 7);
- CSV tables: ``sweep_optimum``, ``table1_friedman``, ``table1_wilcoxon`` (every pair: n,
  statistic, raw and Bonferroni p), ``table1_bonferroni_<speed>`` (the paper's matrix),
  ``table2_variance``, ``fig8_correlations``, ``muscle_areas`` (median of each objective muscle's area per lever and
  speed), ``esc_regimes`` (per regime: mean lever over the last window, distance to
  the sweep optimum, objective first vs last window, heading after the change), ``esc_summary``
  (those criteria counted over every run's regimes, per speed and in all), ``rms_change``;
- ``report.md`` with every figure and number.

Statistics are those of :mod:`.report_stats` (``scipy.stats``). A figure whose topics are
missing is skipped and the report says so; no usable data at all raises :class:`ReportError`.
"""

from __future__ import annotations

import csv
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import report_plots as plots
from .reader import Recording, RecordingError, read_recording
from .report_stats import (ALPHA, HEADING_ITERATIONS, LEVER_TOLERANCE_M, MIN_REGIME_S,
                           REPORT_TOPICS, TOPIC_ESC, TOPIC_OBJECTIVE, Cycles, EscRun, Saturation,
                           SpeedSweep, baseline_sweeps, cycles_of, esc_run, is_esc,
                           objective_saturation)
from .summary import SATURATED_ACTIVATION

__all__ = ["ReportError", "ReportResult", "make_report", "report_main"]

#: Length of the "first minute" / "last minute" windows, s.
WINDOW_S = 60.0


class ReportError(ValueError):
    """Bad input to the report (unreadable recording, nothing usable); one line."""


@dataclass
class ReportResult:
    out_dir: str
    report_md: str
    figures: dict[str, str] = field(default_factory=dict)   # name -> PNG path
    tables: dict[str, str] = field(default_factory=dict)    # name -> CSV path
    sweeps: dict[float, SpeedSweep] = field(default_factory=dict)  # speed -> baseline sweep
    esc_runs: list[EscRun] = field(default_factory=list)
    saturation: list[Saturation] = field(default_factory=list)
    esc_summary: list[dict[str, Any]] = field(default_factory=list)  # see ``_esc_summary``
    skipped: list[str] = field(default_factory=list)        # what was not drawn, and why
    notes: list[str] = field(default_factory=list)

    @property
    def optimum_m(self) -> dict[float, float]:
        """Sweep optimum (lowest median EMG area) per speed, m."""
        return {s: sw.optimum_m for s, sw in self.sweeps.items()}


# --------------------------------------------------------------------------------------------
def make_report(recording_paths: list[str], out_dir: str, *,
                window_s: float = WINDOW_S) -> ReportResult:
    """Read the recordings, write figures, CSV tables and ``report.md`` into ``out_dir``."""
    paths = [os.fspath(p) for p in recording_paths]
    if not paths:
        raise ReportError("no recording given")
    if not (window_s > 0):
        raise ReportError(f"window must be > 0 s, got {window_s!r}")
    recs: list[tuple[str, Recording]] = []
    notes: list[str] = []
    for p in paths:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                rec = read_recording(p, topics=REPORT_TOPICS)
        except RecordingError as exc:
            raise ReportError(str(exc)) from None
        except ValueError as exc:
            raise ReportError(f"{p}: {exc}") from None
        for w in caught:
            notes.append(f"{p}: {str(w.message).splitlines()[0]}")
        recs.append((p, rec))
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None

    cycles = [cycles_of(rec) for _, rec in recs]
    base_sets = [c for c in cycles if c is not None]
    sweeps = baseline_sweeps(base_sets, notes)
    labels = _labels([p for p, _ in recs], [rec for _, rec in recs])
    runs = [esc_run(rec, c, labels[i], window_s, sweeps)
            for i, ((p, rec), c) in enumerate(zip(recs, cycles)) if is_esc(rec, c)]
    if not sweeps and not runs:
        raise ReportError(f"no usable data: none of {len(paths)} recording(s) has baseline or "
                          f"no-spring cycles on {TOPIC_OBJECTIVE} or an ESC run "
                          f"({TOPIC_ESC} or condition esc)")
    res = ReportResult(out_dir=str(out), report_md=str(out / "report.md"), sweeps=sweeps,
                       esc_runs=runs, notes=notes,
                       saturation=objective_saturation(
                           [(rec, c) for (_, rec), c in zip(recs, cycles)], SATURATED_ACTIVATION))
    res.esc_summary = _esc_summary(res)
    if not sweeps:
        res.skipped.append("Fig. 5, Table I, Table II and the sweep optimum: no recording has "
                           f"baseline / no-spring cycles on {TOPIC_OBJECTIVE}")
    if not runs:
        res.skipped.append("Fig. 6, Fig. 7, the RMS change and the ESC regime levers: no "
                           f"recording has an ESC run ({TOPIC_ESC} or condition esc); "
                           "baseline part only")
    _figures(res, out)
    _tables(res, out)
    _markdown(res, recs, cycles, window_s)
    return res


def report_main(paths: list[str], out_dir: str | None = None) -> int:
    """CLI entry: make the report, print where it went, return 0 (ReportError on bad input)."""
    if not paths:
        raise ReportError("no recording given")
    if out_dir is None:
        first = Path(paths[0])
        out_dir = str(first.with_name(first.stem + "_report"))
    res = make_report(list(paths), out_dir)
    print(f"report: {res.report_md}")
    for name, path in res.figures.items():
        print(f"figure {name}: {path}")
    for name, path in res.tables.items():
        print(f"table {name}: {path}")
    for s in res.skipped:
        print(f"skipped: {s}")
    return 0


# --------------------------------------------------------------------------------------------
def _labels(paths: list[str], recs: list[Recording]) -> list[str]:
    out, seen = [], set()
    for p, rec in zip(paths, recs):
        base = "".join(ch if ch.isalnum() or ch in "-_" else "_"
                       for ch in (rec.run.get("scenario") or Path(p).stem)) or "run"
        label, k = base, 2
        while label in seen:
            label, k = f"{base}_{k}", k + 1
        seen.add(label)
        out.append(label)
    return out


def _speed_tag(speed: float) -> str:
    return f"{speed:.2f}".replace(".", "p") + "ms"


def _figures(res: ReportResult, out: Path) -> None:
    for speed, sw in res.sweeps.items():
        name = f"fig5_baseline_{_speed_tag(speed)}"
        res.figures[name] = plots.fig5(sw, str(out / f"{name}.png"))
        name = f"fig8_correlation_{_speed_tag(speed)}"
        res.figures[name] = plots.fig8(sw, str(out / f"{name}.png"))
    for run in res.esc_runs:
        if run.iterations and len(run.iterations["iteration"]):
            name = f"fig6_esc_{run.label}"
            res.figures[name] = plots.fig6(run, str(out / f"{name}.png"))
        else:
            res.skipped.append(f"Fig. 6 of {run.label}: no ESC iterations ({TOPIC_ESC} missing "
                               "and no esc cycles)")
        if run.envelopes and run.muscles:
            name = f"fig7_envelopes_{run.label}"
            res.figures[name] = plots.fig7(run, str(out / f"{name}.png"))
        else:
            why = "; ".join(n for n in run.notes if "Fig. 7" in n) or "no slow regime"
            res.skipped.append(f"Fig. 7 and the RMS change of {run.label}: {why}")


def _f(v: float | None, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.{digits}g}"


def _m(v: float | None, digits: int = 4) -> str:
    return _f(v, digits) or "—"


def _write_csv(res: ReportResult, out: Path, name: str, header: list[str],
               rows: list[list]) -> None:
    path = out / f"{name}.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    res.tables[name] = str(path)


def _tables(res: ReportResult, out: Path) -> None:
    if res.sweeps:
        _write_csv(res, out, "sweep_optimum",
                   ["speed_m_s", "optimum_lever_m", "median_emg_area", "at_bound",
                    "levers_m", "no_spring_median"],
                   [[s, sw.optimum_m, _f(sw.medians[round(sw.optimum_m * 1000)], 6),
                     sw.optimum_at_bound, " ".join(f"{x:g}" for x in sw.levers_m),
                     _f(float(_median(sw.no_spring)), 6)] for s, sw in res.sweeps.items()])
        _write_csv(res, out, "table1_friedman",
                   ["speed_m_s", "levers", "blocks", "trials", "statistic", "p", "note"],
                   [[s, len(sw.levers_m), len(sw.blocks), len(sw.block_trials),
                     _f(sw.friedman_statistic, 6), _f(sw.friedman_p, 6), sw.friedman_note]
                    for s, sw in res.sweeps.items()])
        _write_csv(res, out, "table1_wilcoxon",
                   ["speed_m_s", "lever_a_m", "lever_b_m", "n", "statistic", "p",
                    "p_bonferroni", "significant"],
                   [[s, p.lever_a_m, p.lever_b_m, p.n, _f(p.statistic, 8), _f(p.p, 8),
                     _f(p.p_bonferroni, 8), p.significant]
                    for s, sw in res.sweeps.items() for p in sw.pairs])
        for s, sw in res.sweeps.items():
            if not sw.pairs:
                continue
            matrix = [[f"{a:g}"] + ["1" if a == b else _f(sw.pair(a, b).p_bonferroni, 8)
                                    for b in sw.levers_m] for a in sw.levers_m]
            _write_csv(res, out, f"table1_bonferroni_{_speed_tag(s)}",
                       ["lever_m"] + [f"{b:g}" for b in sw.levers_m], matrix)
        rows = []
        for s, sw in res.sweeps.items():
            for lv in sw.levers_m:
                v = sw.samples[round(lv * 1000)]
                rows.append([s, lv, len(v), _f(float(_median(v)), 6), _f(sw.variance(v), 6)])
            if len(sw.no_spring):
                rows.append([s, "no_spring", len(sw.no_spring),
                             _f(float(_median(sw.no_spring)), 6), _f(sw.variance(sw.no_spring), 6)])
        _write_csv(res, out, "table2_variance",
                   ["speed_m_s", "lever_m", "n", "median", "variance"], rows)
        _write_csv(res, out, "fig8_correlations",
                   ["speed_m_s", "lever_a_m", "lever_b_m", "cycles", "pearson_rho"],
                   [[s, a, b, n, _f(rho, 4)] for s, sw in res.sweeps.items()
                    for a, b, n, rho in sw.successive_correlations()])
        _write_csv(res, out, "muscle_areas",
                   ["speed_m_s", "muscle", "lever_m", "n", "median"],
                   [[s, g, "no_spring" if mm is None else mm / 1000.0, len(v),
                     _f(float(_median(v)), 6)]
                    for s, sw in res.sweeps.items() for g, by in sw.muscle_areas.items()
                    for mm, v in sorted(by.items(), key=lambda kv: (kv[0] is None, kv[0] or 0))])
    if res.saturation:
        _write_csv(res, out, "objective_saturation",
                   ["speed_m_s", "condition", "cycles"] + [f"{g}_saturated_share"
                                                           for g in res.saturation[0].share],
                   [[x.speed, x.condition, x.cycles] + [_f(v, 4) for v in x.share.values()]
                    for x in res.saturation])
    if res.esc_runs:
        _write_csv(res, out, "esc_regimes",
                   ["run", "regime", "speed_m_s", "t0_s", "t1_s", "lever_last_minute_m",
                    "sweep_optimum_m", "optimum_at_bound", "distance_m", "within_1cm",
                    "objective_first_minute", "objective_last_minute", "objective_decreased",
                    "lever_at_change_m", f"lever_after_{HEADING_ITERATIONS}_iterations_m",
                    "heads_toward_optimum"],
                   [[run.label, r.index + 1, r.speed, _f(r.t0, 6), _f(r.t1, 6),
                     _f(r.lever_last_min_m, 6), _f(r.optimum_m, 6), r.optimum_at_bound
                     if r.optimum_m is not None else "", _f(r.distance_m, 4),
                     _opt(r.within_tolerance), _f(r.objective_first_min, 6),
                     _f(r.objective_last_min, 6), _opt(r.objective_decreased),
                     _f(r.heading_from_m, 6), _f(r.heading_after_m, 6), _opt(r.heads_toward)]
                    for run in res.esc_runs for r in run.regimes])
        _write_csv(res, out, "esc_summary",
                   ["speed_m_s", "regimes", "with_sweep_optimum", "within_1cm",
                    "median_distance_m", "max_distance_m", "speed_changes", "heads_toward_optimum",
                    "objective_compared", "objective_decreased"],
                   [[row["speed"], row["regimes"], row["with_optimum"], row["within"],
                     _f(row["median_m"], 4), _f(row["max_m"], 4), row["changes"], row["heads"],
                     row["compared"], row["decreased"]] for row in res.esc_summary])
        rms = [[run.label, c.regime + 1, c.speed, run.muscles.get(c.muscle, c.muscle),
                _f(c.first, 6), _f(c.last, 6), _f(c.percent, 4), c.cycles_first, c.cycles_last]
               for run in res.esc_runs for c in run.rms]
        if rms:
            _write_csv(res, out, "rms_change",
                       ["run", "regime", "speed_m_s", "muscle", "rms_first_minute",
                        "rms_last_minute", "percent_change", "cycles_first", "cycles_last"], rms)


def _esc_summary(res: ReportResult) -> list[dict[str, Any]]:
    """Issue 4's ESC criteria counted over the regimes of every ESC run: one row per speed, then
    one for all speeds (``speed`` "all")."""
    regimes = [r for run in res.esc_runs for r in run.regimes]
    rows = []
    for speed in sorted({r.speed for r in regimes}) + ["all"]:
        sel = [r for r in regimes if speed == "all" or r.speed == speed]
        compared_to_optimum = [r for r in sel if r.within_tolerance is not None]
        distances = [abs(r.distance_m) for r in compared_to_optimum]
        heads = [r.heads_toward for r in sel if r.index and r.heads_toward is not None]
        decreased = [r.objective_decreased for r in sel if r.objective_decreased is not None]
        rows.append(dict(speed=speed, regimes=len(sel), with_optimum=len(distances),
                         within=sum(r.within_tolerance for r in compared_to_optimum),
                         median_m=float(np.median(distances)) if distances else None,
                         max_m=max(distances, default=None), changes=len(heads), heads=sum(heads),
                         compared=len(decreased), decreased=sum(decreased)))
    return rows


def _rms_after_change(res: ReportResult) -> dict[str, list[float]]:
    """RMS change (%) per objective muscle over the Fig. 7 regimes entered from another speed."""
    out: dict[str, list[float]] = {}
    for run in res.esc_runs:
        for c in run.rms:
            if c.regime > 0 and np.isfinite(c.percent):
                out.setdefault(c.muscle, []).append(c.percent)
    return out


def _opt(v: bool | None) -> str:
    return "" if v is None else str(v)


def _median(v) -> float:
    return float(np.median(v)) if len(v) else math.nan


# --------------------------------------------------------------------------------------------
def _markdown(res: ReportResult, recs: list[tuple[str, Recording]], cycles: list[Cycles | None],
              window_s: float) -> None:
    L: list[str] = ["# Ankle exoskeleton report (paper 000)", ""]
    L += ["Computed from the recordings alone with `scipy.stats`; figures are PNG files next to "
          "this report, tables are CSV files (named under each table).", "", "## Recordings", "",
          "| # | path | scenario | seed | device | objective cycles | ESC iterations | role | "
          "how the run ended |",
          "|---|---|---|---|---|---|---|---|---|"]
    for i, ((p, rec), c) in enumerate(zip(recs, cycles)):
        n_esc = len(rec.topics[TOPIC_ESC]) if TOPIC_ESC in rec.topics else 0
        roles = []
        if c is not None and any(x in ("baseline", "no_spring") for x in set(c.condition)):
            roles.append("baseline sweep")
        if is_esc(rec, c):
            roles.append("ESC run")
        L.append(f"| {i + 1} | `{p}` | {rec.run.get('scenario', '')} | {rec.run.get('seed', '')}"
                 f" | {rec.run.get('device', '')} | {0 if c is None else len(c)} | {n_esc} | "
                 f"{', '.join(roles) or 'nothing usable'} | {_ending(rec)} |")
    L.append("")
    early = [i + 1 for i, (_, rec) in enumerate(recs) if _stopped_early(rec)]
    if early:
        L += [f"Recording(s) {', '.join(map(str, early))} stopped before the end of their "
              "protocol: their numbers cover only what was walked (a sweep's trials that miss "
              "a lever are left out of the tests, see Table I).", ""]
    if res.notes:
        L += ["Reading notes:", ""] + [f"- {n}" for n in res.notes] + [""]
    if res.skipped:
        L += ["## Skipped", ""] + [f"- {s}" for s in res.skipped] + [""]
    if res.sweeps:
        _md_baseline(res, L)
    if res.esc_runs:
        _md_esc(res, L, window_s)
    if res.saturation:
        _md_saturation(res, L)
    L += ["## Files", ""]
    L += [f"- figure `{Path(p).name}`" for p in res.figures.values()]
    L += [f"- table `{Path(p).name}`" for p in res.tables.values()]
    L.append("")
    Path(res.report_md).write_text("\n".join(L))


def _stopped_early(rec: Recording) -> bool:
    """The run ended before its protocol did (fell, diverged, interrupted) or was cut off."""
    end = rec.metadata.get("run_end")
    return end.get("stop_reason") != "completed" if end else rec.truncated


def _ending(rec: Recording) -> str:
    """The ``run_end`` record: why the run stopped and after how much simulated time."""
    end = rec.metadata.get("run_end")
    if not end:
        return "no run_end record" + (" (file truncated)" if rec.truncated else "")
    message = end.get("message") or end.get("stop_reason", "?")
    try:
        return f"{message} ({float(end['sim_time_s']):.1f} s simulated)"
    except (KeyError, ValueError):
        return message


def _md_saturation(res: ReportResult, L: list[str]) -> None:
    groups = list(res.saturation[0].share)
    L += ["## Saturation of the objective muscles", "",
          f"Share of the `/walker/muscles` samples within the kept cycles at which each muscle "
          f"of the objective (the cycles' leg) has activation ≥ {SATURATED_ACTIVATION:g}. A "
          "saturated muscle gives less torque than the walker's controller asks for, the joint's "
          "reserve actuator gives the rest, and the EMG area cannot see that part of the cost: "
          "where these shares are high, a flat EMG landscape may be the ceiling of the muscle, "
          "not the device. Table `objective_saturation.csv`.", "",
          "| speed (m/s) | condition | cycles | " + " | ".join(groups) + " |",
          "|---|---|---|" + "---|" * len(groups)]
    for x in res.saturation:
        L.append(f"| {x.speed:.2f} | {x.condition} | {x.cycles} | "
                 + " | ".join(f"{v:.1%}" for v in x.share.values()) + " |")
    L.append("")


def _md_baseline(res: ReportResult, L: list[str]) -> None:
    sweeps = res.sweeps
    L += ["## Baseline sweep (paper §III-B, §IV-A)", "",
          f"Gait cycles of `{TOPIC_OBJECTIVE}` with condition `baseline` (fixed lever) or "
          "`no_spring` (NS), grouped by commanded speed (rounded to 0.01 m/s) and lever length "
          "(rounded to 1 mm); cycles flagged `excluded` (slider moving) are dropped.", ""]
    L += ["### Sweep optimum", "", "Lever length with the lowest median EMG area per speed "
          "(table `sweep_optimum.csv`).", "",
          "| speed (m/s) | optimum L (cm) | median EMG area | at a bound of the sweep | "
          "NS median |", "|---|---|---|---|---|"]
    for s, sw in sweeps.items():
        L.append(f"| {s:.2f} | {sw.optimum_m * 100:g} | "
                 f"{_f(sw.medians[round(sw.optimum_m * 1000)])} | "
                 f"{'yes' if sw.optimum_at_bound else 'no'} | {_f(_median(sw.no_spring))} |")
    if len(sweeps) >= 2:
        opts = [sw.optimum_m for sw in sweeps.values()]
        spread = max(opts) - min(opts)
        L += ["", f"Optima differ across speeds by {spread * 100:.1f} cm "
              f"(issue 4 asks for at least 2 cm: {'met' if spread >= 0.02 - 1e-9 else 'not met'})."]
    L.append("")
    for s, sw in sweeps.items():
        name = f"fig5_baseline_{_speed_tag(s)}"
        if name in res.figures:
            L += [f"### Fig. 5 at {s:.2f} m/s", "",
                  f"![Fig. 5, {s:.2f} m/s]({Path(res.figures[name]).name})", "",
                  f"`{Path(res.figures[name]).name}`: EMG area per gait cycle per lever length "
                  f"and no spring (NS); box = quartiles, red line = median, shaded = optimum.", ""]
    L += ["### Table I: Friedman and pairwise Wilcoxon signed-rank (Bonferroni)", "",
          "Pairing: the tests need the same cycles at every lever, so block *j* of a trial is "
          "the *j*-th kept cycle (time order) at each lever of that trial (trial = the "
          "recording and its `trial` field). Each trial gives as many blocks as its smallest "
          "per-lever count; the surplus cycles (and trials missing a lever) are left out of "
          "the tests but kept in the medians, variances and box plots. NS is not in the tests. "
          "Friedman: `scipy.stats.friedmanchisquare` over the lever columns; pairs: "
          "`scipy.stats.wilcoxon` (two-sided, defaults) on the same blocks; Bonferroni p = "
          f"min(1, p × number of pairs); * = Bonferroni p < {ALPHA:g} (raw p < {ALPHA:g} / "
          "pairs). Tables `table1_friedman.csv`, `table1_wilcoxon.csv`.", "",
          "| speed (m/s) | levers | blocks (trials) | left out of the tests | χ² | p |",
          "|---|---|---|---|---|---|"]
    for s, sw in sweeps.items():
        left = f"{sw.truncated_cycles} cycles"
        if sw.dropped_trials:
            left += f", {len(sw.dropped_trials)} trial(s) missing a lever"
        p = _f(sw.friedman_p) if not sw.friedman_note else sw.friedman_note
        L.append(f"| {s:.2f} | {len(sw.levers_m)} | {len(sw.blocks)} ({len(sw.block_trials)}) | "
                 f"{left} | {_f(sw.friedman_statistic)} | {p} |")
    L.append("")
    for s, sw in sweeps.items():
        if not sw.pairs:
            continue
        L += [f"Bonferroni-corrected p at {s:.2f} m/s ({len(sw.pairs)} pairs, {len(sw.blocks)} "
              "blocks; raw p in the CSV):", "",
              *_md_header("L (cm)", [f"{x * 100:g}" for x in sw.levers_m])]
        for a in sw.levers_m:
            cells = []
            for b in sw.levers_m:
                if a == b:
                    cells.append("—")
                    continue
                pt = sw.pair(a, b)
                cells.append(f"{_f(pt.p_bonferroni)}{'*' if pt.significant else ''}")
            L.append(f"| {a * 100:g} | " + " | ".join(cells) + " |")
        L.append("")
    L += ["### Table II: variance of the EMG area per lever length", "",
          "Sample variance (ddof = 1) of all kept cycles; table `table2_variance.csv`.", ""]
    for s, sw in sweeps.items():
        vals = [sw.variance(sw.samples[round(x * 1000)]) for x in sw.levers_m]
        ns = [len(sw.samples[round(x * 1000)]) for x in sw.levers_m]
        if len(sw.no_spring):
            vals.append(sw.variance(sw.no_spring))
            ns.append(len(sw.no_spring))
        L += [f"{s:.2f} m/s:", "", *_md_header("L (cm)", _sweep_columns(sw)),
              "| variance | " + " | ".join(_f(v) for v in vals) + " |",
              "| cycles | " + " | ".join(str(n) for n in ns) + " |", ""]
    L += ["### Fig. 8: correlation between successive lever lengths", "",
          "Pearson's ρ between lever length and EMG area over the kept cycles of each two "
          "successive levers (paper 000 §V-A): ρ < 0 where the stiffer lever costs less, a sign "
          "that alternates along the sweep points at several local optima. Table "
          "`fig8_correlations.csv`.", ""]
    for s, sw in sweeps.items():
        pairs = sw.successive_correlations()
        L += [f"{s:.2f} m/s:", "", *_md_header("L (cm)", [f"{a * 100:g}–{b * 100:g}"
                                                           for a, b, _, _ in pairs]),
              "| ρ | " + " | ".join(_f(rho, 3) for *_, rho in pairs) + " |", ""]
        name = f"fig8_correlation_{_speed_tag(s)}"
        if name in res.figures:
            L += [f"![Fig. 8 at {s:.2f} m/s]({Path(res.figures[name]).name})", ""]
    if any(sw.muscle_areas for sw in sweeps.values()):
        L += ["### EMG area per muscle", "",
              "Median of each objective muscle's own EMG area per kept cycle (the objective is "
              "their sum): which muscle the lever helps and which it costs. Table "
              "`muscle_areas.csv`.", ""]
    for s, sw in sweeps.items():
        if not sw.muscle_areas:
            continue
        keys = [round(x * 1000) for x in sw.levers_m] + ([None] if len(sw.no_spring) else [])
        L += [f"{s:.2f} m/s:", "", *_md_header("muscle \\ L (cm)", _sweep_columns(sw))]
        for g, by in sw.muscle_areas.items():
            L.append(f"| {g} | " + " | ".join(
                _f(float(_median(by[k]))) if k in by else "—" for k in keys) + " |")
        L.append("")


def _sweep_columns(sw: SpeedSweep) -> list[str]:
    """Column labels of a per-lever table: each lever in cm, then "NS" if there is no-spring data."""
    return [f"{x * 100:g}" for x in sw.levers_m] + (["NS"] if len(sw.no_spring) else [])


def _md_header(corner: str, columns: list[str]) -> list[str]:
    """The header and separator lines of a markdown table with ``corner`` above the row labels."""
    return ["| " + " | ".join([corner, *columns]) + " |", "|---" * (len(columns) + 1) + "|"]


def _md_esc(res: ReportResult, L: list[str], window_s: float) -> None:
    L += ["## ESC runs (paper §III-C, §IV-B)", "",
          f"Regimes: runs of one commanded speed (rounded to 0.01 m/s) of at least "
          f"{MIN_REGIME_S:g} s. Windows: first and last {window_s:g} s of each regime. Mean "
          "lever over the last window, its distance to the sweep optimum of that speed (when "
          f"a baseline recording was given; issue 4 asks for ≤ {LEVER_TOLERANCE_M * 100:g} cm), "
          "the mean EMG area per gait cycle (condition esc, excluded cycles dropped) in the first "
          "and last window, and "
          f"the ESC's θ (clipped to the lever's travel) at the change into the regime and "
          f"{HEADING_ITERATIONS} iterations later (heads toward = moved in the direction of the "
          "new optimum). Table `esc_regimes.csv`.",
          ""]
    L += [f"Over all {len(res.esc_runs)} ESC run(s) (table `esc_summary.csv`; distance = |mean L "
          "last window − sweep optimum|):", "",
          "| speed (m/s) | regimes | within 1 cm | median / max distance (cm) | heads toward "
          "after a change | objective lower in the last window |", "|---|---|---|---|---|---|"]
    for row in res.esc_summary:
        speed = "all" if row["speed"] == "all" else f"{row['speed']:g}"
        distance = ("—" if row["median_m"] is None
                    else f"{row['median_m'] * 100:.2f} / {row['max_m'] * 100:.2f}")
        within = f"{row['within']} of {row['with_optimum']}" if row["with_optimum"] else "— (no baseline)"
        heads = f"{row['heads']} of {row['changes']}" if row["changes"] else "—"
        L.append(f"| {speed} | {row['regimes']} | {within} | {distance} | {heads} | "
                 f"{row['decreased']} of {row['compared']} |")
    rms = _rms_after_change(res)
    if rms:
        L += ["", "RMS change from the first to the last window, mean over the regimes at the "
              "lowest speed entered from another speed: "
              + ", ".join(f"{muscle} {np.mean(v):+.1f} % ({len(v)})" for muscle, v in rms.items())
              + " (paper 000 Fig. 7: TA −26.48 %, soleus −7.42 %)."]
    L.append("")
    for run in res.esc_runs:
        L += [f"### {run.label}", "",
              f"Recording `{run.path}` (scenario {run.scenario or '?'}); exo leg {run.leg}; "
              f"speeds from {run.speed_source or '—'}; iterations from "
              f"{run.iteration_source or '—'}; "
              f"lever from {run.regimes[0].lever_source if run.regimes else '—'}.", ""]
        L += ["| regime | speed (m/s) | from–to (s) | mean L last window (cm) | sweep optimum "
              "(cm) | distance (cm) | within 1 cm | EMG area first → last window | "
              "heads toward |", "|---|---|---|---|---|---|---|---|---|"]
        for r in run.regimes:
            opt = "—" if r.optimum_m is None else (f"{r.optimum_m * 100:g}"
                                                    + (" (bound)" if r.optimum_at_bound else ""))
            lower = _yn(r.objective_decreased, "lower", "not lower")
            L.append(f"| {r.index + 1} | {r.speed:g} | {r.t0:.0f}–{r.t1:.0f} | "
                     f"{_m(r.lever_last_min_m * 100)} | {opt} | {_m(r.distance_m * 100, 3)} | "
                     f"{_yn(r.within_tolerance)} | {_m(r.objective_first_min)} → "
                     f"{_m(r.objective_last_min)} ({lower}) | "
                     f"{_yn(r.heads_toward) if r.index else 'first regime'} |")
        L.append("")
        name = f"fig6_esc_{run.label}"
        if name in res.figures:
            marks = ", ".join(f"{c + 0.5:g}" for c in run.change_iterations) or "none"
            L += [f"![Fig. 6 {run.label}]({Path(res.figures[name]).name})", "",
                  f"`{Path(res.figures[name]).name}` (Fig. 6): blue = EMG area per ESC "
                  "iteration, red = lever length (applied), lines = LOWESS fits, dashed = "
                  f"speed changes (at iterations {marks}).",
                  ""]
        name = f"fig7_envelopes_{run.label}"
        if name in res.figures:
            L += [f"![Fig. 7 {run.label}]({Path(res.figures[name]).name})", "",
                  f"`{Path(res.figures[name]).name}` (Fig. 7): mean ± SD envelope over the "
                  f"{run.leg} leg's gait cycle (heel strike to heel strike, resampled on "
                  "0–100 %), blue = first window, red = last window of each regime at the "
                  "lowest speed.", ""]
        if run.rms:
            L += ["RMS change (mean over gait cycles of each cycle's envelope RMS on the "
                  "0–100 % grid; % = (last − first) / first; table `rms_change.csv`):", "",
                  "| regime | muscle | RMS first | RMS last | change (%) | cycles |",
                  "|---|---|---|---|---|---|"]
            for c in run.rms:
                L.append(f"| {c.regime + 1} ({c.speed:g} m/s) | {run.muscles.get(c.muscle)} | "
                         f"{_f(c.first)} | {_f(c.last)} | {_f(c.percent, 3)} | "
                         f"{c.cycles_first} / {c.cycles_last} |")
            L.append("")
        if run.notes:
            L += [f"- {n}" for n in run.notes] + [""]


def _yn(v: bool | None, yes: str = "yes", no: str = "no") -> str:
    return "—" if v is None else (yes if v else no)
