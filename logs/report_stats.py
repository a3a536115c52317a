"""Numbers of the paper-000 report (``esc-testbed report``), from recordings only.

Baseline sweep (paper §III-B, §IV-A): gait cycles of ``/objective/<device>`` with condition
``baseline`` or ``no_spring``, excluded cycles dropped, grouped by speed (commanded speed
rounded to 0.01 m/s) and lever length (rounded to 1 mm). Friedman across the lever lengths and
pairwise Wilcoxon signed-rank tests need paired samples: block ``j`` of a trial is the ``j``-th
kept cycle (in time order) at every lever of that trial; each trial contributes the smallest
count over the levers, the surplus cycles are left out of the tests (not out of the medians,
variances and box plots). Trials are keyed by (recording, ``trial``).

ESC runs (paper §III-C, §IV-B): regimes are maximal runs of one commanded speed (rounded to
0.01 m/s) lasting at least :data:`MIN_REGIME_S`; shorter runs are transitions. Windows are the
first and last ``window_s`` (60 s) of each regime.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from ..scenarios.config import LEVER_MAX_M, LEVER_MIN_M
from .reader import Recording
from .recorder import TOPIC_ANKLE_EXO as TOPIC_DEVICE
from .recorder import TOPIC_ANKLE_EXO_ESC as TOPIC_ESC
from .recorder import TOPIC_ANKLE_EXO_OBJECTIVE as TOPIC_OBJECTIVE
from .recorder import TOPIC_EMG, TOPIC_GAIT, TOPIC_MUSCLES, TOPIC_WALKER

#: What the report reads; the other topics (transforms, scene, torques, contacts) are not decoded.
REPORT_TOPICS = (TOPIC_OBJECTIVE, TOPIC_ESC, TOPIC_DEVICE, TOPIC_EMG, TOPIC_GAIT, TOPIC_WALKER,
                 TOPIC_MUSCLES)

BASELINE_CONDITIONS = ("baseline", "no_spring")
#: A run of one commanded speed shorter than this is a transition, not a regime, s.
MIN_REGIME_S = 10.0
#: Acceptance of issue 4: mean lever over the last minute within this of the sweep optimum, m.
LEVER_TOLERANCE_M = 0.01
#: Iterations after a speed change in which the lever must head toward the new optimum.
HEADING_ITERATIONS = 10
#: Points of the 0-100 % gait-cycle grid of Fig. 7.
PHASE_POINTS = 101
#: Significance level before the Bonferroni correction.
ALPHA = 0.05
LEG_SUFFIX = {"right": "_r", "left": "_l"}


def speed_key(v: float) -> float:
    return round(float(v) + 0.0, 2)


def lever_mm(v: float) -> int:
    return int(round(float(v) * 1000.0))


# --------------------------------------------------------------------------------------------
# gait cycles of the objective topic
@dataclass
class Cycles:
    """The per-gait-cycle objective messages of one recording, as arrays."""

    time: np.ndarray
    speed: np.ndarray          # rounded commanded speed
    condition: np.ndarray      # str
    trial: np.ndarray          # int
    lever_mm: np.ndarray       # int
    lever_m: np.ndarray
    excluded: np.ndarray       # bool
    esc_iteration: np.ndarray
    emg_area: np.ndarray
    leg: np.ndarray            # str
    duration_s: np.ndarray
    areas: np.ndarray          # (n, k) per-muscle EMG areas, the objective's terms
    area_groups: tuple[str, ...]  # their muscle groups, e.g. ("soleus", "tibialis_anterior")

    def __len__(self) -> int:
        return len(self.time)


def cycles_of(rec: Recording) -> Cycles | None:
    topic = rec.topics.get(TOPIC_OBJECTIVE)
    if topic is None or len(topic) == 0:
        return None
    n = len(topic)

    def num(name: str, dtype: Any = float) -> np.ndarray:
        if name in topic.fields:
            return np.asarray(topic.fields[name]).astype(dtype)
        return np.zeros(n, dtype=dtype)

    def text(name: str) -> np.ndarray:
        if name in topic.strings:
            return np.asarray(topic.strings[name], dtype=str)
        return np.full(n, "", dtype=object).astype(str)

    lever = num("lever_length_m")
    names = topic.names.get("names", [])
    areas = (np.asarray(topic.fields["areas"], float).reshape(n, len(names))
             if "areas" in topic.fields and names else np.zeros((n, 0)))
    return Cycles(time=num("time"), speed=np.round(num("commanded_speed") + 0.0, 2),
                  condition=text("condition"), trial=num("trial", np.int64),
                  lever_mm=np.rint(lever * 1000.0).astype(np.int64), lever_m=lever,
                  excluded=num("excluded", bool), esc_iteration=num("esc_iteration", np.int64),
                  emg_area=num("emg_area"), leg=text("leg"), duration_s=num("duration_s"),
                  areas=areas, area_groups=tuple(muscle_group(x) for x in names))


def muscle_group(name: str) -> str:
    """The muscle group of an actuator name, whichever leg: ``soleus_r`` -> ``soleus``."""
    return name[:-2] if name.endswith(("_r", "_l")) else name


# --------------------------------------------------------------------------------------------
# saturation of the objective muscles
#: The objective's muscles of the exo leg (paper 000 §III-A), as group names.
OBJECTIVE_GROUPS = ("soleus", "tibialis_anterior")


@dataclass
class Saturation:
    """Share of the ``/walker/muscles`` samples within the kept cycles of one speed and one
    condition (a lever length, NS or ESC) at which each objective muscle is saturated."""

    speed: float
    condition: str             # "17 cm", ..., "NS" or "ESC"
    cycles: int
    share: dict[str, float]    # group -> share of samples with activation >= the threshold


def objective_saturation(recordings: list[tuple[Recording, Cycles | None]],
                         threshold: float) -> list[Saturation]:
    """Per speed and condition, how often soleus and TA of the cycles' leg were saturated.

    A saturated muscle gives less torque than the walker's controller asks for; the joint's
    reserve actuator gives the rest, and the EMG area cannot see that part of the cost."""
    counts: dict[tuple[float, str], list] = {}
    for rec, cycles in recordings:
        muscles = rec.topics.get(TOPIC_MUSCLES)
        if cycles is None or muscles is None or len(muscles) == 0:
            continue
        t = np.asarray(muscles["time"], float)
        activation = np.asarray(muscles["activation"])
        names = list(muscles["names"])
        columns: dict[str, list[int] | None] = {}   # leg -> the objective muscles' columns
        for leg in set(cycles.leg):
            found = [_find_muscle(names, g, LEG_SUFFIX.get(leg, "_r")) for g in OBJECTIVE_GROUPS]
            columns[leg] = None if None in found else [names.index(n) for n in found]
        for i in np.flatnonzero(~cycles.excluded):
            condition = cycles.condition[i]
            if condition == "no_spring":
                label = "NS"
            elif condition == "esc":
                label = "ESC"
            elif condition == "baseline":
                label = f"{cycles.lever_mm[i] / 10:g} cm"
            else:
                continue
            cols = columns[cycles.leg[i]]
            if cols is None:
                continue
            a, b = np.searchsorted(t, [cycles.time[i] - cycles.duration_s[i], cycles.time[i]])
            if b <= a:
                continue
            window = activation[a:b, cols] >= threshold
            slot = counts.setdefault((float(cycles.speed[i]), label),
                                     [0, 0, np.zeros(len(OBJECTIVE_GROUPS))])
            slot[0] += 1
            slot[1] += b - a
            slot[2] += window.sum(axis=0)

    def order(key: tuple[float, str]) -> tuple:
        speed, label = key
        return (speed, label in ("NS", "ESC"), float(label.split()[0]) if "cm" in label else 0.0,
                label)

    return [Saturation(speed, label, n, {g: float(k / samples)
                                         for g, k in zip(OBJECTIVE_GROUPS, hits)})
            for (speed, label), (n, samples, hits) in sorted(counts.items(),
                                                             key=lambda kv: order(kv[0]))]


# --------------------------------------------------------------------------------------------
# baseline sweep
@dataclass
class PairTest:
    lever_a_m: float
    lever_b_m: float
    n: int
    statistic: float
    p: float
    p_bonferroni: float

    @property
    def significant(self) -> bool:
        return bool(np.isfinite(self.p_bonferroni) and self.p_bonferroni < ALPHA)


@dataclass
class SpeedSweep:
    """The baseline sweep at one speed."""

    speed: float
    levers_m: list[float]
    samples: dict[int, np.ndarray]            # lever mm -> kept EMG areas (time order)
    no_spring: np.ndarray                     # kept NS EMG areas
    blocks: np.ndarray                        # (n_blocks, n_levers) paired samples
    block_trials: list[tuple[int, int, int]]  # (recording, trial, blocks) per used trial
    dropped_trials: list[tuple[int, int, str]] = field(default_factory=list)
    truncated_cycles: int = 0
    excluded_cycles: int = 0
    # muscle group -> lever mm (None: no spring) -> that muscle's kept EMG areas
    muscle_areas: dict[str, dict[int | None, np.ndarray]] = field(default_factory=dict)
    friedman_statistic: float = math.nan
    friedman_p: float = math.nan
    friedman_note: str = ""
    pairs: list[PairTest] = field(default_factory=list)

    @property
    def medians(self) -> dict[int, float]:
        return {mm: float(np.median(v)) for mm, v in self.samples.items() if len(v)}

    @property
    def optimum_m(self) -> float:
        med = self.medians
        return min(med, key=lambda mm: (med[mm], mm)) / 1000.0

    @property
    def optimum_at_bound(self) -> bool:
        mm = lever_mm(self.optimum_m)
        return mm in (min(self.samples), max(self.samples))

    def variance(self, values: np.ndarray) -> float:
        return float(np.var(values, ddof=1)) if len(values) > 1 else math.nan

    def pooled(self, a_m: float, b_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The kept cycles at levers ``a_m`` and ``b_m`` together: (lever of each, m; EMG area)."""
        va, vb = self.samples[lever_mm(a_m)], self.samples[lever_mm(b_m)]
        return (np.concatenate([np.full(len(va), a_m), np.full(len(vb), b_m)]),
                np.concatenate([va, vb]))

    def successive_correlations(self) -> list[tuple[float, float, int, float]]:
        """Paper 000 §V-A, Fig. 8: Pearson's ρ between lever length and EMG area over the kept
        cycles of each two successive levers, as ``(lever_a_m, lever_b_m, cycles, rho)``; ρ < 0
        where the longer (stiffer) lever costs less."""
        out = []
        for a, b in zip(self.levers_m, self.levers_m[1:]):
            lever, area = self.pooled(a, b)
            enough = min(len(self.samples[lever_mm(a)]), len(self.samples[lever_mm(b)])) >= 2
            rho = (float(stats.pearsonr(lever, area).statistic)
                   if enough and np.ptp(area) > 0 else math.nan)
            out.append((a, b, len(area), rho))
        return out

    def pair(self, a_m: float, b_m: float) -> PairTest:
        a, b = lever_mm(a_m), lever_mm(b_m)
        for p in self.pairs:
            if {lever_mm(p.lever_a_m), lever_mm(p.lever_b_m)} == {a, b}:
                return p
        raise KeyError(f"no pair {a_m} / {b_m} at {self.speed} m/s")


