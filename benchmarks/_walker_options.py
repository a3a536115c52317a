"""The options that the walker's robustness benchmarks share: processes, gait table, noise."""
from __future__ import annotations

import argparse

from esc_testbed.controllers.gait_params import GaitTable, load_table
from esc_testbed.scenarios.config import WalkerConfig

STEP_VARIABILITY_RAD = WalkerConfig().step_variability    # the scenarios' default


def add_walker_options(parser: argparse.ArgumentParser) -> None:
    """``--processes``, ``--table FILE.json`` (default: packaged) and ``--variability`` (rad)."""
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--table", default=None, help="gait table JSON (default: packaged)")
    parser.add_argument("--variability", type=float, default=STEP_VARIABILITY_RAD,
                        help="step_variability of every walk, rad (default %(default)s)")


def walker_table(args: argparse.Namespace) -> GaitTable:
    """The gait table that ``--table`` names, or the packaged one."""
    return load_table() if args.table is None else GaitTable.from_json(open(args.table).read())
