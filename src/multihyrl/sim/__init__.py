"""Closed-loop simulation (App. B.4): attacks on the observation, controllers, sample-and-hold."""

from .controllers import PolicyController
from .evaluate import Evaluation, evaluate, outcome_table, plot_evaluations
from .ics import circle, grid, parse as parse_ics
from .noise import PAPER_NOISE, Attack, ConstantBias, SquareWave, UniformNoise, square_wave_sign, stack
from .simulate import COUNTED, OUTCOME_NAMES, EpisodeOutcome, SimConfig, simulate

__all__ = ["PolicyController", "Evaluation", "evaluate", "outcome_table", "plot_evaluations", "circle", "grid",
           "parse_ics", "PAPER_NOISE", "Attack", "ConstantBias", "SquareWave", "UniformNoise", "square_wave_sign",
           "stack", "COUNTED", "OUTCOME_NAMES", "EpisodeOutcome", "SimConfig", "simulate"]
