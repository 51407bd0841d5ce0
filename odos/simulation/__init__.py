"""A kinematic Puzzlebot: what its encoders report and where it really is. Pure (no clock, no
middleware): the encoder_bridge service steps it in real time, tests and benchmarks offline."""

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

if TYPE_CHECKING:  # the names a type checker and a reader see; loaded on first use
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

__getattr__ = lazy_exports(
    __name__,
    {
        "SimulationParameters": "parameters",
        "PATHS": "puzzlebot",
        "EncoderReading": "puzzlebot",
        "PuzzlebotSim": "puzzlebot",
        "circle_path": "puzzlebot",
        "simulate_batch": "puzzlebot",
        "simulate_log": "puzzlebot",
        "square_path": "puzzlebot",
        "umbmark_path": "puzzlebot",
    },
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
