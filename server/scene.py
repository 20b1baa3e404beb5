"""The top-down field as one browser tab sees it, drawn with viser.

Each tab (a viser client) gets its own scene: the field, the containment ring, the two herders
and the targets as flat discs, and a dark ring under each marked herder (the person's own, or,
for the experimenter, every herder a person drives), all instances of one batched mesh (so that
one message moves them all), and a fixed camera looking straight down. viser draws the scene;
a live trial's frames do not go through viser's own message machinery (its per-message
bookkeeping, its event loop and its websocket to the relay cost a worker a third of its time,
issue 25): ``FieldView.frame`` writes each frame's update of the discs as viser would send it
(``server.viser_wire``), and the relay sends it straight to the tab (``server.relay``).

The camera shows the whole field between a band at the top of the view (``TOP_BAND``, for the
heads-up display) and a band at the bottom (``BOTTOM_BAND``, for the page's messages), so that
neither ever covers the field. A view taller than wide (a phone held upright) shows the field
turned a quarter turn, its long side along the view's height, between narrower bands
(``PORTRAIT_BANDS``): the field as large as the screen allows (``fit``). Colours are the
Okabe–Ito palette's, told apart by people with any common colour-vision deficiency; the marked
herders also differ by their ring. ``COLOURS`` is the one declaration of them: the scene draws
them, and the pages name them by its words.

The colours show as declared, unlit: viser's client lights meshes and tone-maps everything it
draws (three.js ACES filmic, exposure 1), which turned the orange partner yellow and the grey
targets pale. So the scene turns off viser's default lights and environment map and lights
every surface alike with one ambient light of intensity π (a flat disc then shows its colour
as it is, whatever its normal), and each colour is sent as the value the tone mapping turns
into the declared one (``_untoned``; the batched discs' colours reach the shader as linear
values, the lines' as sRGB). The field is the view's own white background (its clear colour,
not tone-mapped): a lit surface cannot be drawn lighter than about 226 of 255 through the
tone mapping. ``tests/web/test_devices.py`` samples the drawn canvas.

World axes are viser's x and y (z is up, towards the camera); positions in m.
"""

from __future__ import annotations

import itertools
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import viser

from herding.config import TaskConfig
from herding.measures import inside as targets_inside
from herding.world import WorldState
from server.viser_wire import NodeUpdates

__all__ = ["BOTTOM_BAND", "CAMERA_FOV", "COLOURS", "PORTRAIT_BANDS", "RING_SCALE", "TOP_BAND",
           "Colour", "FieldView", "View", "camera_centre_y", "camera_height", "colour_words", "fit"]

CAMERA_FOV = math.radians(8.0)
"""Vertical field of view of the fixed camera, rad: narrow, so the perspective looks flat."""
MARGIN = 1.08
"""The view shows the field with this much room around it (× its size)."""
TOP_BAND = 0.10
"""Fraction of the view's height kept free of the field at the top (the heads-up display)."""
BOTTOM_BAND = 0.26
"""Fraction of the view's height kept free of the field at the bottom (the message panel)."""
PORTRAIT_BANDS = (0.11, 0.11)
"""(top, bottom) fractions of a portrait view's height kept free of the field: the display
takes more lines on a narrow screen; the panel covers the field only while no trial runs
(web/play.css), so the bottom band holds only the notices shown during a trial."""


@dataclass(frozen=True)
class Colour:
    """A colour of the scene: the word the pages and instructions call it, and its sRGB."""

    word: str
    rgb: tuple[int, int, int]


COLOURS = {
    "field": Colour("white", (255, 255, 255)),
    "wall": Colour("dark grey", (40, 40, 40)),
    "region": Colour("green", (0, 158, 115)),
    "you": Colour("blue", (0, 114, 178)),
    "partner": Colour("orange", (230, 159, 32)),
    "ring": Colour("black", (0, 0, 0)),
    "target": Colour("dark grey", (85, 85, 85)),
    "target_inside": Colour("green", (0, 158, 115)),
}
"""The scene's colours (Okabe–Ito): the marked herder blue with a black ring, the other
orange (Okabe–Ito's (230, 159, 0) with the blue that the client's tone mapping cannot take
out: it draws no purer orange), targets dark grey (contrast 8:1 on the white field) and green
(the region's colour) while inside the region. The pages' texts take the words from here
(``colour_words``)."""


def colour_words() -> dict[str, str]:
    """Each colour's word, by role (sent to the pages, which name the colours by them)."""
    return {role: c.word for role, c in COLOURS.items()}


RING_SCALE = 1.7
"""A marked herder's ring: a dark disc this many times its radius, under it."""
_DISC_Z = 0.004
"""Height of the discs above the field, m (the field's surface is at 0)."""
_DRAWS = itertools.count()
"""Numbers the drawings (``FieldView.name``)."""


@dataclass(frozen=True)
class View:
    """Where a tab's camera looks from, for a view of a given shape."""

    height: float
    """Above the field, m."""
    up: tuple[float, float]
    """The world direction shown up the view: +y, or −x for a field turned a quarter turn."""
    centre: tuple[float, float]
    """The world point at the view's centre, m (the field's centre shows midway between the
    bands, not at the middle of the view)."""

    @property
    def turned(self) -> bool:
        """Whether the field's long side runs along the view's height."""
        return self.up != (0.0, 1.0)


