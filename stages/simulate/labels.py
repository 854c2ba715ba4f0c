"""Expert condition labels (Table 12) derived from a frame's truth, thresholds from params.

The truth is the LiDAR's (:class:`stages.simulate.lidar.Truth`) plus the frame's mean luminance.
Each label is a short id; :data:`LABEL_TEXT` gives Table 12's wording.
"""
from __future__ import annotations

import math

from stages.params import LabelParams
from stages.simulate.lidar import Truth

LABEL_TEXT = {
    "object_left": "Object off to left side",
    "object_right": "Object off to right side",
    "clear": "Clear (when no obstacle is present and foreground is clear)",
    "dark": "Dark",
    "shadow": "Shadow",
    "building_close": "Building close",
    "barrier": "Barrier (for the jersey barrier/wall)",
    "obstacle_very_close": "Obstacle very close",
    "obstacle_close": "Obstacle close",
    "smooth_surface": "Smooth surface (this goes with the red objects)",
}
LABELS = tuple(LABEL_TEXT)


def luminance(image) -> float:
    """Mean Rec. 601 luma of an RGB uint8 image, in [0, 1]."""
    img = image.astype("float32")
    return float((0.299 * img[..., 0] + 0.587 * img[..., 1] + 0.114 * img[..., 2]).mean() / 255.0)


def expert_labels(t: Truth, lum: float, params: LabelParams) -> list[str]:
    """The Table 12 labels that hold for a frame with truth ``t`` and mean luminance ``lum``.

    - object_left / object_right: the nearest obstacle is within ``near_range`` and at least
      ``side_bearing_deg`` off the heading, to that side;
    - clear: no return within ``clear_range``;
    - dark: ``lum`` < ``dark_luminance``;
    - shadow: the face of the nearest obstacle within ``shadow_range`` is turned from the sun
      (cos < ``shadow_cos``), so the camera sees its shaded side;
    - building_close / barrier / smooth_surface: a return of that kind (jersey barrier or wall for
      barrier) within its range;
    - obstacle_very_close: nearest < ``very_close_range``; obstacle_close: in
      [``very_close_range``, ``close_range``).
    """
    out: list[str] = []
    near = t.kind != "none"
    if near and t.range < params.near_range and abs(t.bearing_deg) >= params.side_bearing_deg:
        out.append("object_left" if t.bearing_deg > 0 else "object_right")
    if not near or t.range >= params.clear_range:
        out.append("clear")
    if lum < params.dark_luminance:
        out.append("dark")
    if near and t.range < params.shadow_range and not math.isnan(t.sun_cos) and t.sun_cos < params.shadow_cos:
        out.append("shadow")
    if t.kind_ranges.get("building", math.inf) < params.building_close_range:
        out.append("building_close")
    if min(t.kind_ranges.get("jersey_barrier", math.inf), t.kind_ranges.get("wall", math.inf)) < params.barrier_range:
        out.append("barrier")
    if near and t.range < params.very_close_range:
        out.append("obstacle_very_close")
    elif near and t.range < params.close_range:
        out.append("obstacle_close")
    if t.smooth_range < params.smooth_range:
        out.append("smooth_surface")
    return out
