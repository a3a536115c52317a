"""Gait measures of a recording against normative bands (``esc-testbed info --check``).

The bands are issue 2's acceptance, drawn from normative walking data (Perry & Burnfield 2010,
*Gait Analysis*; Winter 2009, *Biomechanics and Motor Control of Human Movement*): cadence at
1.0 and 1.5 m/s, stance fraction, two vertical-GRF peaks per stance of 0.95-1.5 body weights,
stance ankle range, swing knee flexion peak, every stride within ±5 % of the command, reserves
at most 10 % of the net joint torque, no falls, and each muscle's activation peak in the window
where its normative EMG peaks (the walker README's timing table). Each constant-speed segment of
:func:`.summary.summarize` is checked; ramps are not (their command moves within the stride).
"""

from __future__ import annotations

from typing import Any

#: Seconds after each change from which issue 2 measures the gait; `esc-testbed info --check`
#: leaves out the strides before it unless ``--settle`` says otherwise.
CHECK_SETTLE_S = 10.0
#: Cadence bands (steps/min) at the speeds issue 2 names, m/s -> (low, high); a segment within
#: :data:`CADENCE_SPEED_TOLERANCE` of one of them is checked against it.
CADENCE_BANDS = {1.0: (90.0, 125.0), 1.5: (105.0, 140.0)}
CADENCE_SPEED_TOLERANCE = 0.05
STANCE_FRACTION_BAND = (0.55, 0.70)
GRF_PEAK_BAND_BW = (0.95, 1.5)
STANCE_ANKLE_RANGE_BAND_DEG = (15.0, 35.0)
SWING_KNEE_FLEXION_PEAK_BAND_DEG = (45.0, 75.0)
RESERVE_SHARE_MAX = 0.10
#: Where each muscle's normative EMG peaks, share of the gait cycle from heel strike (Winter 2009;
#: Perry & Burnfield 2010; the walker README's timing table); a muscle with two bursts has two.
NORMATIVE_PEAK_WINDOWS = {
    "tibialis_anterior": ((-0.05, 0.05), (0.55, 0.75)),  # heel strike; early swing
    "soleus": ((0.40, 0.50),),                           # terminal stance
    "gastrocnemius": ((0.40, 0.50),),
    "vasti": ((0.05, 0.15),),                            # loading response
    "glutei": ((0.0, 0.10),),
    "hamstrings": ((0.90, 1.00),),                       # terminal swing
    "hip_flexors": ((0.50, 0.70),),                      # pre-swing / initial swing
    "rectus_femoris": ((0.55, 0.65),),                   # pre-swing
    "biceps_femoris_short": ((0.65, 0.85),),             # swing
}


def phase_outside(phase: float, windows: tuple[tuple[float, float], ...]) -> float:
    """How far ``phase`` (0-1, cyclic) lies outside the nearest of ``windows``, in shares of the
    cycle; 0 inside one. A window may start below 0 (wraps)."""
    return min(max(low - p, p - high, 0.0)
               for low, high in windows for p in (phase - 1.0, phase, phase + 1.0))


def check_segment(seg: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per criterion: ``name``, ``value`` (None: not measured), ``band`` (text),
    ``ok`` (None: not measured), ``format`` (of the value)."""
    rows: list[dict[str, Any]] = []

    def band(name: str, value: float | None, low: float, high: float, fmt: str = ".3g") -> None:
        ok = None if value is None else bool(low <= value <= high)
        rows.append({"name": name, "value": value, "band": f"{low:g}–{high:g}", "ok": ok,
                     "format": fmt})

    def exact(name: str, value: float | None, want: float, text: str, fmt: str = ".1%") -> None:
        rows.append({"name": name, "value": value, "band": text, "format": fmt,
                     "ok": None if value is None else bool(value == want)})

    exact("strides within ±5 % of the command", seg.get("strides_within_5pct"), 1.0, "all")
    speed = seg["commanded_speed"]
    for v, (low, high) in CADENCE_BANDS.items():
        if abs(speed - v) <= CADENCE_SPEED_TOLERANCE:
            band(f"cadence at {v:g} m/s (steps/min)", seg.get("cadence_steps_per_min"), low, high)
    band("stance fraction", seg.get("stance_fraction"), *STANCE_FRACTION_BAND, fmt=".3f")
    exact("stances with two vertical-GRF peaks", seg.get("grf_two_peaks_fraction"), 1.0, "all")
    band("first vertical-GRF peak (BW)", seg.get("grf_peak1_bw"), *GRF_PEAK_BAND_BW)
    band("second vertical-GRF peak (BW)", seg.get("grf_peak2_bw"), *GRF_PEAK_BAND_BW)
    band("stance ankle range (°)", seg.get("stance_ankle_range_deg"), *STANCE_ANKLE_RANGE_BAND_DEG)
    band("swing knee flexion peak (°)", seg.get("swing_knee_flexion_peak_deg"),
         *SWING_KNEE_FLEXION_PEAK_BAND_DEG)
    shares = seg.get("reserve_share") or {}
    worst = max(shares, key=lambda j: shares[j] if shares[j] is not None else -1.0, default=None)
    value = shares.get(worst) if worst else None
    rows.append({"name": f"largest reserve share ({worst or '—'})", "value": value,
                 "band": f"≤ {RESERVE_SHARE_MAX:.0%}", "format": ".1%",
                 "ok": None if value is None else bool(value <= RESERVE_SHARE_MAX)})
    exact("falls", seg.get("falls"), 0, "0", fmt="d")
    peaks = seg.get("activation_peak_phase") or {}
    for muscle, windows in NORMATIVE_PEAK_WINDOWS.items():
        phase = peaks.get(muscle)
        # one decimal: a peak just past a window's edge (50.2 % against 40-50 %) must not print
        # as inside it
        rows.append({"name": f"{muscle} activation peak", "value": phase, "format": ".1%",
                     "band": " or ".join(f"{lo % 1.0:.0%}–{hi:.0%}" for lo, hi in windows),
                     "ok": None if phase is None else phase_outside(phase, windows) == 0.0})
    return rows


def check_summary(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """The checks of every constant-speed segment: ``start_s``, ``end_s``, ``commanded_speed``,
    ``rows`` (:func:`check_segment`)."""
    return [{"start_s": seg["start_s"], "end_s": seg["end_s"],
             "commanded_speed": seg["commanded_speed"], "rows": check_segment(seg)}
            for seg in summary.get("segments", []) if not seg["ramp"]]


def format_checks(checks: list[dict[str, Any]], settle_s: float) -> str:
    """A readable table of :func:`check_summary`'s result."""
    lines = [f"checks against issue 2's normative bands (gait measures from {settle_s:g} s after "
             "each change; --settle to change):"]
    for seg in checks:
        met = [r["ok"] for r in seg["rows"] if r["ok"] is not None]
        lines.append(f"  {seg['start_s']:.0f}–{seg['end_s']:.0f} s at {seg['commanded_speed']:.2f} "
                     f"m/s: {sum(met)} of {len(met)} met")
        for r in seg["rows"]:
            text = "—" if r["value"] is None else format(r["value"], r["format"])
            verdict = {True: "ok", False: "MISSED", None: "not measured"}[r["ok"]]
            lines.append(f"    {r['name']:<40} {text:>8}  {r['band']:<18} {verdict}")
    return "\n".join(lines)
