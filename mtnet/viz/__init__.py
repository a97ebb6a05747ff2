"""Visualisation: tactile maps (OpenCV for video frames, matplotlib for figures)."""

from mtnet.viz.tactile_map import (
    DEFAULT_CMAP,
    DEFAULT_MAX_FORCE,
    TactileLayout,
    TactileMapRenderer,
    abbreviate_sensor_names,
    cached_layout,
    colormap_lut,
    draw_tactile_map,
    finger_max_force,
    force_magnitude,
    put_text,
    render_tactile_map,
    sensor_max_force,
    taxel_layout,
)

__all__ = [
    "DEFAULT_CMAP",
    "DEFAULT_MAX_FORCE",
    "TactileLayout",
    "TactileMapRenderer",
    "abbreviate_sensor_names",
    "cached_layout",
    "colormap_lut",
    "draw_tactile_map",
    "finger_max_force",
    "force_magnitude",
    "put_text",
    "render_tactile_map",
    "sensor_max_force",
    "taxel_layout",
]
