"""Extremum seeking controllers and objective blocks, usable on any plant (no simulator here).

The three ESCs of the papers in ``shared/papers`` behind the ask/tell API of DESIGN.md §4.1:

- ``DiscreteESC`` — paper 000 (Kumar et al. 2020, ankle exoskeleton), eqs. (6)-(7).
- ``PerturbationESC`` — paper 001 (Kumar et al. 2020, knee-ankle prosthesis), eqs. (12)-(14).
- ``StateDitherESC`` — paper 002 (Tulsky et al., cable AFO), eqs. (2)-(3).

and the blocks that build their objectives (``objectives``). See ``esc/README.md``.
"""

from .discrete import DiscreteESC
from .objectives import (
    AmplitudeDetector,
    EmgAreaAggregator,
    JointObjective,
    RateLimiter,
    convex_sum,
    discomfort_barrier,
    emg_area,
    saturate,
)
from .perturbation import PerturbationESC
from .state_dither import StateDitherESC

__all__ = [
    "DiscreteESC",
    "PerturbationESC",
    "StateDitherESC",
    "AmplitudeDetector",
    "RateLimiter",
    "discomfort_barrier",
    "convex_sum",
    "JointObjective",
    "emg_area",
    "EmgAreaAggregator",
    "saturate",
]
