"""`esc-testbed` command line: run, list, info, view, report. A thin layer over scenarios/ and logs/.

Exit codes: 0 done, 1 the Rerun viewer could not be started, 2 bad input (one-line error, no
traceback), 3 the walker fell, 4 the simulation diverged, 130 interrupted (Ctrl-C), 143
terminated (SIGTERM).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from esc_testbed.logs.reader import RecordingError
from esc_testbed.scenarios.config import ScenarioError

VIEWER_ERROR = 1
USAGE_ERROR = 2


class UsageError(ValueError):
    """A user mistake reported as one line with exit code 2."""


class ViewerUnavailable(RuntimeError):
    """The Rerun viewer could not be started or reached: one line, exit code 1."""




def _writable_output(path: Path) -> Path:
    if path.suffix != ".mcap":
        raise UsageError(f"--out {path}: the recording must be a .mcap file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb"):
            pass
    except OSError as error:
        raise UsageError(f"--out {path}: cannot write: {error.strerror}") from None
    return path


def _run(args: argparse.Namespace) -> int:
    from esc_testbed.scenarios.config import load_scenario
    from esc_testbed.scenarios.runner import LiveViewUnavailable, default_output, run_scenario

    overrides = list(args.set or [])
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    scenario, text = load_scenario(args.scenario, overrides)
    output = _writable_output(Path(args.out) if args.out else default_output(scenario))
    _warn_outside_walked_range(scenario)
    try:
        result = run_scenario(scenario, text, output, rerun=args.rerun)
    except LiveViewUnavailable as error:
        raise ViewerUnavailable(str(error)) from None
    print(f"{scenario.name}: {result.message} after {result.sim_time_s:.2f} s simulated "
          f"({result.real_time_factor:.1f}x real time) -> {output}", file=sys.stderr)
    if not args.quiet:
        from esc_testbed.logs.reader import read_recording
        from esc_testbed.logs.summary import SUMMARY_TOPICS, format_summary, summarize
        print(format_summary(summarize(read_recording(output, topics=SUMMARY_TOPICS))))
    return result.stop_reason.value


def _warn_outside_walked_range(scenario) -> None:
    """One line on stderr per speed segment outside the range the walking controller is measured
    to walk, and one for a device worn at more step variability than it was walked with: the run
    goes ahead (the scenario is valid), but the walker may fall."""
    from esc_testbed.controllers.walking import (DEVICE_WALKED_STEP_VARIABILITY_RAD,
                                                 WALKED_SPEED_RANGE_M_S)
    variability = scenario.walker.step_variability
    if scenario.device.kind != "none" and variability > DEVICE_WALKED_STEP_VARIABILITY_RAD:
        print(f"esc-testbed run: warning: walker.step_variability = {variability:g} rad with "
              f"device.kind = {scenario.device.kind!r} is above "
              f"{DEVICE_WALKED_STEP_VARIABILITY_RAD:g} rad, the most the walker is tested with a "
              "device; the walker may fall (models/ankle_exo/TUNING_LOG.md, \"Foot-placement "
              "noise above the default\")", file=sys.stderr)
    low, high = WALKED_SPEED_RANGE_M_S
    for index, segment in enumerate(scenario.speed):
        if not low <= segment.speed <= high:
            print(f"esc-testbed run: warning: speed.{index}.speed = {segment.speed:g} m/s is outside "
                  f"{low:g}-{high:g} m/s, the speeds the walking controller is tested on; the walker "
                  "may fall (models/walker/TUNING_LOG.md, \"Above the table\")", file=sys.stderr)


def _list(args: argparse.Namespace) -> int:
    from esc_testbed.scenarios.config import builtin_scenarios, load_scenario

    for name in sorted(builtin_scenarios()):
        scenario, _ = load_scenario(name)
        length = "sweep" if scenario.baseline else f"{scenario.duration_s:.0f} s"
        print(f"{name:<18} {length:>7}  {scenario.description}")
    return 0


def _non_negative_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds >= 0")
    return value


def _info(args: argparse.Namespace) -> int:
    from esc_testbed.logs.gait_check import CHECK_SETTLE_S, check_summary, format_checks
    from esc_testbed.logs.reader import read_recording
    from esc_testbed.logs.summary import SUMMARY_TOPICS, format_summary, summarize

    settle_s = args.settle if args.settle is not None else CHECK_SETTLE_S if args.check else 0.0
    summary = summarize(read_recording(args.recording, topics=SUMMARY_TOPICS), settle_s=settle_s)
    if args.check:
        checks = check_summary(summary)
        if args.json:
            summary["checks"] = checks
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    else:
        print(format_summary(summary))
        if args.check:
            print(format_checks(checks, settle_s))
    return 0


def _view(args: argparse.Namespace) -> int:
    from esc_testbed.logs.rerun_bridge import view

    return view(args.recording, args.rrd)


def _report(args: argparse.Namespace) -> int:
    from esc_testbed.logs.report import ReportError, report_main

    try:
        return report_main(args.recordings, args.out)
    except ReportError as error:
        raise UsageError(str(error)) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="esc-testbed", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    run = commands.add_parser("run", help="simulate a scenario headless and record it to MCAP")
    run.add_argument("scenario", help="built-in scenario name (see `list`) or a TOML file")
    run.add_argument("--out", help="recording path (default runs/<scenario>-<time>.mcap)")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a scenario key, e.g. --set speed.1.speed=1.4 (repeatable)")
    run.add_argument("--rerun", nargs="?", const="spawn", metavar="URL",
                     help="also stream live to Rerun: spawn a viewer on 127.0.0.1, or give a viewer's URL")
    run.add_argument("--quiet", action="store_true", help="do not print the summary")
    run.set_defaults(handler=_run)

    listing = commands.add_parser("list", help="list the built-in scenarios")
    listing.set_defaults(handler=_list)

    info = commands.add_parser("info", help="gait and run summary of a recording, per speed segment")
    info.add_argument("recording")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.add_argument("--settle", type=_non_negative_seconds, default=None, metavar="SECONDS",
                      help="leave out gait measures from the first SECONDS of each segment "
                           "(default 0; with --check 10: issue 2 measures from 10 s after each "
                           "change)")
    info.add_argument("--check", action="store_true",
                      help="also check each constant-speed segment against issue 2's normative "
                           "gait bands (logs/gait_check.py)")
    info.set_defaults(handler=_info)

    view = commands.add_parser("view", help="open a recording in the Rerun viewer")
    view.add_argument("recording")
    view.add_argument("--rrd", help="write a Rerun .rrd file instead of opening the viewer")
    view.set_defaults(handler=_view)

    report = commands.add_parser("report", help="ankle-exo figures and tables (paper 000) from recordings")
    report.add_argument("recordings", nargs="+", help="baseline and/or ESC recordings")
    report.add_argument("--out", help="output folder (default <first recording>_report/)")
    report.set_defaults(handler=_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except (ScenarioError, RecordingError, UsageError) as error:
        print(f"esc-testbed {args.command}: {error}", file=sys.stderr)
        return USAGE_ERROR
    except ViewerUnavailable as error:
        print(f"esc-testbed {args.command}: {error}", file=sys.stderr)
        return VIEWER_ERROR
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # stdout's reader left early (`esc-testbed info RUN.mcap | head`): no traceback, and
        # stdout goes to devnull so the interpreter's last flush does not raise again (Python's
        # `signal` docs, "Note on SIGPIPE")
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