def fit(config: TaskConfig, aspect: float) -> View:
    """The camera at which the field (with a margin) fits a view of width/height ``aspect``
    at ``CAMERA_FOV`` between its bands, as large as it can: a portrait view (aspect < 1)
    turns a wide field a quarter turn and keeps the narrower ``PORTRAIT_BANDS``."""
    portrait = aspect < 1
    turned = portrait and config.field_width > config.field_height
    across, along = ((config.field_height, config.field_width) if turned
                     else (config.field_width, config.field_height))
    top, bottom = PORTRAIT_BANDS if portrait else (TOP_BAND, BOTTOM_BAND)
    half_tan = math.tan(CAMERA_FOV / 2)
    need_h = along * MARGIN / (2 * half_tan * (1 - top - bottom))
    need_w = across * MARGIN / (2 * half_tan * max(aspect, 0.1))
    height = max(need_h, need_w)
    up = (-1.0, 0.0) if turned else (0.0, 1.0)
    offset = camera_centre_y(height, top, bottom)
    return View(height, up, (offset * up[0] + 0.0, offset * up[1] + 0.0))


def camera_height(config: TaskConfig, aspect: float) -> float:
    """Height of the camera above the field, m, at which the field fits a view of
    width/height ``aspect`` (``fit``)."""
    return fit(config, aspect).height


def camera_centre_y(height: float, top: float = TOP_BAND, bottom: float = BOTTOM_BAND,
                    ) -> float:
    """Where the camera looks from ``height`` m above the field, m along the view's up
    direction from the field's centre (world y for a field not turned): the field's centre
    shows midway between the bands ``top`` and ``bottom``, not at the middle of the view."""
    visible = 2 * height * math.tan(CAMERA_FOV / 2)
    return -(0.5 - (top + (1 - top - bottom) / 2)) * visible


_ACES_IN = np.array([[0.59719, 0.35458, 0.04823], [0.07600, 0.90834, 0.01566],
                     [0.02840, 0.13383, 0.83777]])
_ACES_OUT = np.array([[1.60475, -0.53108, -0.07367], [-0.10208, 1.10813, -0.00605],
                      [-0.00327, -0.07276, 1.07602]])
"""three.js's ACES filmic tone mapping's input and output matrices (viser's client renders
with it, at exposure 1)."""


def _linear(rgb: tuple[int, int, int]) -> np.ndarray:
    """sRGB 0–255 → linear 0–1."""
    c = np.asarray(rgb, dtype=float) / 255
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _srgb(linear: np.ndarray) -> tuple[int, int, int]:
    """Linear 0–1 → sRGB 0–255 (clipped)."""
    c = np.clip(linear, 0.0, 1.0)
    s = np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)
    r, g, b = (round(float(x)) for x in 255 * s)
    return r, g, b


def _untoned(rgb: tuple[int, int, int]) -> np.ndarray:
    """The linear colour that the client's tone mapping turns into ``rgb``: ACES's fit
    ``(v(v + a) − b) / (v(c v + d) + e)`` solved for v, the matrices inverted (clipped at 0:
    a colour the tone mapping cannot reach comes out as near as it can)."""
    y = np.linalg.solve(_ACES_OUT, _linear(rgb))
    a, b = 0.983729 * y - 1, 0.432951 * y - 0.0245786
    c = 0.238081 * y + 0.000090537
    v = (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)
    return np.maximum(0.6 * np.linalg.solve(_ACES_IN, v), 0.0)


def _flat(role: str) -> tuple[int, int, int]:
    """The sRGB colour to give an unlit line to show ``COLOURS[role]``."""
    return _srgb(_untoned(COLOURS[role].rgb))


