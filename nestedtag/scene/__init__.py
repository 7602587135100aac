"""Synthetic scenes: the pad rendered at a pose, camera views, backgrounds, degradations.

Tests, datasets, the benchmarks and the simulator all draw their frames here.
"""

from .backgrounds import draw_clutter, water_background
from .degrade import degrade, motion_blur_kernel
from .render import LayerTruth, Rendered, layer_truth, render_pad, render_plane
from .views import look_at, random_view

__all__ = ["LayerTruth", "Rendered", "degrade", "draw_clutter", "layer_truth", "look_at", "motion_blur_kernel",
           "random_view", "render_pad", "render_plane", "water_background"]
