"""Figures (matplotlib, headless-safe). The rerun viewer, when present, is imported from its own module."""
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
]
