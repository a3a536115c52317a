"""Time the MCAP -> Rerun conversion of a 15-minute recording (issue 5: under 30 s on one core).

    .venv/bin/python benchmarks/bench_rerun_convert.py [--minutes 15] [--keep DIR]

Synthesises a recording with the project's Recorder at the rates of a real run (transforms
50 Hz, every walker stream 100 Hz, 18 muscles, ankle exo and ESC topics; see
`esc_testbed.logs.rerun_synth`), then times `convert()` to an .rrd: reading (the project
reader), building columns and sending them. One core: BLAS/Arrow thread pools are pinned to
one thread before NumPy and Rerun load; Rerun's own encoder threads still run beside it.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "ARROW_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

BUDGET_S = 30.0  # issue 5: a 15-minute recording converts in under 30 s on one core


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=15.0, help="recording length (default 15)")
    parser.add_argument("--keep", type=Path, default=None, help="write the .mcap and .rrd here and keep them")
    parser.add_argument("--one-cpu", action="store_true", help="pin this process to one CPU (Linux)")
    args = parser.parse_args(argv)
    if args.one_cpu and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    from esc_testbed.logs.reader import read_recording
    from esc_testbed.logs.rerun_bridge import convert
    from esc_testbed.logs.rerun_synth import synthesize

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        mcap, rrd = folder / "bench.mcap", folder / "bench.rrd"
        t0 = time.perf_counter()
        counts = synthesize(mcap, args.minutes * 60.0)
        t_synth = time.perf_counter() - t0
        t0 = time.perf_counter()
        read_recording(mcap)
        t_read = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = convert(mcap, rrd)
        t_convert = time.perf_counter() - t0
        size_mcap, size_rrd = mcap.stat().st_size, rrd.stat().st_size

    print(f"recording: {args.minutes:g} min, {sum(counts.values())} messages, {size_mcap / 1e6:.1f} MB "
          f"(synthesised in {t_synth:.1f} s)")
    print(f"  of which read_recording alone: {t_read:.2f} s")
    print(f"convert -> .rrd: {t_convert:.2f} s ({size_rrd / 1e6:.1f} MB); budget {BUDGET_S:.0f} s "
          f"for 15 min -> {'OK' if t_convert * 15.0 / args.minutes < BUDGET_S else 'OVER'}")
    for msg in result.messages:
        print(f"  note: {msg}")
    return 0 if t_convert * 15.0 / args.minutes < BUDGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
