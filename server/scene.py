"""The top-down field as one browser tab sees it, drawn with viser.

Each tab (a viser client) gets its own scene: the field, the containment ring, the two herders
and the targets as flat discs, and a dark ring under each marked herder (the person's own, or,
for the experimenter, every herder a person drives), all instances of one batched mesh (so that
one message moves them all), and a fixed camera looking straight down. ``FieldView.update``
moves the discs to a world state's positions; the caller wraps the updates of one tick in
``client.atomic()`` and then ``client.flush()`` so the tick goes out at once, as one message
batch.

The camera shows the whole field between a band at the top of the view (``TOP_BAND``, for the
heads-up display) and a band at the bottom (``BOTTOM_BAND``, for the page's messages), so that
neither ever covers the field. Colours are the Okabe–Ito palette's, told apart by people with
any common colour-vision deficiency; the marked herders also differ by their ring.

World axes are viser's x and y (z is up, towards the camera); positions in m.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from herding.config import TaskConfig

__all__ = ["BOTTOM_BAND", "CAMERA_FOV", "COLOURS", "TOP_BAND", "FieldView", "camera_centre_y",
           "camera_height"]

CAMERA_FOV = math.radians(8.0)
"""Vertical field of view of the fixed camera, rad: narrow, so the perspective looks flat."""
MARGIN = 1.08
"""The view shows the field with this much room around it (× its size)."""
TOP_BAND = 0.10
"""Fraction of the view's height kept free of the field at the top (the heads-up display)."""
BOTTOM_BAND = 0.26
"""Fraction of the view's height kept free of the field at the bottom (the message panel)."""
COLOURS = {
    "field": (238, 238, 232),
    "wall": (40, 40, 40),
    "region": (0, 158, 115),
    "you": (0, 114, 178),
    "partner": (230, 159, 0),
    "ring": (0, 0, 0),
    "target": (128, 128, 128),
    "target_inside": (0, 158, 115),
}
"""RGB colours (Okabe–Ito): the marked herder is blue with a black ring, the other orange,
targets grey (bluish green while inside the region, the region's colour)."""
RING_SCALE = 1.7
"""A marked herder's ring: a dark disc this many times its radius, under it."""
_DISC_Z = 0.004
"""Height of the discs above the field, m (the field's surface is at 0)."""


def camera_height(config: TaskConfig, aspect: float) -> float:
    """Height of the camera above the field, m, at which the field (with a margin) fits a view
    of width/height ``aspect`` at ``CAMERA_FOV``."""
    half_tan = math.tan(CAMERA_FOV / 2)
    need_h = config.field_height * MARGIN / (2 * half_tan * (1 - TOP_BAND - BOTTOM_BAND))
    need_w = config.field_width * MARGIN / (2 * half_tan * max(aspect, 0.1))
    return max(need_h, need_w)


def camera_centre_y(height: float) -> float:
    """The camera's y, m, at ``height`` m above the field: the field's centre shows midway
    between the two bands, not at the middle of the view."""
    visible = 2 * height * math.tan(CAMERA_FOV / 2)
    return -(0.5 - (TOP_BAND + (1 - TOP_BAND - BOTTOM_BAND) / 2)) * visible


def _disc(segments: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat disc of radius 1 facing +z: (V, 3) vertices and (F, 3) triangles."""
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    rim = np.stack([np.cos(a), np.sin(a), np.zeros(segments)], -1)
    vertices = np.concatenate([np.zeros((1, 3)), rim], 0).astype(np.float32)
    i = np.arange(segments)
    faces = np.stack([np.zeros(segments, int), 1 + i, 1 + (i + 1) % segments], -1)
    return vertices, faces.astype(np.uint32)


def _ring(radius: float, cx: float, cy: float, n: int = 96) -> np.ndarray:
    """(n, 2, 3) line segments of a circle, m."""
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    pts = np.stack([cx + radius * np.cos(a), cy + radius * np.sin(a), np.full(n + 1, 0.002)], -1)
    return np.stack([pts[:-1], pts[1:]], 1)


class FieldView:
    """One tab's drawing of a world: built on creation, moved by ``update``."""

    def __init__(self, client: viser.ClientHandle, config: TaskConfig,
                 marked: tuple[int, ...], aspect: float = 16 / 9) -> None:
        """marked: the herders drawn blue with a ring (the person's own; for a viewer, those
        people drive); the others are orange."""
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
        # All discs are instances of one flat mesh: one message moves them all each tick.
        self.marked = list(marked)
        n = len(marked) + 2 + config.n_targets
        radii = np.array([config.herder_diameter / 2 * RING_SCALE] * len(marked)
                         + [config.herder_diameter / 2] * 2
                         + [config.target_diameter / 2] * config.n_targets)
        self._colours = np.array(
            [COLOURS["ring"]] * len(marked)
            + [COLOURS["you" if i in marked else "partner"] for i in range(2)]
            + [COLOURS["target"]] * config.n_targets, dtype=np.uint8)
        self._inside = np.zeros(config.n_targets, dtype=bool)
        vertices, faces = _disc(48)
        self.discs = scene.add_batched_meshes_simple(
            "/discs", vertices, faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
            batched_positions=np.zeros((n, 3)),
            batched_scales=np.stack([radii, radii, np.ones(n)], -1),
            batched_colors=self._colours, lod="off", material="toon3", cast_shadow=False,
            receive_shadow=False)
        self.aim_camera(aspect)

    def aim_camera(self, aspect: float) -> float:
        """Point the tab's camera straight down at the field; returns its height, m."""
        height = camera_height(self.config, aspect)
        y = camera_centre_y(height)
        cam = self.client.camera
        cam.fov = CAMERA_FOV
        cam.up_direction = (0.0, 1.0, 0.0)
        cam.position = (0.0, y, height)  # position before look_at: setting it moves look_at
        cam.look_at = (0.0, y, 0.0)
        return height

    def update(self, herder_pos: np.ndarray, target_pos: np.ndarray,
               inside: np.ndarray) -> None:
        """Move the discs to herder_pos (2, 2) and target_pos (T, 2), m; colour by ``inside``
        (T,) bool. Call inside ``client.atomic()``."""
        xy = np.concatenate([herder_pos[self.marked], herder_pos, target_pos], 0)
        z = np.full((xy.shape[0], 1), _DISC_Z)
        z[:len(self.marked)] = _DISC_Z / 2  # the rings lie under their herders
        self.discs.batched_positions = np.concatenate([xy, z], -1).astype(np.float32)
        if not np.array_equal(inside, self._inside):
            self._inside = np.array(inside, dtype=bool)
            self._colours[len(self.marked) + 2:] = np.where(self._inside[:, None],
                                                            COLOURS["target_inside"],
                                                            COLOURS["target"])
            self.discs.batched_colors = self._colours