def baseline_sweeps(cycle_sets: list[Cycles],
                    notes: list[str] | None = None) -> dict[float, SpeedSweep]:
    """One :class:`SpeedSweep` per speed over all recordings' baseline / no-spring cycles."""
    notes = [] if notes is None else notes
    rows: dict[float, dict[str, Any]] = {}
    for rec_i, c in enumerate(cycle_sets):
        is_base = np.isin(c.condition, BASELINE_CONDITIONS)
        excluded: dict[float, int] = {}
        for i in np.flatnonzero(is_base):
            if c.excluded[i]:  # counted below, at speeds that have kept cycles
                excluded[float(c.speed[i])] = excluded.get(float(c.speed[i]), 0) + 1
                continue
            slot = rows.setdefault(float(c.speed[i]),
                                   {"base": [], "ns": [], "excluded": 0, "muscles": {}})
            entry = (rec_i, int(c.trial[i]), float(c.time[i]), int(c.lever_mm[i]),
                     float(c.emg_area[i]))
            no_spring = c.condition[i] == "no_spring"
            slot["ns" if no_spring else "base"].append(entry)
            for group, area in zip(c.area_groups, c.areas[i]):
                slot["muscles"].setdefault(group, {}).setdefault(
                    None if no_spring else int(c.lever_mm[i]), []).append(float(area))
        for speed, n in excluded.items():
            if speed in rows:
                rows[speed]["excluded"] += n
    sweeps = {}
    for speed in sorted(rows):
        slot = rows[speed]
        base = sorted(slot["base"], key=lambda e: (e[0], e[2]))
        if not base:
            notes.append(f"{speed:.2f} m/s: {len(slot['ns'])} no-spring cycles but no fixed-lever "
                         "baseline cycles; not in the sweep")
            continue
        levers = sorted({e[3] for e in base})
        samples = {mm: np.array([e[4] for e in base if e[3] == mm]) for mm in levers}
        ns = np.array([e[4] for e in sorted(slot["ns"], key=lambda e: (e[0], e[2]))])
        sweep = SpeedSweep(speed=speed, levers_m=[mm / 1000.0 for mm in levers], samples=samples,
                           no_spring=ns, blocks=np.zeros((0, len(levers))), block_trials=[],
                           excluded_cycles=slot["excluded"],
                           muscle_areas={g: {k: np.array(v) for k, v in by.items()}
                                         for g, by in slot["muscles"].items()})
        _pair_blocks(sweep, base, levers)
        _tests(sweep)
        sweeps[speed] = sweep
    return sweeps


