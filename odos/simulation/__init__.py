"""A kinematic Puzzlebot: what its encoders report and where it really is. Pure (no clock, no
middleware): the encoder_bridge service steps it in real time, tests and benchmarks offline."""

from .parameters import SimulationParameters
from .puzzlebot import (
    PATHS,
    EncoderReading,
    PuzzlebotSim,
    circle_path,
    simulate_batch,
    simulate_log,
    square_path,
    umbmark_path,
)

__all__ = [
    "SimulationParameters",
    "PATHS",
    "EncoderReading",
    "PuzzlebotSim",
    "circle_path",
    "simulate_batch",
    "simulate_log",
    "square_path",
    "umbmark_path",
]
