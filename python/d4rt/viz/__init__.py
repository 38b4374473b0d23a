"""Pictures of a reconstruction: depth maps, track overlays, camera trajectories."""

from d4rt.viz.images import (
    color_range,
    colorize,
    draw_tracks,
    plot_trajectory,
    resize,
    side_by_side,
    with_colorbar,
    write_png,
)
from d4rt.viz.video import write_mp4

__all__ = ["color_range", "colorize", "draw_tracks", "plot_trajectory", "resize", "side_by_side", "with_colorbar",
           "write_mp4", "write_png"]