def _instance(role: str) -> np.ndarray:
    """The uint8 colour to give a batched disc (read as linear, lit by the ambient light of
    intensity π: shown as it is) to show ``COLOURS[role]``."""
    return np.clip(np.round(255 * _untoned(COLOURS[role].rgb)), 0, 255).astype(np.uint8)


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
    """One tab's drawing of a world: built on creation, moved by the frames of ``frame``."""

    def __init__(self, client: viser.ClientHandle, config: TaskConfig,
                 marked: tuple[int, ...], aspect: float = 16 / 9, hidden: bool = False,
                 world: WorldState | None = None) -> None:
        """marked: the herders drawn blue with a ring (the person's own; for a viewer, those
        people drive); the others are orange. hidden: leave the marked herders and their rings
        out (drawn at scale 0): the page draws its own herder itself (a block's ``predict``).
        world: where the discs start (None: at the field's centre)."""
        self.client = client
        self.config = config
        scene = client.scene
        scene.reset()
        scene.set_up_direction("+z")
        # one ambient light, nothing else: every surface lit alike, as if unlit
        scene.configure_default_lights(enabled=False, cast_shadow=False)
        scene.configure_environment_map(None)
        scene.add_light_ambient("/light", intensity=math.pi)
        w, h = config.field_width, config.field_height  # the field: the white background
        corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
        walls = np.stack([corners, np.roll(corners, -1, 0)], 1)
        scene.add_line_segments(
            "/walls", np.concatenate([walls, np.full((4, 2, 1), 0.002)], -1),
            colors=_flat("wall"), thickness=0.008)
        scene.add_line_segments(
            "/region", _ring(config.region_radius, config.region_x, config.region_y),
            colors=_flat("region"), thickness=0.004)
        # All discs are instances of one flat mesh: one message moves them all each tick.
        self.marked = list(marked)
        n = len(marked) + 2 + config.n_targets
        radii = np.array([config.herder_diameter / 2 * RING_SCALE] * len(marked)
                         + [config.herder_diameter / 2] * 2
                         + [config.target_diameter / 2] * config.n_targets)
        if hidden:
            radii[:len(marked)] = 0.0
            radii[[len(marked) + i for i in marked]] = 0.0
        colours = np.array(
            [_instance("ring")] * len(marked)
            + [_instance("you" if i in marked else "partner") for i in range(2)]
            + [_instance("target")] * config.n_targets, dtype=np.uint8)
        self._fixed_colours = colours[:len(marked) + 2].tobytes()
        """The colours of the rings and herders (uint8 RGB each), the start of every frame's."""
        self._target_colours = (_instance("target").tobytes(),
                                _instance("target_inside").tobytes())
        """A target's colour outside the region and inside it (uint8 RGB)."""
        self._heights = [_DISC_Z / 2] * len(marked) + [_DISC_Z] * (2 + config.n_targets)
        """Each disc's height, m: the rings lie under their herders."""
        self._pack_positions = struct.Struct(f"<{3 * n}f").pack
        herders, targets = ((world.herder_pos[0], world.target_pos[0]) if world is not None
                            else (np.zeros((2, 2)), np.zeros((config.n_targets, 2))))
        positions, shown = self._discs(herders, targets,
                                       targets_inside(targets, config).tolist())
        start: dict[str, np.ndarray] = {
            "batched_positions": np.frombuffer(positions, np.float32).reshape(n, 3).copy(),
            "batched_colors": np.frombuffer(shown, np.uint8).reshape(n, 3).copy()}
        self.name = f"/discs-{next(_DRAWS)}"
        """The discs' node: a name of its own for each drawing, so that a frame for an
        earlier drawing's discs is never taken for this one's (``server.relay``)."""
        vertices, faces = _disc(48)
        scene.add_batched_meshes_simple(
            self.name, vertices, faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
            batched_positions=start["batched_positions"],
            batched_scales=np.stack([radii, radii, np.ones(n)], -1),
            batched_colors=start["batched_colors"], lod="off", material="standard",
            cast_shadow=False, receive_shadow=False)
        self._updates = NodeUpdates(self.name, str(client.client_id), start)
        self.aim_camera(aspect)

    def aim_camera(self, aspect: float) -> View:
        """Point the tab's camera straight down at the field, fitted to a view of
        width/height ``aspect`` (``fit``); returns where it looks from."""
        view = fit(self.config, aspect)
        (x, y), (ux, uy) = view.centre, view.up
        cam = self.client.camera
        cam.fov = CAMERA_FOV
        cam.up_direction = (ux, uy, 0.0)
        cam.position = (x, y, view.height)  # position before look_at: setting it moves look_at
        cam.look_at = (x, y, 0.0)
        return view

    def _discs(self, herder_pos: np.ndarray, target_pos: np.ndarray,
               inside: Sequence[bool]) -> tuple[bytes, bytes]:
        """The discs' positions (x, y, z of each, float32, m) and colours (RGB of each, uint8)
        for herder_pos (2, 2) and target_pos (T, 2), m, with the targets ``inside`` (T,) bool
        coloured as inside: the two arrays' bytes, in the order of the node's instances
        (rings, herders, targets). Python floats and ``struct``, not numpy: on arrays of a few
        values each numpy call costs more than the work."""
        herders = herder_pos.tolist()
        xy = [herders[i] for i in self.marked] + herders + target_pos.tolist()
        values = [v for (x, y), z in zip(xy, self._heights, strict=True) for v in (x, y, z)]
        try:
            positions = self._pack_positions(*values)
        except OverflowError:  # beyond float32 (a world gone wrong): inf, as numpy writes it
            with np.errstate(over="ignore"):
                positions = np.array(values, np.float32).tobytes()
        colours = self._fixed_colours + b"".join([self._target_colours[bool(i)] for i in inside])
        return positions, colours

    def frame(self, herder_pos: np.ndarray, target_pos: np.ndarray,
              inside: Sequence[bool]) -> bytes:
        """The websocket message, in viser's own form (``server.viser_wire``), that moves the
        discs to herder_pos (2, 2) and target_pos (T, 2), m, coloured by ``inside`` (T,)
        bool: a live trial's frame, sent to the tab by the relay."""
        return self._updates.encode_buffers(self._discs(herder_pos, target_pos, inside))
