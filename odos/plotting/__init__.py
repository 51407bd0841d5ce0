"""Plots in place of rqt_plot, view_frames and evo's plots: paths with covariance ellipses, pose
and twist over time, an evaluation figure, the TF tree. matplotlib, headless unless a window is
asked for."""

from .figures import (
    PlotError,
    covariance_ellipses,
    plot_calibration,
    plot_evaluation,
    plot_fields,
    plot_heading_fusion,
    plot_series,
    pyplot,
    use_agg,
)
from .frames import draw_frame_tree

__all__ = [
    "PlotError",
    "covariance_ellipses",
    "plot_calibration",
    "plot_evaluation",
    "plot_fields",
    "plot_heading_fusion",
    "plot_series",
    "pyplot",
    "use_agg",
    "draw_frame_tree",
]