def _pair_blocks(sweep: SpeedSweep, base: list[tuple], levers: list[int]) -> None:
    blocks = []
    trials = sorted({(e[0], e[1]) for e in base})
    for rec_i, trial in trials:
        per = {mm: [e[4] for e in base if (e[0], e[1], e[3]) == (rec_i, trial, mm)]
               for mm in levers}
        count = min(len(v) for v in per.values())
        total = sum(len(v) for v in per.values())
        if count == 0:
            missing = [f"{mm / 10:g} cm" for mm, v in per.items() if not v]
            sweep.dropped_trials.append((rec_i, trial, "no cycles at " + ", ".join(missing)))
            sweep.truncated_cycles += total
            continue
        sweep.truncated_cycles += total - count * len(levers)
        blocks.append(np.column_stack([np.asarray(per[mm][:count]) for mm in levers]))
        sweep.block_trials.append((rec_i, trial, count))
    if blocks:
        sweep.blocks = np.vstack(blocks)


def _tests(sweep: SpeedSweep) -> None:
    k = sweep.blocks.shape[1]
    n = sweep.blocks.shape[0]
    if k < 3:
        sweep.friedman_note = f"Friedman needs at least 3 lever lengths, the sweep has {k}"
    elif n < 2:
        sweep.friedman_note = f"Friedman needs at least 2 paired blocks, the sweep has {n}"
    else:
        res = stats.friedmanchisquare(*sweep.blocks.T)
        sweep.friedman_statistic, sweep.friedman_p = float(res.statistic), float(res.pvalue)
    pairs = list(itertools.combinations(range(k), 2))
    m = len(pairs)
    for a, b in pairs:
        x, y = sweep.blocks[:, a], sweep.blocks[:, b]
        stat, p = math.nan, math.nan
        if n >= 1 and np.any(x != y):
            res = stats.wilcoxon(x, y)
            stat, p = float(res.statistic), float(res.pvalue)
        sweep.pairs.append(PairTest(sweep.levers_m[a], sweep.levers_m[b], n, stat, p,
                                    min(1.0, p * m) if np.isfinite(p) else math.nan))


