"""The top-down field as one browser tab sees it, drawn with viser.

Each tab (a viser client) gets its own scene: the field, the containment ring, the two herders
and the targets as flat discs (cylinders 1 cm high seen from above), and a fixed camera looking
straight down. ``FieldView.update`` moves the discs to a world state's positions; the caller
wraps the updates of one tick in ``client.atomic()`` and then ``client.flush()`` so the tick
goes out at once, as one message batch.

World axes are viser's x and y (z is up, towards the camera); positions in m.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from herding.config import TaskConfig

__all__ = ["CAMERA_FOV", "COLOURS", "FieldView", "camera_height"]

CAMERA_FOV = math.radians(8.0)
"""Vertical field of view of the fixed camera, rad: narrow, so the perspective looks flat."""
MARGIN = 1.08
"""The view shows the field with this much room around it (× its size)."""
COLOURS = {
    "field": (236, 236, 230),
    "wall": (60, 60, 60),
    "region": (40, 150, 60),
    "you": (30, 100, 220),
    "partner": (230, 120, 20),
    "target": (120, 120, 120),
    "target_inside": (40, 150, 60),
}
"""RGB colours: the person's own herder is blue, the partner orange, targets grey (green
while inside the region)."""
_DISC_HEIGHT = 0.01


def camera_height(config: TaskConfig, aspect: float) -> float:
    """Height of the camera above the field, m, at which the field (with a margin) fits a view
    of width/height ``aspect`` at ``CAMERA_FOV``."""
    half_tan = math.tan(CAMERA_FOV / 2)
    need_h = config.field_height * MARGIN / (2 * half_tan)
    need_w = config.field_width * MARGIN / (2 * half_tan * max(aspect, 0.1))
    return max(need_h, need_w)


def _ring(radius: float, cx: float, cy: float, n: int = 96) -> np.ndarray:
    """(n, 2, 3) line segments of a circle, m."""
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    pts = np.stack([cx + radius * np.cos(a), cy + radius * np.sin(a), np.full(n + 1, 0.002)], -1)
    return np.stack([pts[:-1], pts[1:]], 1)


class FieldView:
    """One tab's drawing of a world: built on creation, moved by ``update``."""

    def __init__(self, client: viser.ClientHandle, config: TaskConfig, seat: int | None,
                 aspect: float = 16 / 9) -> None:
        """seat: the herder the person in this tab drives (blue), or None for a viewer."""
        self.client = client
        self.config = config
        scene = client.scene
        scene.reset()
        scene.set_up_direction("+z")
        w, h = config.field_width, config.field_height
        scene.add_box("/field", color=COLOURS["field"], dimensions=(w, h, 0.002),
                      position=(0.0, 0.0, -0.002), cast_shadow=False, receive_shadow=False)
        corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
        walls = np.stack([corners, np.roll(corners, -1, 0)], 1)
        scene.add_line_segments(
            "/walls", np.concatenate([walls, np.full((4, 2, 1), 0.002)], -1),
            colors=COLOURS["wall"], thickness=0.008)
        scene.add_line_segments(
            "/region", _ring(config.region_radius, config.region_x, config.region_y),
            colors=COLOURS["region"], thickness=0.004)
        self.herders = [
            scene.add_cylinder(
                f"/herder{i}", radius=config.herder_diameter / 2, height=_DISC_HEIGHT,
                color=COLOURS["you" if i == seat else "partner"], cast_shadow=False,
                receive_shadow=False)
            for i in range(2)
        ]
        self.targets = [
            scene.add_cylinder(
                f"/target{i}", radius=config.target_diameter / 2, height=_DISC_HEIGHT,
                color=COLOURS["target"], cast_shadow=False, receive_shadow=False)
            for i in range(config.n_targets)
        ]
        self._inside = [False] * config.n_targets
        self.aim_camera(aspect)

    def aim_camera(self, aspect: float) -> float:
        """Point the tab's camera straight down at the field; returns its height, m."""
        height = camera_height(self.config, aspect)
        cam = self.client.camera
        cam.fov = CAMERA_FOV
        cam.up_direction = (0.0, 1.0, 0.0)
        cam.position = (0.0, 0.0, height)  # position before look_at: setting it moves look_at
        cam.look_at = (0.0, 0.0, 0.0)
        return height

    def update(self, herder_pos: np.ndarray, target_pos: np.ndarray,
               inside: np.ndarray) -> None:
        """Move the discs to herder_pos (2, 2) and target_pos (T, 2), m; colour by ``inside``
        (T,) bool. Call inside ``client.atomic()``."""
        z = _DISC_HEIGHT / 2
        for handle, (x, y) in zip(self.herders, herder_pos, strict=True):
            handle.position = (float(x), float(y), z)
        for i, (handle, (x, y)) in enumerate(zip(self.targets, target_pos, strict=True)):
            handle.position = (float(x), float(y), z)
            if bool(inside[i]) != self._inside[i]:
                self._inside[i] = bool(inside[i])
                handle.color = COLOURS["target_inside" if inside[i] else "target"]
