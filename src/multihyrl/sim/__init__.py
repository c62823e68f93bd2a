"""Closed-loop simulation (App. B.4): attacks on the observation, controllers, sample-and-hold."""

from ..types import COUNTED, OUTCOME_NAMES, Attack, Controller, EpisodeOutcome, Perceived
from .controllers import NoLogic, PolicyController
from .evaluate import Evaluation, evaluate, outcome_table
from .ics import circle, grid
from .ics import parse as parse_ics
from .noise import PAPER_NOISE, ConstantBias, FixedSignal, SquareWave, UniformNoise, as_signal, square_wave_sign, stack
from .simulate import Episodes, Motion, SimConfig, Trace, simulate

__all__ = ["PolicyController", "NoLogic", "Evaluation", "evaluate", "outcome_table", "circle",
           "grid", "parse_ics", "PAPER_NOISE", "Attack", "Controller", "ConstantBias", "SquareWave", "UniformNoise",
           "FixedSignal", "as_signal",
           "square_wave_sign", "stack", "COUNTED", "OUTCOME_NAMES", "EpisodeOutcome", "Perceived", "SimConfig",
           "simulate", "Episodes", "Motion", "Trace"]
