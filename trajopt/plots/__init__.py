"""Figures of formations and closed-loop runs (paper Section V, Figs. 1-4), still and animated.

:mod:`trajopt.plots.static` draws the still figures (formations with body triads, the desired
formation aligned by similarity, time series); :mod:`trajopt.plots.animation` animates a run.
Every name is importable from ``trajopt.plots`` directly.
"""

from trajopt.plots.animation import (
    AnimationScene,
    FormationAnimation,
    animate,
    animation_path,
    animation_scene,
    frame_steps,
    save_animation,
)
from trajopt.plots.static import (
    DESIRED_COLOR,
    FINAL_COLOR,
    QUANTITIES,
    TRIAD_COLORS,
    apply_similarity,
    figure_formation,
    figure_timeseries,
    plot_formation,
    save_trajectory_figures,
    shape_residual,
    similarity_align,
)

__all__ = [
    "AnimationScene",
    "FormationAnimation",
    "animate",
    "animation_path",
    "animation_scene",
    "frame_steps",
    "save_animation",
    "DESIRED_COLOR",
    "FINAL_COLOR",
    "QUANTITIES",
    "TRIAD_COLORS",
    "apply_similarity",
    "figure_formation",
    "figure_timeseries",
    "plot_formation",
    "save_trajectory_figures",
    "shape_residual",
    "similarity_align",
]
