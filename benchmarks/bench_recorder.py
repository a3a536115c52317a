"""Microseconds per message of the Recorder, per topic, against mcap_protobuf's Writer.

Run: ``python benchmarks/bench_recorder.py [--n 20000]``. Sizes follow the walker: 18 muscles,
9 joints, 8 bodies, 4 contacts.
"""

from __future__ import annotations

import argparse
import io
import time

import numpy as np

from esc_testbed.logs import Recorder, schemas

MUSCLES = [f"{m}_{s}" for s in "rl" for m in ("hfl", "glu", "ham", "rf", "vas", "bfsh",
                                              "gas", "sol", "ta")]
JOINTS = [f"{j}_{s}" for s in "rl" for j in ("hip", "knee", "ankle")] + ["rootx", "rootz", "rooty"]
BODIES = ["pelvis", "torso", "thigh_r", "shank_r", "foot_r", "thigh_l", "shank_l", "foot_l"]
CONTACTS = ["heel_r", "toe_r", "heel_l", "toe_l"]


def _time(label: str, n: int, fn, repeats: int = 5) -> float:
    """Best of ``repeats`` rounds of ``n // repeats`` calls (the machine is shared)."""
    best = float("inf")
    per = max(1, n // repeats)
    for r in range(repeats):
        t0 = time.perf_counter()
        for i in range(r * per, (r + 1) * per):
            fn(i * 0.01)
        best = min(best, (time.perf_counter() - t0) / per)
    print(f"{label:<34s} {best * 1e6:7.2f} µs/msg")
    return best * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=20000)
    n = parser.parse_args().n
    rng = np.random.default_rng(0)
    m = len(MUSCLES)
    exc, act, frc = rng.random(m), rng.random(m), rng.random(m) * 1000
    q, qd = rng.random(len(JOINTS)), rng.random(len(JOINTS))
    tq = [rng.random(6) for _ in range(4)]
    xpos, xquat = rng.random((len(BODIES), 3)), rng.random((len(BODIES), 4))
    fn, ft = rng.random(4), rng.random(4)
    mnames, jnames, bnames, cnames = tuple(MUSCLES), tuple(JOINTS), tuple(BODIES), tuple(CONTACTS)
    tnames = jnames[:6]

    buf = io.BytesIO()
    rec = Recorder(buf, run_metadata={"scenario": "bench"}, model_xml="<mujoco/>")
    total = [
        _time("Recorder.write_muscles (18)", n, lambda t: rec.write_muscles(t, mnames, exc, act, frc)),
        _time("Recorder.write_walker_state (9)", n, lambda t: rec.write_walker_state(
            t, 1.0, t, 0.9, 0.0, 1.0, jnames, q, qd)),
        _time("Recorder.write_emg (18)", n, lambda t: rec.write_emg(t, mnames, act)),
        _time("Recorder.write_torques (6)", n, lambda t: rec.write_torques(t, tnames, *tq)),
        _time("Recorder.write_contacts (4)", n, lambda t: rec.write_contacts(t, cnames, fn, ft)),
        _time("Recorder.write_transforms (8)", n, lambda t: rec.write_transforms(
            t, bnames, xpos, xquat)),
        _time("Recorder.write_ankle_exo", n, lambda t: rec.write_ankle_exo(
            t, 0.2, 0.2, False, 10.0, 2.0, 0.1)),
    ]
    t0 = time.perf_counter()
    rec.close()
    print(f"close: {1e3 * (time.perf_counter() - t0):.1f} ms, file {len(buf.getvalue()) / 1e6:.1f} MB")
    print(f"mean over topics: {np.mean(total):.2f} µs/msg")

    from mcap_protobuf.writer import Writer

    w = Writer(io.BytesIO())

    def ref(t: float) -> None:
        msg = schemas.MuscleState(time=t, names=mnames, excitation=exc, activation=act, force=frc)
        w.write_message("/walker/muscles", msg, log_time=int(t * 1e9), publish_time=int(t * 1e9))

    _time("mcap_protobuf Writer, MuscleState", n, ref)
    w.finish()


if __name__ == "__main__":
    main()
