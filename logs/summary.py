"""Per-speed-segment gait summary of a recording (the numbers of ``esc-testbed info``).

Segments are maximal runs of constant commanded speed (``/walker/state``). Runs shorter than
:data:`MIN_CONSTANT_S` next to other short runs are a speed ramp and form their own segment
with ``"ramp": True`` (metrics are computed for it as well). A stride is the interval between
successive heel strikes of one leg and counts for the segment holding both heel strikes; a
stance runs from a heel strike to the next toe off of that leg.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .reader import Recording
from .recorder import (TOPIC_ANKLE_EXO, TOPIC_ANKLE_EXO_ESC, TOPIC_CONTACTS, TOPIC_GAIT,
                       TOPIC_MUSCLES, TOPIC_TORQUES, TOPIC_WALKER)

#: Shorter runs of one commanded speed, beside other short runs, are part of a ramp, s.
MIN_CONSTANT_S = 1.0
#: Commanded speeds closer than this are the same, m/s.
SPEED_TOLERANCE = 1e-9
#: Standard gravity, m/s^2 (body weight = body_mass_kg * G).
G = 9.80665
#: Minimum prominence of a vertical-GRF peak, body weights (untuned).
PEAK_PROMINENCE_BW = 0.05
#: Body mass assumed for the peak prominence when the run metadata has none, kg (Winter, 2009).
DEFAULT_BODY_MASS_KG = 75.0
LEG_SUFFIX = {"right": "_r", "left": "_l"}
#: A stride "tracks" the command when its mean speed is within this share of it (issue 2).
STRIDE_SPEED_TOLERANCE = 0.05
#: A muscle at or above this activation is saturated: the controller asks for more torque than
#: it can give and the joint's reserve actuator takes the rest, which an EMG objective cannot see.
SATURATED_ACTIVATION = 0.95
#: ``format_summary`` lists the muscles saturated for at least this share of a segment.
SATURATION_SHOWN_SHARE = 0.01
#: The ankle exo's lever is also averaged over the last this-many seconds of each segment (the
#: "last minute" of paper 000 §III-C / issue 4), s.
LEVER_LAST_WINDOW_S = 60.0
#: What `summarize` reads (``read_recording(..., topics=SUMMARY_TOPICS)``); the transforms,
#: scene, EMG and objective topics are not needed.
SUMMARY_TOPICS = (TOPIC_WALKER, TOPIC_GAIT, TOPIC_CONTACTS, TOPIC_MUSCLES, TOPIC_TORQUES,
                  TOPIC_ANKLE_EXO, TOPIC_ANKLE_EXO_ESC)


def summarize(recording: Recording, *, settle_s: float = 0.0) -> dict[str, Any]:
    """Run-level facts and one dict per speed segment; JSON-friendly (floats, lists, str).

    Strides, stances and torque samples less than ``settle_s`` into a segment are left out
    (e.g. ``settle_s=10`` for the acceptance check "from 10 s after each change").
    """
    run_end = recording.metadata.get("run_end", {})
    out: dict[str, Any] = {
        "scenario": recording.run.get("scenario", ""),
        "real_time_factor": _float(run_end.get("real_time_factor")),
        "stop_reason": run_end.get("stop_reason", "unknown" if not recording.truncated
                                   else "truncated"),
        "sim_time_s": _float(run_end.get("sim_time_s")),
        "truncated": recording.truncated,
        "body_mass_kg": _float(recording.run.get("body_mass_kg")),
        "falls": 0, "fall_times_s": [], "segments": [],
    }
    events = _events(recording)
    falls = [t for t, _, kind in events if kind == "fall"]
    out["falls"], out["fall_times_s"] = len(falls), falls
    if "/walker/state" not in recording.topics:
        return out
    state = recording.topics["/walker/state"]
    t, speed, x = state["time"], state["commanded_speed"], state["pelvis_x"]
    if out["sim_time_s"] is None and len(t):
        out["sim_time_s"] = float(t[-1])
    weight = out["body_mass_kg"] * G if out["body_mass_kg"] else None
    strides = _strides(events, t, x)
    stances = _stances(events)
    segs = segments(t, speed)
    for k, seg in enumerate(segs):
        last = k == len(segs) - 1  # events after the last state sample belong to it
        out["segments"].append(_segment(recording, seg, strides, stances, falls, weight, last,
                                        settle_s))
    return out


def segments(t: np.ndarray, speed: np.ndarray) -> list[dict[str, Any]]:
    """Constant-speed and ramp segments: start/end (s, end exclusive), commanded speeds."""
    if len(t) == 0:
        return []
    change = np.flatnonzero(np.abs(np.diff(speed)) > SPEED_TOLERANCE) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [len(t)]])
    end_time = float(t[-1]) + (float(t[-1] - t[-2]) if len(t) > 1 else 0.0)
    bounds = [float(t[i]) for i in starts] + [end_time]
    runs = [(bounds[k], bounds[k + 1], int(a), int(b)) for k, (a, b) in
            enumerate(zip(starts, stops))]
    short = [r[1] - r[0] < MIN_CONSTANT_S for r in runs]
    ramp = [short[k] and ((k > 0 and short[k - 1]) or (k + 1 < len(runs) and short[k + 1]))
            for k in range(len(runs))]
    out: list[dict[str, Any]] = []
    for k, (t0, t1, a, b) in enumerate(runs):
        if ramp[k] and out and out[-1]["ramp"] and out[-1]["end_s"] == t0:
            out[-1]["end_s"] = t1
            out[-1]["commanded_to"] = float(speed[b - 1])
            continue
        out.append({"start_s": t0, "end_s": t1, "ramp": bool(ramp[k]),
                    "commanded_speed": float(speed[a]), "commanded_to": float(speed[b - 1])})
    for seg in out:
        if seg["ramp"]:
            seg["commanded_from"] = seg["commanded_speed"]
            seg["commanded_speed"] = 0.5 * (seg["commanded_from"] + seg["commanded_to"])
        else:
            del seg["commanded_to"]
    return out


def _events(recording: Recording) -> list[tuple[float, str, str]]:
    ev = recording.topics.get("/gait/events")
    if ev is None or len(ev) == 0:
        return []
    return sorted(zip(ev["time"].tolist(), ev["leg"].tolist(), ev["kind"].tolist()))


def _strides(events, t, x) -> list[dict[str, float]]:
    """Heel strike to heel strike of one leg: times, length (m), its first toe off, stance
    fraction."""
    out = []
    for leg in LEG_SUFFIX:
        hs = [e[0] for e in events if e[1] == leg and e[2] == "heel_strike"]
        to = np.array([e[0] for e in events if e[1] == leg and e[2] == "toe_off"])
        for t0, t1 in zip(hs, hs[1:]):
            x0, x1 = np.interp([t0, t1], t, x)
            offs = to[(to > t0) & (to < t1)]
            toe_off = float(offs[0]) if len(offs) else math.nan
            out.append({"leg": leg, "t0": t0, "t1": t1, "length": float(x1 - x0),
                        "toe_off": toe_off, "stance_fraction": (toe_off - t0) / (t1 - t0)})
    return out


def _stances(events) -> list[tuple[str, float, float]]:
    """(leg, heel strike, next toe off of that leg)."""
    out = []
    for leg in LEG_SUFFIX:
        mine = [(e[0], e[2]) for e in events if e[1] == leg and e[2] in ("heel_strike", "toe_off")]
        for (t0, k0), (t1, k1) in zip(mine, mine[1:]):
            if k0 == "heel_strike" and k1 == "toe_off":
                out.append((leg, t0, t1))
    return out


def _segment(recording, seg, strides, stances, falls, weight, last,
             settle_s) -> dict[str, Any]:
    t1 = math.inf if last else seg["end_s"]
    t0 = seg["start_s"] + settle_s  # for gait measures only; falls count from the start
    mine = [s for s in strides if t0 <= s["t0"] and s["t1"] < t1]
    durations = np.array([s["t1"] - s["t0"] for s in mine])
    lengths = np.array([s["length"] for s in mine])
    res = dict(seg)
    res["strides"] = len(mine)
    if len(mine):
        res["achieved_speed"] = float(lengths.sum() / durations.sum())
        speeds = lengths / durations
        res["stride_speed_min"], res["stride_speed_max"] = float(speeds.min()), float(speeds.max())
        res["cadence_steps_per_min"] = float(120.0 / durations.mean())
        res["stride_length_m"] = float(lengths.mean())
        res["stride_time_s"] = float(durations.mean())
        res["stance_fraction"] = _nanmean([s["stance_fraction"] for s in mine])
        commanded = np.interp([0.5 * (s["t0"] + s["t1"]) for s in mine],
                              recording.topics["/walker/state"]["time"],
                              recording.topics["/walker/state"]["commanded_speed"])
        res["strides_within_5pct"] = float(np.mean(
            np.abs(speeds - commanded) <= STRIDE_SPEED_TOLERANCE * commanded))
    else:
        for key in ("achieved_speed", "stride_speed_min", "stride_speed_max",
                    "cadence_steps_per_min", "stride_length_m", "stride_time_s",
                    "stance_fraction", "strides_within_5pct"):
            res[key] = None
    seg_stances = [s for s in stances if t0 <= s[1] and s[2] < t1]
    res.update(_grf(recording, seg_stances, weight))
    res.update(_kinematics(recording, seg_stances, mine))
    res["activation_peak_phase"], res["activation_peak_value"] = _activation_peaks(recording, mine)
    res["reserve_share"] = _reserve_share(recording, t0, t1)
    res["activation_saturation"] = _saturation(recording, t0, t1)
    res["ankle_exo"] = _ankle_exo(recording, seg["start_s"], min(t1, seg["end_s"]), mine)
    seg_falls = [f for f in falls if seg["start_s"] <= f < t1]
    res["falls"], res["fall_times_s"] = len(seg_falls), seg_falls
    return res


def _grf(recording, stances, weight) -> dict[str, Any]:
    """Mean first/second vertical GRF peak per stance, in N and (with a body mass) in BW."""
    out: dict[str, Any] = {"grf_peak1_bw": None, "grf_peak2_bw": None, "grf_peak1_n": None,
                           "grf_peak2_n": None, "grf_two_peaks_fraction": None, "stances": 0}
    contacts = recording.topics.get("/walker/contacts")
    if contacts is None or not stances or len(contacts) == 0:
        return out
    names = contacts["names"]
    normal = np.asarray(contacts["normal"])
    t = contacts["time"]
    from scipy.signal import find_peaks

    prominence = PEAK_PROMINENCE_BW * (weight or DEFAULT_BODY_MASS_KG * G)
    first, second, double = [], [], 0
    for leg, ta, tb in stances:
        cols = [i for i, n in enumerate(names) if n.endswith(LEG_SUFFIX[leg])]
        sel = (t >= ta) & (t <= tb)
        if not cols or sel.sum() < 3:
            continue
        force = normal[sel][:, cols].sum(axis=1)
        half = len(force) // 2
        first.append(float(force[:half + 1].max()))
        second.append(float(force[half:].max()))
        peaks, _ = find_peaks(np.concatenate([[0.0], force, [0.0]]), prominence=prominence)
        double += len(peaks) >= 2
    if not first:
        return out
    out["grf_peak1_n"], out["grf_peak2_n"] = float(np.mean(first)), float(np.mean(second))
    if weight:
        out["grf_peak1_bw"] = out["grf_peak1_n"] / weight
        out["grf_peak2_bw"] = out["grf_peak2_n"] / weight
    out["grf_two_peaks_fraction"] = double / len(first)
    out["stances"] = len(first)
    return out


def _ankle_exo(recording, start, end, strides) -> dict[str, Any] | None:
    """The ankle exo over one segment (None without ``/device/ankle_exo``): mean lever over the
    segment and over its last :data:`LEVER_LAST_WINDOW_S`, lever range, share of samples with
    the slider moving, per-gait-cycle peaks of |exo torque| and spring force (mean over the
    strides), and the ESC iterations that ended in the segment."""
    device = recording.topics.get(TOPIC_ANKLE_EXO)
    if device is None or len(device) == 0:
        return None
    t = np.asarray(device["time"], float)
    sel = (t >= start) & (t < end)
    if not sel.any():
        return None
    lever = np.asarray(device["lever_length_m"], float)
    last = sel & (t >= max(start, end - LEVER_LAST_WINDOW_S))
    torque = np.abs(np.asarray(device["exo_torque_nm"], float))
    spring = np.asarray(device["spring_force_n"], float)
    cycles = [(t >= s["t0"]) & (t < s["t1"]) for s in strides if s["leg"] == strides[0]["leg"]]
    cycles = [c for c in cycles if c.any()]
    esc = recording.topics.get(TOPIC_ANKLE_EXO_ESC)
    iterations = None
    if esc is not None:
        te = np.asarray(esc["time"], float)
        iterations = int(((te >= start) & (te < end)).sum())
    return {
        "lever_mean_m": float(lever[sel].mean()),
        "lever_last_window_m": float(lever[last].mean()),
        "lever_last_window_s": round(min(LEVER_LAST_WINDOW_S, end - start), 6),
        "lever_min_m": float(lever[sel].min()), "lever_max_m": float(lever[sel].max()),
        "slider_moving_share": float(np.asarray(device["slider_moving"], bool)[sel].mean()),
        "exo_torque_peak_nm": float(np.mean([torque[c].max() for c in cycles])) if cycles else None,
        "spring_force_peak_n": float(np.mean([spring[c].max() for c in cycles])) if cycles else None,
        "esc_iterations": iterations,
    }


def _kinematics(recording, stances, strides) -> dict[str, Any]:
    """Mean stance ankle range (max - min ankle angle, heel strike to toe off), mean ankle angle
    at toe off (+ dorsiflexion; push-off ends near -15 deg in people, Winter 2009), mean knee
    flexion and ankle angle at heel strike (people land with the knee within about 5 deg of
    full extension and the ankle near 0 deg; Perry & Burnfield 2010) and mean swing knee
    flexion peak (toe off to the next heel strike), degrees; the walker's knee angle is
    negative in flexion (models/walker)."""
    out: dict[str, Any] = {"stance_ankle_range_deg": None, "swing_knee_flexion_peak_deg": None,
                           "toe_off_ankle_deg": None, "heel_strike_knee_flexion_deg": None,
                           "heel_strike_ankle_deg": None}
    state = recording.topics.get("/walker/state")
    if state is None or len(state) == 0:
        return out
    t, q, names = state["time"], np.asarray(state["q"]), list(state["joint_names"])
    ranges, peaks, toe_off, landing_knee, landing_ankle = [], [], [], [], []
    for leg, ta, tb in stances:
        if "ankle" + LEG_SUFFIX[leg] not in names:
            continue
        sel = (t >= ta) & (t <= tb)
        angle = q[sel, names.index("ankle" + LEG_SUFFIX[leg])]
        if len(angle) > 2:
            ranges.append(float(np.degrees(angle.max() - angle.min())))
            toe_off.append(float(np.degrees(angle[-1])))
            landing_ankle.append(float(np.degrees(angle[0])))
            if "knee" + LEG_SUFFIX[leg] in names:
                landing_knee.append(float(np.degrees(-q[sel, names.index("knee" + LEG_SUFFIX[leg])][0])))
    for s in strides:
        if math.isfinite(s["toe_off"]) and "knee" + LEG_SUFFIX[s["leg"]] in names:
            knee = q[(t >= s["toe_off"]) & (t <= s["t1"]), names.index("knee" + LEG_SUFFIX[s["leg"]])]
            if len(knee) > 2:
                peaks.append(float(np.degrees(-knee.min())))
    out["stance_ankle_range_deg"] = float(np.mean(ranges)) if ranges else None
    out["swing_knee_flexion_peak_deg"] = float(np.mean(peaks)) if peaks else None
    out["toe_off_ankle_deg"] = float(np.mean(toe_off)) if toe_off else None
    out["heel_strike_knee_flexion_deg"] = float(np.mean(landing_knee)) if landing_knee else None
    out["heel_strike_ankle_deg"] = float(np.mean(landing_ankle)) if landing_ankle else None
    return out


def _activation_peaks(recording, strides) -> tuple[dict[str, float], dict[str, float]]:
    """Per muscle group, both legs pooled, the medians over strides of the gait phase (0 = heel
    strike, 1 = the next one of that leg) at which its activation peaks within a stride, the
    timing that normative EMG is compared on (Perry & Burnfield 2010; Winter 2009), and of that
    peak's activation (0-1): a muscle that stays near 0 still has a peak phase."""
    muscles = recording.topics.get("/walker/muscles")
    if muscles is None or len(muscles) == 0 or not strides:
        return {}, {}
    t, activation, names = muscles["time"], np.asarray(muscles["activation"]), list(muscles["names"])
    phases: dict[str, list[float]] = {}
    values: dict[str, list[float]] = {}
    for s in strides:
        a, b = np.searchsorted(t, [s["t0"], s["t1"]])
        if b - a < 3:
            continue
        for i, name in enumerate(names):
            group, suffix = name[:-2], name[-2:]
            if suffix == LEG_SUFFIX[s["leg"]]:
                peak = a + int(np.argmax(activation[a:b, i]))
                phases.setdefault(group, []).append(float((t[peak] - s["t0"]) / (s["t1"] - s["t0"])))
                values.setdefault(group, []).append(float(activation[peak, i]))
    return ({group: float(np.median(v)) for group, v in phases.items()},
            {group: float(np.median(v)) for group, v in values.items()})