# --------------------------------------------------------------------------------------------
# ESC runs
@dataclass
class Regime:
    index: int
    speed: float
    t0: float
    t1: float
    lever_source: str = ""
    lever_last_min_m: float = math.nan
    optimum_m: float | None = None
    optimum_at_bound: bool = False
    objective_first_min: float = math.nan
    objective_last_min: float = math.nan
    cycles_first_min: int = 0
    cycles_last_min: int = 0
    heading_from_m: float = math.nan
    heading_after_m: float = math.nan
    heading_iterations: int = 0

    @property
    def duration_s(self) -> float:
        return self.t1 - self.t0

    @property
    def distance_m(self) -> float:
        if self.optimum_m is None:
            return math.nan
        return self.lever_last_min_m - self.optimum_m

    @property
    def within_tolerance(self) -> bool | None:
        if self.optimum_m is None or not np.isfinite(self.lever_last_min_m):
            return None
        return bool(abs(self.distance_m) <= LEVER_TOLERANCE_M + 1e-12)

    @property
    def objective_decreased(self) -> bool | None:
        if not (np.isfinite(self.objective_first_min) and np.isfinite(self.objective_last_min)):
            return None
        return bool(self.objective_last_min < self.objective_first_min)

    @property
    def heads_toward(self) -> bool | None:
        """After the speed change into this regime: moved toward the new sweep optimum."""
        if self.optimum_m is None or not np.isfinite(self.heading_after_m):
            return None
        want = self.optimum_m - self.heading_from_m
        moved = self.heading_after_m - self.heading_from_m
        if abs(want) < 1e-4:  # already there: staying within the tolerance is heading there
            return bool(abs(self.heading_after_m - self.optimum_m) <= LEVER_TOLERANCE_M)
        return bool(moved * want > 0)


