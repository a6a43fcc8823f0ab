"""Figures (matplotlib, headless-safe) and the rerun viewer's loggers (rerun itself is imported only when
a recording is opened)."""
from fejgraph.viz.plots import (
    figure_consistency,
    figure_grouped_bars,
    figure_nees_components,
    figure_trajectories,
    plot_grouped_bars_on_axes,
    plot_nees_on_axes,
    plot_series_on_axes,
    plot_trajectories_top_side,
    variant_style,
)
from fejgraph.viz.viewer import (
    RerunLogger,
    RerunOptions,
    RerunUnavailableError,
    load_results_run,
    log_aligned_run,
    log_live,
    log_results_dir,
    open_recording,
)

__all__ = [
    "figure_consistency",
    "figure_grouped_bars",
    "figure_nees_components",
    "figure_trajectories",
    "plot_grouped_bars_on_axes",
    "plot_nees_on_axes",
    "plot_series_on_axes",
    "plot_trajectories_top_side",
    "variant_style",
    "RerunLogger",
    "RerunOptions",
    "RerunUnavailableError",
    "load_results_run",
    "log_aligned_run",
    "log_live",
    "log_results_dir",
    "open_recording",
]