def _reserve_share(recording, t0, t1) -> dict[str, float]:
    """RMS reserve torque / RMS net torque per joint over the segment."""
    torques = recording.topics.get("/walker/torques")
    if torques is None or len(torques) == 0:
        return {}
    sel = (torques["time"] >= t0) & (torques["time"] < t1)
    if not sel.any():
        return {}
    reserve = np.sqrt(np.mean(np.asarray(torques["reserve"])[sel] ** 2, axis=0))
    net = np.sqrt(np.mean(np.asarray(torques["net"])[sel] ** 2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        share = reserve / net
    return {name: float(s) for name, s in zip(torques["joint_names"], share)}


def _saturation(recording, t0, t1) -> dict[str, float]:
    """Share of the segment's ``/walker/muscles`` samples with activation at or above
    :data:`SATURATED_ACTIVATION`, per muscle."""
    muscles = recording.topics.get("/walker/muscles")
    if muscles is None or len(muscles) == 0:
        return {}
    sel = (muscles["time"] >= t0) & (muscles["time"] < t1)
    if not sel.any():
        return {}
    saturated = np.asarray(muscles["activation"])[sel] >= SATURATED_ACTIVATION
    return {name: float(share) for name, share in zip(muscles["names"], saturated.mean(axis=0))}


def _nanmean(values) -> float | None:
    arr = np.asarray(values, dtype=float)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if len(arr) else None


def _float(value: Any) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _fmt(value: Any, spec: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) \
        else format(value, spec)


def format_summary(summary: dict[str, Any]) -> str:
    """A human-readable table of :func:`summarize`'s result."""
    rtf = summary.get("real_time_factor")
    lines = [f"scenario {summary.get('scenario') or '?'}: {summary.get('stop_reason')}, "
             f"{_fmt(summary.get('sim_time_s'), '.1f')} s simulated, "
             f"real-time factor {_fmt(rtf, '.1f')}x"
             + (" (file truncated)" if summary.get("truncated") else "")]
    header = (f"{'segment':>15} {'cmd m/s':>9} {'got m/s':>8} {'stride min-max':>15} "
              f"{'cadence':>8} {'stride m':>8} {'stance':>7} {'GRF1 BW':>8} {'GRF2 BW':>8} "
              f"{'2 peaks':>7} {'falls':>5}")
    lines += [header, "-" * len(header)]
    for seg in summary.get("segments", []):
        cmd = (f"{seg['commanded_from']:.2f}>{seg['commanded_to']:.2f}" if seg["ramp"]
               else f"{seg['commanded_speed']:.2f}")
        f = ".0f" if seg["end_s"] >= 100 else ".1f"
        span = f"{seg['start_s']:{f}}-{seg['end_s']:{f}} s" + (" ramp" if seg["ramp"] else "")
        rng = (f"{_fmt(seg['stride_speed_min'], '.2f')}-{_fmt(seg['stride_speed_max'], '.2f')}"
               if seg["strides"] else "-")
        lines.append(
            f"{span:>15} {cmd:>9} {_fmt(seg['achieved_speed'], '.3f'):>8} {rng:>15} "
            f"{_fmt(seg['cadence_steps_per_min'], '.1f'):>8} "
            f"{_fmt(seg['stride_length_m'], '.3f'):>8} {_fmt(seg['stance_fraction'], '.3f'):>7} "
            f"{_fmt(seg['grf_peak1_bw'], '.2f'):>8} {_fmt(seg['grf_peak2_bw'], '.2f'):>8} "
            f"{_fmt(seg['grf_two_peaks_fraction'], '.0%'):>7} {seg['falls']:>5}")
        lines.append(f"{'':>15} strides within ±5 %: {_fmt(seg['strides_within_5pct'], '.1%')}, "
                     f"stance ankle range {_fmt(seg['stance_ankle_range_deg'], '.1f')}°, "
                     f"ankle at toe off {_fmt(seg['toe_off_ankle_deg'], '+.1f')}°, "
                     f"swing knee flexion peak {_fmt(seg['swing_knee_flexion_peak_deg'], '.1f')}°")
        lines.append(f"{'':>15} at heel strike: knee flexion "
                     f"{_fmt(seg.get('heel_strike_knee_flexion_deg'), '.1f')}°, ankle "
                     f"{_fmt(seg.get('heel_strike_ankle_deg'), '+.1f')}°")
        if seg.get("activation_peak_phase"):
            value = seg.get("activation_peak_value") or {}
            peaks = ", ".join(f"{k} {v:.0%}" + (f" ({value[k]:.2f})" if k in value else "")
                              for k, v in seg["activation_peak_phase"].items())
            lines.append(f"{'':>15} activation peak (share of the gait cycle, and the peak's "
                         f"activation): {peaks}")
        if seg["reserve_share"]:
            shares = ", ".join(f"{k} {_fmt(v, '.1%')}" for k, v in seg["reserve_share"].items())
            lines.append(f"{'':>15} reserve share (RMS reserve / RMS net): {shares}")
        if seg.get("activation_saturation"):
            shown = {k: v for k, v in seg["activation_saturation"].items()
                     if v >= SATURATION_SHOWN_SHARE}
            listed = ", ".join(f"{k} {v:.0%}" for k, v in sorted(shown.items(), key=lambda kv: -kv[1]))
            lines.append(f"{'':>15} saturated (activation ≥ {SATURATED_ACTIVATION:g}), share of the "
                         f"segment: {listed or 'none'}")
        exo = seg.get("ankle_exo")
        if exo:
            esc = "" if exo["esc_iterations"] is None else f"; ESC iterations {exo['esc_iterations']}"
            lines.append(f"{'':>15} ankle exo: lever {exo['lever_mean_m']:.3f} m mean, "
                         f"{exo['lever_last_window_m']:.3f} m over the last "
                         f"{exo['lever_last_window_s']:.0f} s ({exo['lever_min_m']:.3f}–"
                         f"{exo['lever_max_m']:.3f}), slider moving {exo['slider_moving_share']:.0%}; "
                         f"per gait cycle, peak exo torque {_fmt(exo['exo_torque_peak_nm'], '.1f')} N·m, "
                         f"peak spring force {_fmt(exo['spring_force_peak_n'], '.0f')} N{esc}")
    if summary.get("falls"):
        times = ", ".join(f"{t:.2f}" for t in summary["fall_times_s"])
        lines.append(f"falls: {summary['falls']} at {times} s")
    else:
        lines.append("falls: 0")
    return "\n".join(lines)