@dataclass
class EnvelopeWindow:
    """Mean envelope over the gait cycles of one window (Fig. 7)."""

    label: str             # "first" / "last"
    t0: float
    t1: float
    curves: dict[str, np.ndarray]   # muscle -> (n_cycles, PHASE_POINTS)

    @property
    def n_cycles(self) -> int:
        return min((len(c) for c in self.curves.values()), default=0)

    def rms(self, muscle: str) -> float:
        """Mean over gait cycles of the RMS of each cycle's envelope on the phase grid."""
        c = self.curves.get(muscle)
        if c is None or len(c) == 0:
            return math.nan
        return float(np.mean(np.sqrt(np.mean(c ** 2, axis=1))))


@dataclass
class RmsChange:
    regime: int
    speed: float
    muscle: str
    first: float
    last: float
    cycles_first: int
    cycles_last: int

    @property
    def percent(self) -> float:
        return 100.0 * (self.last - self.first) / self.first if self.first else math.nan


@dataclass
class EscRun:
    label: str
    path: str
    scenario: str
    leg: str
    speed_source: str
    regimes: list[Regime]
    changes_s: list[float]                 # speed-change times
    iterations: dict[str, np.ndarray]      # iteration, time, lever, theta, objective
    iteration_source: str
    envelopes: dict[int, tuple[EnvelopeWindow, EnvelopeWindow]] = field(default_factory=dict)
    rms: list[RmsChange] = field(default_factory=list)
    muscles: dict[str, str] = field(default_factory=dict)   # "TA"/"soleus" -> channel name
    notes: list[str] = field(default_factory=list)

    @property
    def change_iterations(self) -> list[float]:
        it, t = self.iterations.get("iteration"), self.iterations.get("time")
        if it is None or len(it) == 0:
            return []
        out = []
        for tc in self.changes_s:
            j = int(np.searchsorted(t, tc))
            if 0 < j < len(t):
                out.append(float(it[j]) - 0.5)
        return out


def is_esc(rec: Recording, cycles: Cycles | None) -> bool:
    if TOPIC_ESC in rec.topics and len(rec.topics[TOPIC_ESC]):
        return True
    return cycles is not None and bool(np.any(cycles.condition == "esc"))


def _speed_timeline(rec: Recording, cycles: Cycles | None) -> tuple[np.ndarray, np.ndarray, str]:
    ws = rec.topics.get(TOPIC_WALKER)
    if ws is not None and len(ws) and "commanded_speed" in ws.fields:
        t = np.asarray(ws.fields["time"], float) if "time" in ws.fields else ws.log_time
        return t, np.round(np.asarray(ws.fields["commanded_speed"], float) + 0.0, 2), TOPIC_WALKER
    if cycles is not None and len(cycles):
        return cycles.time, cycles.speed, f"{TOPIC_OBJECTIVE} commanded_speed"
    return np.zeros(0), np.zeros(0), ""


