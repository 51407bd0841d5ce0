"""Plots in place of rqt_plot and evo's plots: paths with covariance ellipses, pose and twist
over time, an evaluation figure. matplotlib, headless unless a window is asked for."""

from .figures import covariance_ellipses, plot_evaluation, plot_series, use_agg

__all__ = ["covariance_ellipses", "plot_evaluation", "plot_series", "use_agg"]