def regimes_of(t: np.ndarray, speed: np.ndarray) -> tuple[list[Regime], list[float]]:
    """Regimes (runs of one speed >= MIN_REGIME_S) and the times the speed changed."""
    if len(t) == 0:
        return [], []
    order = np.argsort(t, kind="stable")
    t, speed = t[order], speed[order]
    edges = np.flatnonzero(np.diff(speed) != 0) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [len(t)]])
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    regimes, changes = [], [float(t[i]) for i in edges]
    for a, b in zip(starts, stops):
        t0 = float(t[a])
        t1 = float(t[b]) if b < len(t) else float(t[-1]) + dt
        if t1 - t0 >= MIN_REGIME_S:
            regimes.append(Regime(index=len(regimes), speed=float(speed[a]), t0=t0, t1=t1))
    # a change counts when the regimes on its two sides have different speeds
    marks = []
    for r0, r1 in zip(regimes, regimes[1:]):
        if r0.speed != r1.speed:
            between = [c for c in changes if r0.t1 - 1e-9 <= c <= r1.t0 + 1e-9]
            marks.append(between[0] if between else r1.t0)
    return regimes, marks


def _iterations(rec: Recording, cycles: Cycles | None) -> tuple[dict[str, np.ndarray], str]:
    esc = rec.topics.get(TOPIC_ESC)
    if esc is not None and len(esc):
        names = esc.names.get("parameter_names", [])
        col = names.index("lever_length_m") if "lever_length_m" in names else 0

        def column(name: str) -> np.ndarray:
            v = esc.fields.get(name)
            if v is None:
                return np.full(len(esc), np.nan)
            if isinstance(v, list):
                return np.array([x[col] if len(x) > col else np.nan for x in v], float)
            v = np.asarray(v, float)
            return v[:, col] if v.ndim == 2 and v.shape[1] > col else np.full(len(esc), np.nan)

        theta, applied = column("theta"), column("applied")
        t = np.asarray(esc.fields.get("time", esc.log_time), float)
        lever = np.where(np.isfinite(applied), applied, theta)
        return ({"iteration": np.asarray(esc.fields.get("iteration", np.arange(len(esc))), float),
                 "time": t, "lever": lever, "theta": theta,
                 "objective": np.asarray(esc.fields.get("objective", np.full(len(esc), np.nan)),
                                         float)},
                f"{TOPIC_ESC} (lever = applied[lever_length_m], objective)")
    if cycles is not None and np.any(cycles.condition == "esc"):
        sel = cycles.condition == "esc"
        its = np.unique(cycles.esc_iteration[sel])
        rows = [(it, cycles.time[sel][cycles.esc_iteration[sel] == it]) for it in its]
        t = np.array([r[1].max() for r in rows])
        lever = np.array([cycles.lever_m[sel][cycles.esc_iteration[sel] == it].mean()
                          for it in its])
        obj = np.array([cycles.emg_area[sel][cycles.esc_iteration[sel] == it].sum()
                        for it in its])
        return ({"iteration": its.astype(float), "time": t, "lever": lever, "theta": lever,
                 "objective": obj},
                f"{TOPIC_OBJECTIVE} grouped by esc_iteration (no {TOPIC_ESC} topic)")
    return {}, ""


def _window(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    return (t >= t0) & (t <= t1)


def esc_run(rec: Recording, cycles: Cycles | None, label: str, window_s: float,
            sweeps: dict[float, SpeedSweep]) -> EscRun:
    t, speed, speed_source = _speed_timeline(rec, cycles)
    regimes, changes = regimes_of(t, speed)
    iterations, it_source = _iterations(rec, cycles)
    leg = "right"
    if cycles is not None and len(cycles):
        legs = [x for x in cycles.leg if x]
        if legs:
            leg = max(set(legs), key=legs.count)
    run = EscRun(label=label, path=rec.path or "", scenario=rec.run.get("scenario", ""),
                 leg=leg, speed_source=speed_source, regimes=regimes, changes_s=changes,
                 iterations=iterations, iteration_source=it_source)
    if not regimes:
        run.notes.append(f"no speed regime of at least {MIN_REGIME_S:g} s "
                         f"(speeds from {speed_source or 'nowhere'})")
    dev = rec.topics.get(TOPIC_DEVICE)
    if dev is not None and len(dev) and "lever_length_m" in dev.fields:
        lt = np.asarray(dev.fields.get("time", dev.log_time), float)
        lv = np.asarray(dev.fields["lever_length_m"], float)
        lever_source = TOPIC_DEVICE
    elif iterations:
        lt, lv = iterations["time"], iterations["lever"]
        lever_source = f"{it_source.split(' ')[0]} (no {TOPIC_DEVICE} topic)"
    else:
        lt, lv, lever_source = np.zeros(0), np.zeros(0), ""
    esc_sel = cycles.condition == "esc" if cycles is not None else None
    for k, r in enumerate(regimes):
        r.lever_source = lever_source
        last = _window(lt, r.t1 - window_s, r.t1)
        if np.any(last):
            r.lever_last_min_m = float(np.mean(lv[last]))
        opt = _matching_sweep(sweeps, r.speed)
        if opt is not None:
            r.optimum_m, r.optimum_at_bound = opt.optimum_m, opt.optimum_at_bound
        if esc_sel is not None and np.any(esc_sel & ~cycles.excluded):
            kept = esc_sel & ~cycles.excluded  # the cycles the ESC's objective is made of
            ct, ca = cycles.time[kept], cycles.emg_area[kept]
            f = _window(ct, r.t0, min(r.t0 + window_s, r.t1))
            lw = _window(ct, max(r.t1 - window_s, r.t0), r.t1)
            r.cycles_first_min, r.cycles_last_min = int(f.sum()), int(lw.sum())
            if f.any():
                r.objective_first_min = float(np.mean(ca[f]))
            if lw.any():
                r.objective_last_min = float(np.mean(ca[lw]))
        if k > 0 and iterations and len(iterations["time"]):
            it_t, theta = iterations["time"], iterations["theta"]
            if not np.all(np.isfinite(theta)):
                theta = iterations["lever"]
            # the dither's centre on the travel: θ may lie past a stop (``esc.theta_margin``)
            theta = np.clip(theta, LEVER_MIN_M, LEVER_MAX_M)
            j = int(np.searchsorted(it_t, r.t0)) - 1
            if 0 <= j and j + 1 < len(it_t):
                j1 = min(j + HEADING_ITERATIONS, len(it_t) - 1)
                r.heading_from_m, r.heading_after_m = float(theta[j]), float(theta[j1])
                r.heading_iterations = j1 - j
    _envelopes(rec, run, window_s)
    return run


def _matching_sweep(sweeps: dict[float, SpeedSweep], speed: float) -> SpeedSweep | None:
    if not sweeps:
        return None
    best = min(sweeps, key=lambda s: abs(s - speed))
    return sweeps[best] if abs(best - speed) <= 0.005 else None


def _find_muscle(names: list[str], stem: str, suffix: str) -> str | None:
    for n in names:
        if n == stem + suffix:
            return n
    for n in names:
        if n.startswith(stem) and n.endswith(suffix):
            return n
    return None


def _envelopes(rec: Recording, run: EscRun, window_s: float) -> None:
    emg, gait = rec.topics.get(TOPIC_EMG), rec.topics.get(TOPIC_GAIT)
    if emg is None or not len(emg):
        run.notes.append(f"Fig. 7 and the RMS change skipped: no {TOPIC_EMG} topic")
        return
    if gait is None or not len(gait):
        run.notes.append(f"Fig. 7 and the RMS change skipped: no {TOPIC_GAIT} topic")
        return
    suffix = LEG_SUFFIX.get(run.leg, "_r")
    names = emg.names.get("names", [])
    for key, stem in (("TA", "tibialis_anterior"), ("soleus", "soleus")):
        found = _find_muscle(names, stem, suffix)
        if found:
            run.muscles[key] = found
    if not run.muscles:
        run.notes.append(f"Fig. 7 and the RMS change skipped: {TOPIC_EMG} has no "
                         f"tibialis_anterior{suffix} / soleus{suffix} channel")
        return
    env = emg.fields.get("envelope")
    if isinstance(env, list):
        run.notes.append(f"Fig. 7 skipped: {TOPIC_EMG} channel count varies between messages")
        run.muscles.clear()
        return
    et = np.asarray(emg.fields.get("time", emg.log_time), float)
    order = np.argsort(et, kind="stable")
    et, env = et[order], np.asarray(env, float)[order]
    kinds, legs = gait.strings.get("kind"), gait.strings.get("leg")
    gt = np.asarray(gait.fields.get("time", gait.log_time), float)
    hs = np.sort(gt[(kinds == "heel_strike") & (legs == run.leg)])
    falls = np.sort(gt[kinds == "fall"])
    if len(hs) < 2:
        run.notes.append(f"Fig. 7 skipped: fewer than 2 {run.leg} heel strikes in {TOPIC_GAIT}")
        run.muscles.clear()
        return
    durations = np.diff(hs)
    typical = float(np.median(durations))
    ok = (durations <= 2.0 * typical) & (hs[:-1] >= et[0]) & (hs[1:] <= et[-1])
    if len(falls):
        ok &= np.searchsorted(falls, hs[:-1], side="right") == np.searchsorted(falls, hs[1:],
                                                                               side="right")
    phase = np.linspace(0.0, 1.0, PHASE_POINTS)
    cols = {key: names.index(ch) for key, ch in run.muscles.items()}
    slow = min((r.speed for r in run.regimes), default=None)
    for r in run.regimes:
        if r.speed != slow:
            continue
        wins = []
        for label, (w0, w1) in (("first", (r.t0, min(r.t0 + window_s, r.t1))),
                                ("last", (max(r.t1 - window_s, r.t0), r.t1))):
            sel = ok & (hs[:-1] >= w0) & (hs[1:] <= w1)
            curves = {}
            for key, col in cols.items():
                rows = [np.interp(a + phase * (b - a), et, env[:, col])
                        for a, b in zip(hs[:-1][sel], hs[1:][sel])]
                curves[key] = np.array(rows).reshape(-1, PHASE_POINTS)
            wins.append(EnvelopeWindow(label, w0, w1, curves))
        run.envelopes[r.index] = (wins[0], wins[1])
        for key in cols:
            run.rms.append(RmsChange(r.index, r.speed, key, wins[0].rms(key), wins[1].rms(key),
                                     len(wins[0].curves[key]), len(wins[1].curves[key])))
        if r.duration_s < 2 * window_s:
            run.notes.append(f"regime {r.index + 1} lasts {r.duration_s:.0f} s < 2 x "
                             f"{window_s:g} s: its first and last windows overlap")


def lowess(x: np.ndarray, y: np.ndarray, frac: float = 0.2) -> np.ndarray:
    """Locally weighted linear regression (tricube weights, one pass), as in paper Fig. 6."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    good = np.isfinite(x) & np.isfinite(y)
    out = np.full(len(x), np.nan)
    xs, ys = x[good], y[good]
    n = len(xs)
    if n < 3:
        out[good] = ys
        return out
    k = max(3, int(math.ceil(frac * n)))
    fit = np.empty(n)
    for lo in range(0, n, 512):
        xi = xs[lo:lo + 512, None]
        d = np.abs(xs[None, :] - xi)
        h = np.partition(d, k - 1, axis=1)[:, k - 1:k]
        h = np.where(h > 0, h, 1.0)
        w = np.clip(1 - (d / h) ** 3, 0, None) ** 3
        sw, swx, swy = w.sum(1), (w * xs).sum(1), (w * ys).sum(1)
        mx, my = swx / sw, swy / sw
        sxx = (w * (xs - mx[:, None]) ** 2).sum(1)
        sxy = (w * (xs - mx[:, None]) * (ys - my[:, None])).sum(1)
        slope = np.where(sxx > 0, sxy / np.where(sxx > 0, sxx, 1), 0.0)
        fit[lo:lo + 512] = my + slope * (xi[:, 0] - mx)
    out[good] = fit
    return out
