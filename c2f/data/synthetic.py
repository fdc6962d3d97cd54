"""Synthetic multi-scene pose data: a small ray-casting renderer that writes the 7-Scenes layout.

Why it exists: every test, notebook and the demo need posed images of several scenes of very
different scales (7-Scenes rooms of a few metres, Cambridge-like courtyards of tens of metres)
without downloading anything. The scenes are made of textured boxes and rendered by exact
per-pixel ray casting, so the images obey real projective geometry (parallax, occlusion) and a
pose regressor has something true to learn.

**World frame.** Metres, z up, the floor (or ground) at z = 0; a room's floor is centred on the
origin, an outdoor scene's open space too. **Camera frame** (OpenCV): x right, y down, z forward.
A pose is camera-to-world, ``[[R, t], [0, 0, 0, 1]]``, ``t`` the camera centre. The camera is a
pinhole with 7-Scenes' field of view: ``fx = fy = 585 / 640 · width`` (about 57° horizontally),
``cx = (width - 1) / 2``, ``cy = (height - 1) / 2``; pixel ``(u, v)`` (column, row) sees the ray
``R · K⁻¹ [u, v, 1]`` from ``t``.

**Scenes.** Each scene is a list of boxes (axis-aligned, or turned about the vertical axis),
possibly one "shell" box seen from inside (a room's walls, floor and ceiling). Outdoor scenes
have a ground slab and a sky (rays that hit nothing: no depth). Layouts, sizes and palettes
come from the seed; the kinds are in :data:`SCENE_KINDS`.

**Appearance is view-independent.** A face's colour is a procedural texture (plaster noise,
stripes, checkers, bricks, planks, tiles, dots, windows, book shelves, rings, posters) of its
own surface coordinates in metres, lit by a fixed directional light (Lambert + ambient) with
shadows from a per-scene shadow map and a corner darkening that depends only on the surface
point. So with photometric effects off, a surface point has the same colour in every frame.
Textures are box-filtered over the pixel's footprint on the surface (analytic anti-aliasing),
so distant stripes fade to their mean instead of shimmering.

**Cameras** walk like a hand-held camera: a smooth spline through random waypoints in the
free space (kept :attr:`WalkSpace.margin` away from walls and furniture), equal steps between
frames, the heading turning towards random look-at targets (at most ~5° per frame), small pitch
and roll, a slowly drifting height. Each scene has several such sequences; whole sequences are
held out for testing, as in 7-Scenes.

**Photometric effects** (``photometric=True``): per-sequence exposure and white balance, a slow
exposure drift over the sequence, vignetting, a slight lens blur and sensor noise. They are
seeded per frame, so they are deterministic too.

**Files** (the 7-Scenes layout, see :func:`render_dataset`): ``SCENE/seq-NN/frame-XXXXXX.color.png``
(8-bit RGB on disk), ``.depth.png`` (16-bit millimetres of z-depth, 65535 = no hit or beyond
65.534 m), ``.pose.txt`` (4×4 camera-to-world), ``TrainSplit.txt`` / ``TestSplit.txt`` per scene,
and at the root ``camera.json``, ``scenes.json``, ``synthetic.json`` (the settings) and the
labels ``train.csv`` / ``test.csv``, which are exactly what
:func:`c2f.data.sevenscenes.prepare_7scenes` makes of the folder.

**Determinism.** The same settings and seed give byte-identical files (with the same numpy and
OpenCV builds): all randomness comes from ``numpy.random.SeedSequence`` keyed by (seed, scene
index, sequence, frame), PNGs carry no time stamps, JSON is written with sorted keys. Scene
``i`` does not depend on how many scenes are rendered. :func:`ensure_rendered` keeps one render
per (preset, seed) in a cache folder (``$C2F_DATA_CACHE`` or ``<repository>/data/cache``).

Differences from the real 7-Scenes: depth is exact and registered to the colour image (the
Kinect's is noisy and from another viewpoint); images are small; scenes are boxes.
"""

from __future__ import annotations

import colorsys
import json
import math
import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from c2f.errors import C2FError

#: Bump when the renderer's output changes, so cached renders are redone.
RENDERER_VERSION = 3

#: Size presets. ``scenes`` lists scene kinds (see :data:`SCENE_KINDS`); scene ``i`` is named
#: ``<kind>_<letter i>``. ``test_sequences`` whole sequences per scene are held out for testing.
SYNTH_PRESETS: dict[str, dict] = {
    "tiny": {
        "scenes": ["office", "courtyard", "lounge", "hall"],
        "sequences": 3, "test_sequences": 1, "frames": 48, "frame_stride": 5,
        "width": 128, "height": 96, "photometric": True,
    },
    "small": {
        "scenes": ["office", "courtyard", "kitchen", "hall", "plaza"],
        "sequences": 4, "test_sequences": 1, "frames": 80, "frame_stride": 3,
        "width": 160, "height": 120, "photometric": True,
    },
    "bench": {
        "scenes": ["office", "courtyard", "kitchen", "plaza", "lounge", "street", "hall"],
        "sequences": 5, "test_sequences": 2, "frames": 120, "frame_stride": 2,
        "width": 160, "height": 120, "photometric": True,
    },
}

#: 7-Scenes' Kinect colour camera: fx = fy = 585 px at 640 px width.
FOCAL_PER_WIDTH = 585.0 / 640.0
#: Largest depth a 16-bit millimetre PNG can hold; 65535 marks "no depth".
INVALID_DEPTH = 65535
MANIFEST_FILE = "synthetic.json"
_PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 3]


# ---------------------------------------------------------------------------------------------
# Camera
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics; :meth:`rays` gives each pixel's direction with unit z (so a ray's
    parameter at a hit *is* the hit's z-depth)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def like_7scenes(width: int, height: int) -> "Camera":
        focal = FOCAL_PER_WIDTH * width
        return Camera(int(width), int(height), focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rays(self) -> np.ndarray:
        """(H·W)×3 camera-frame directions ``K⁻¹ [u, v, 1]``, row-major over the image."""
        v, u = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], -1).reshape(-1, 3)

    def as_json(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}


# ---------------------------------------------------------------------------------------------
# Hashing, noise and box-filtered primitives (all vectorised; float64 surface coordinates)
# ---------------------------------------------------------------------------------------------

def _hash01(ix, iy, seed) -> np.ndarray:
    """A well-mixed uniform value in [0, 1) for integer lattice points (uint32 arithmetic wraps)."""
    h = (np.asarray(ix, dtype=np.int64).astype(np.uint32) * np.uint32(0x8DA6B343)
         ^ np.asarray(iy, dtype=np.int64).astype(np.uint32) * np.uint32(0xD8163841)
         ^ np.asarray(seed, dtype=np.int64).astype(np.uint32) * np.uint32(0xCB1AB31F))
    h = h ^ (h >> np.uint32(13))
    h = h * np.uint32(0x5BD1E995)
    h = h ^ (h >> np.uint32(15))
    h = h * np.uint32(0x27D4EB2D)
    h = h ^ (h >> np.uint32(16))
    return h.astype(np.float64) / 4294967296.0


def _value_noise(x, y, seed) -> np.ndarray:
    """Smooth lattice noise in [0, 1] (bilinear between hashed corners, smoothstep weights)."""
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    ix, iy = x0.astype(np.int64), y0.astype(np.int64)
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a, b = _hash01(ix, iy, seed), _hash01(ix + 1, iy, seed)
    c, d = _hash01(ix, iy + 1, seed), _hash01(ix + 1, iy + 1, seed)
    return a + (b - a) * sx + (c - a) * sy + (a - b - c + d) * sx * sy


def _fbm(x, y, seed, footprint, octaves=3) -> np.ndarray:
    """Fractal noise in about [-1, 1]; ``footprint`` is the pixel size in units of the first
    octave's cell. Octaves whose cells are smaller than ~2 pixels fade to their mean (0), the
    cheap equivalent of filtering them."""
    total = np.zeros_like(x)
    amplitude, weight = 1.0, 0.0
    for octave in range(octaves):
        cell = 0.5 ** octave
        fade = np.clip((cell / np.maximum(footprint, 1e-9) - 1.0) / 2.0, 0.0, 1.0)
        scale = 2.0 ** octave
        total += amplitude * fade * (2.0 * _value_noise(x * scale, y * scale, seed + 101 * octave) - 1.0)
        weight += amplitude
        amplitude *= 0.5
    return total / weight


def _pulse(x, duty, width) -> np.ndarray:
    """Box-filtered periodic pulse: the fraction of ``[x - width/2, x + width/2]`` (in periods)
    where ``frac(x) < duty``. With ``width`` → 0 it is the sharp pulse; with ``width`` ≫ 1 it
    is ``duty``, the pulse's mean: the analytic anti-aliasing of stripes, checkers and joints."""
    width = np.maximum(width, 1e-6)

    def integral(z):
        whole = np.floor(z)
        return whole * duty + np.minimum(z - whole, duty)

    return (integral(x + width / 2) - integral(x - width / 2)) / width


def _mix(a, b, t) -> np.ndarray:
    return a + (b - a) * np.asarray(t)[..., None]


# ---------------------------------------------------------------------------------------------
# Textures. Each maps face coordinates (u, v) in metres, the pixel footprint w (metres),
# per-pixel parameters P (n×5: four pattern numbers and a "grime" amount), colours C (n×3×3)
# and seeds S (n,) to albedo (n×3).
# ---------------------------------------------------------------------------------------------

def _tex_plaster(u, v, w, P, C, S):
    """Two colours blended by fractal noise of cell P0 and contrast P1 (walls, stone, fabric, foliage)."""
    n = _fbm(u / P[:, 0], v / P[:, 0], S, w / P[:, 0], octaves=4)
    return _mix(C[:, 0], C[:, 1], np.clip(0.5 + P[:, 1] * n, 0, 1))


def _tex_stripes(u, v, w, P, C, S):
    """Stripes at angle P0 (radians), period P1, duty P2 (wallpaper, awnings, code on screens)."""
    s = (u * np.cos(P[:, 0]) + v * np.sin(P[:, 0])) / P[:, 1]
    return _mix(C[:, 0], C[:, 1], _pulse(s, P[:, 2], w / P[:, 1]))


def _tex_checker(u, v, w, P, C, S):
    """Checkerboard of P0 × P1 cells (floors). The box filter is separable, so the filtered
    XOR of two filtered square waves is exact."""
    fu, fv = _pulse(u / P[:, 0], 0.5, w / P[:, 0]), _pulse(v / P[:, 1], 0.5, w / P[:, 1])
    base = _mix(C[:, 0], C[:, 1], fu * (1 - fv) + (1 - fu) * fv)
    return base * (1 + 0.08 * _fbm(u / 0.7, v / 0.7, S, w / 0.7))[:, None]


def _tex_bricks(u, v, w, P, C, S):
    """Running-bond bricks P0 long, P1 high, mortar P2; each brick's shade from its own hash."""
    row = np.floor(v / P[:, 1])
    x = u / P[:, 0] + 0.5 * np.mod(row, 2)
    mortar_v = _pulse(v / P[:, 1], P[:, 2] / P[:, 1], w / P[:, 1])
    mortar_u = _pulse(x, P[:, 2] / P[:, 0], w / P[:, 0])
    mortar = 1 - (1 - mortar_u) * (1 - mortar_v)
    column = np.floor(x)
    brick = _mix(C[:, 0], C[:, 1], _hash01(column, row, S) * P[:, 3])
    brick = brick * (0.92 + 0.16 * _hash01(column, row, S + 7))[:, None]
    return _mix(brick, C[:, 2], mortar)


def _tex_planks(u, v, w, P, C, S):
    """Wooden planks P0 wide (across v) and P1 long (along u), seams P2, grain along u."""
    row = np.floor(v / P[:, 0])
    x = u / P[:, 1] + _hash01(row, 0, S)
    seam_v = _pulse(v / P[:, 0], P[:, 2] / P[:, 0], w / P[:, 0])
    seam_u = _pulse(x, P[:, 2] / P[:, 1], w / P[:, 1])
    seam = 1 - (1 - seam_v) * (1 - seam_u)
    plank = _mix(C[:, 0], C[:, 1], _hash01(np.floor(x), row, S))
    grain = _fbm(u / 0.9, v / 0.03, S + 3, w / 0.03, octaves=2)
    plank = plank * (1 + P[:, 3] * grain)[:, None]
    return _mix(plank, C[:, 2], seam)


def _tex_tiles(u, v, w, P, C, S):
    """Tiles or panels P0 × P1 with grout P2; each tile's colour between C0 and C1 by P3·hash."""
    iu, iv = np.floor(u / P[:, 0]), np.floor(v / P[:, 1])
    grout_u = _pulse(u / P[:, 0], P[:, 2] / P[:, 0], w / P[:, 0])
    grout_v = _pulse(v / P[:, 1], P[:, 2] / P[:, 1], w / P[:, 1])
    grout = 1 - (1 - grout_u) * (1 - grout_v)
    tile = _mix(C[:, 0], C[:, 1], _hash01(iu, iv, S) * P[:, 3])
    return _mix(tile, C[:, 2], grout)


def _tex_dots(u, v, w, P, C, S):
    """Jittered discs in cells of P0, radius P1·P0, present with probability P2 (fabric, rugs,
    foliage); disc edges are anti-aliased by the footprint."""
    cell = P[:, 0]
    iu, iv = np.floor(u / cell), np.floor(v / cell)
    radius = P[:, 1] * cell
    slack = np.maximum(cell - 2 * radius, 0)
    cu = (iu * cell) + radius + slack * _hash01(iu, iv, S + 1)
    cv = (iv * cell) + radius + slack * _hash01(iu, iv, S + 2)
    distance = np.hypot(u - cu, v - cv)
    present = _hash01(iu, iv, S + 3) < P[:, 2]
    cover = np.clip((radius - distance) / np.maximum(w, 1e-6) + 0.5, 0, 1) * present
    cover = np.where(w > cell, P[:, 2] * math.pi * P[:, 1] ** 2, cover)  # far away: the mean coverage
    disc = np.where((_hash01(iu, iv, S + 4) < 0.5)[:, None], C[:, 1], C[:, 2])
    return _mix(C[:, 0], disc, cover)


def _tex_windows(u, v, w, P, C, S):
    """A facade: a grid of windows every P0 metres along u and P1 up v, each P2 × P3 of its cell;
    glass C1 (some panes lighter), frames C2, wall C0 with noise."""
    wall = C[:, 0] * (1 + 0.12 * _fbm(u / 1.5, v / 1.5, S, w / 1.5))[:, None]
    x, y = u / P[:, 0], v / P[:, 1]
    outer = _pulse(x - (1 - P[:, 2]) / 2, P[:, 2], w / P[:, 0]) * _pulse(y - 0.3, P[:, 3], w / P[:, 1])
    frame_u, frame_v = 0.06 / P[:, 0], 0.06 / P[:, 1]
    inner = (_pulse(x - (1 - P[:, 2]) / 2 - frame_u, P[:, 2] - 2 * frame_u, w / P[:, 0])
             * _pulse(y - 0.3 - frame_v, P[:, 3] - 2 * frame_v, w / P[:, 1]))
    pane = C[:, 1] * (0.65 + 0.7 * _hash01(np.floor(x), np.floor(y), S))[:, None]
    out = _mix(wall, C[:, 2], outer)
    return _mix(out, pane, inner)


def _tex_books(u, v, w, P, C, S):
    """A book shelf: rows P0 high with boards P2 thick, books about P1 wide of varied colour and height."""
    row = np.floor(v / P[:, 0])
    in_row = v / P[:, 0] - row
    x = u / P[:, 1] + _hash01(row, 5, S)
    book = np.floor(x)
    height = 0.55 + 0.4 * _hash01(book, row, S + 1)
    spine = np.clip((height - in_row) * P[:, 0] / np.maximum(w, 1e-6) + 0.5, 0, 1)
    spine = spine * (1 - _pulse(x, 0.1, w / P[:, 1]))
    tint = _hash01(book, row, S + 2)
    colour = _mix(C[:, 0], C[:, 1], tint) * (0.6 + 0.6 * _hash01(book, row, S + 3))[:, None]
    shelf = _mix(C[:, 2] * 0.35, colour, spine)
    board = _pulse(v / P[:, 0], P[:, 2] / P[:, 0], w / P[:, 0])
    return _mix(shelf, C[:, 2], board)


def _tex_rings(u, v, w, P, C, S):
    """Concentric rings of period P2 around (P0, P1) (posters, rugs)."""
    r = np.hypot(u - P[:, 0], v - P[:, 1]) / P[:, 2]
    return _mix(C[:, 0], C[:, 1], _pulse(r, 0.5, w / P[:, 2]))


TEXTURES = {
    "plaster": _tex_plaster, "stripes": _tex_stripes, "checker": _tex_checker,
    "bricks": _tex_bricks, "planks": _tex_planks, "tiles": _tex_tiles, "dots": _tex_dots,
    "windows": _tex_windows, "books": _tex_books, "rings": _tex_rings,
}
_TEXTURE_NAMES = list(TEXTURES)


# ---------------------------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------------------------

FACES = {"-x": 0, "+x": 1, "-y": 2, "+y": 3, "bottom": 4, "top": 5}


@dataclass
class WalkSpace:
    """Where a handheld camera may go: inside ``lo``..``hi`` (x, y) shrunk by ``margin``, outside
    every obstacle footprint grown by ``margin``, at a height in ``heights``. ``step`` is the
    distance between frames; look-at targets lie in ``look_lo``..``look_hi`` (3-D) at least
    ``min_view`` away."""

    lo: np.ndarray
    hi: np.ndarray
    margin: float
    heights: tuple[float, float]
    step: float
    look_lo: np.ndarray
    look_hi: np.ndarray
    min_view: float
    obstacle_centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    obstacle_half: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    obstacle_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def is_free(self, xy, margin=None) -> np.ndarray:
        """Whether each point (K×2) is at least ``margin`` from the bounds and every obstacle."""
        margin = self.margin if margin is None else margin
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        free = np.all((xy >= self.lo + margin) & (xy <= self.hi - margin), axis=1)
        if len(self.obstacle_centre):
            rel = xy[:, None, :] - self.obstacle_centre[None]
            c, s = np.cos(self.obstacle_yaw)[None], np.sin(self.obstacle_yaw)[None]
            local = np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], -1)
            inside = np.all(np.abs(local) < self.obstacle_half[None] + margin, axis=-1)
            free &= ~np.any(inside, axis=1)
        return free

    @property
    def size(self) -> float:
        return float(np.max(self.hi - self.lo))


@dataclass
class Scene:
    """A renderable scene: boxes with per-face materials, decals, a light, maybe a sky.

    Boxes are stored as centre, half size and yaw (turn about +z). A box with ``inside`` set is
    seen from inside (a room's shell). Build one with :class:`SceneBuilder`.
    """

    name: str
    kind: str
    outdoor: bool
    centre: np.ndarray        # B×3
    half: np.ndarray          # B×3
    yaw: np.ndarray           # B
    inside: np.ndarray        # B bool
    casts_shadow: np.ndarray  # B bool
    face_material: np.ndarray  # B×6 material index
    uv_offset: np.ndarray     # B×6×2 texture offsets (metres), so equal materials do not repeat
    texture: np.ndarray       # M texture index into _TEXTURE_NAMES
    params: np.ndarray        # M×5
    colours: np.ndarray       # M×3×3
    material_seed: np.ndarray  # M
    decal_box: np.ndarray     # D
    decal_face: np.ndarray    # D
    decal_rect: np.ndarray    # D×4 (u0, v0, u1, v1) in face coordinates
    decal_material: np.ndarray  # D
    decal_border: np.ndarray  # D border width (metres)
    decal_border_colour: np.ndarray  # D×3
    light: np.ndarray         # unit vector towards the light
    light_colour: np.ndarray
    ambient: np.ndarray
    sky: tuple | None         # (horizon colour, zenith colour, cloud colour) or None
    walk: WalkSpace
    extent_lo: np.ndarray
    extent_hi: np.ndarray
    shadow_map: "ShadowMap | None" = None
    groups: list = field(default_factory=list)
    corners: np.ndarray = field(default=None)  # type: ignore[assignment]  # B×8×3

    def __post_init__(self):
        _prepare_geometry(self)

    @property
    def extent(self) -> np.ndarray:
        """Size (x, y, z) in metres of the modelled part (the ground slab excluded)."""
        return self.extent_hi - self.extent_lo

    def describe(self) -> dict:
        return {"name": self.name, "kind": self.kind, "outdoor": bool(self.outdoor),
                "extent_m": [round(float(e), 3) for e in self.extent],
                "bounds_m": [[round(float(x), 3) for x in self.extent_lo],
                             [round(float(x), 3) for x in self.extent_hi]],
                "walk_area_m": [round(float(x), 3) for x in (self.walk.hi - self.walk.lo)],
                "boxes": int(len(self.centre))}


def _rotate_z(points, angle) -> np.ndarray:
    """Rotate points (…×3) by ``angle`` about +z."""
    c, s = math.cos(angle), math.sin(angle)
    out = np.array(points, dtype=np.float64, copy=True)
    out[..., 0] = c * points[..., 0] - s * points[..., 1]
    out[..., 1] = s * points[..., 0] + c * points[..., 1]
    return out


def _prepare_geometry(scene: Scene) -> None:
    """Group boxes by yaw (rays are turned once per group, then slab-tested against all its
    boxes as axis-aligned ones) and list every box's corners for view-frustum culling."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    local = signs[None] * scene.half[:, None, :]
    corners = np.empty((len(scene.centre), 8, 3))
    for b in range(len(scene.centre)):
        corners[b] = _rotate_z(local[b], scene.yaw[b]) + scene.centre[b]
    scene.corners = corners
    scene.groups = []
    for yaw in sorted(set(float(y) for y in scene.yaw)):
        index = np.nonzero(scene.yaw == yaw)[0]
        centre = _rotate_z(scene.centre[index], -yaw)  # box centres in the group's turned frame
        scene.groups.append({
            "yaw": yaw, "index": index,
            "lo": (centre - scene.half[index]).astype(np.float32),
            "hi": (centre + scene.half[index]).astype(np.float32),
            "inside": scene.inside[index],
        })


class SceneBuilder:
    """Collects materials, boxes and decals, then :meth:`build` makes a :class:`Scene`.

    ``material(texture, colours, params)`` returns a material id; ``add_box(centre, size, ...)``
    takes one material for every face or a ``faces`` dict (names in :data:`FACES`) of
    overrides; ``add_decal`` pastes a rectangle of another material (a poster, a window, a
    door) onto one face of a box, in that face's coordinates (metres from the box's lower
    corner; on a wall, ``u`` runs along the wall and ``v`` up from the floor).
    """

    def __init__(self, name: str, kind: str, outdoor: bool, rng: np.random.Generator | None = None):
        self.name, self.kind, self.outdoor = name, kind, outdoor
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.boxes: list[dict] = []
        self.materials: list[tuple] = []
        self.decals: list[tuple] = []

    def material(self, texture: str, colours, params=(1.0, 0.5, 0.5, 0.5), grime: float = 0.06) -> int:
        colours = np.asarray(colours, dtype=np.float64).reshape(-1, 3)
        colours = np.concatenate([colours, np.repeat(colours[-1:], 3 - len(colours), 0)])[:3]
        params = list(params) + [1.0] * (4 - len(params))
        seed = int(self.rng.integers(0, 2**31 - 1))
        self.materials.append((_TEXTURE_NAMES.index(texture), params[:4] + [grime], colours, seed))
        return len(self.materials) - 1

    def add_box(self, centre, size, material: int, yaw: float = 0.0, faces: dict | None = None,
                casts_shadow: bool = True, obstacle: bool = True, inside: bool = False) -> int:
        face_material = [material] * 6
        for face, value in (faces or {}).items():
            face_material[FACES[face] if isinstance(face, str) else face] = value
        self.boxes.append({"centre": np.asarray(centre, dtype=np.float64),
                           "half": np.asarray(size, dtype=np.float64) / 2,
                           "yaw": float(yaw), "faces": face_material, "casts_shadow": casts_shadow and not inside,
                           "obstacle": obstacle and not inside, "inside": inside,
                           "uv_offset": self.rng.uniform(0, 20, (6, 2))})
        return len(self.boxes) - 1

    def add_decal(self, box: int, face: str, u0, v0, u1, v1, material: int, border: float = 0.0,
                  border_colour=(0.1, 0.1, 0.1)) -> None:
        self.decals.append((box, FACES[face], (u0, v0, u1, v1), material, border, border_colour))

    def build(self, walk: WalkSpace | None = None, light=(0.35, 0.5, 0.8), light_colour=(0.55, 0.53, 0.5),
              ambient=(0.5, 0.5, 0.52), sky=None, extent=None, shadow_resolution: int = 1536) -> Scene:
        """The scene; ``walk`` defaults to the extent's floor rectangle (0.3 m margin, 1.2-1.7 m
        high, 0.1 m steps); ``extent`` (lo, hi) defaults to the bounds of all boxes."""
        boxes = self.boxes
        centre = np.array([b["centre"] for b in boxes]).reshape(-1, 3)
        half = np.array([b["half"] for b in boxes]).reshape(-1, 3)
        yaw = np.array([b["yaw"] for b in boxes], dtype=np.float64)
        if extent is None:
            c, s_ = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
            reach = np.stack([c * half[:, 0] + s_ * half[:, 1], s_ * half[:, 0] + c * half[:, 1], half[:, 2]], 1)
            extent = (np.min(centre - reach, axis=0), np.max(centre + reach, axis=0))
        if walk is None:
            lo, hi = np.asarray(extent[0], dtype=np.float64), np.asarray(extent[1], dtype=np.float64)
            walk = WalkSpace(lo=lo[:2].copy(), hi=hi[:2].copy(), margin=0.3, heights=(1.2, 1.7), step=0.1,
                             look_lo=lo.copy(), look_hi=hi.copy(), min_view=1.0)
        obstacles = [b for b in boxes if b["obstacle"] and b["centre"][2] - b["half"][2] < 2.0]
        walk.obstacle_centre = np.array([b["centre"][:2] for b in obstacles]).reshape(-1, 2)
        walk.obstacle_half = np.array([b["half"][:2] for b in obstacles]).reshape(-1, 2)
        walk.obstacle_yaw = np.array([b["yaw"] for b in obstacles], dtype=np.float64)
        light = np.asarray(light, dtype=np.float64)
        light = light / np.linalg.norm(light)
        empty_int = np.zeros(0, dtype=np.int64)
        scene = Scene(
            name=self.name, kind=self.kind, outdoor=self.outdoor, centre=centre, half=half, yaw=yaw,
            inside=np.array([b["inside"] for b in boxes], dtype=bool),
            casts_shadow=np.array([b["casts_shadow"] for b in boxes], dtype=bool),
            face_material=np.array([b["faces"] for b in boxes], dtype=np.int64).reshape(-1, 6),
            uv_offset=np.array([b["uv_offset"] for b in boxes]).reshape(-1, 6, 2),
            texture=np.array([m[0] for m in self.materials], dtype=np.int64),
            params=np.array([m[1] for m in self.materials], dtype=np.float64).reshape(-1, 5),
            colours=np.array([m[2] for m in self.materials], dtype=np.float64).reshape(-1, 3, 3),
            material_seed=np.array([m[3] for m in self.materials], dtype=np.int64),
            decal_box=np.array([d[0] for d in self.decals], dtype=np.int64) if self.decals else empty_int,
            decal_face=np.array([d[1] for d in self.decals], dtype=np.int64) if self.decals else empty_int,
            decal_rect=np.array([d[2] for d in self.decals], dtype=np.float64).reshape(-1, 4),
            decal_material=np.array([d[3] for d in self.decals], dtype=np.int64) if self.decals else empty_int,
            decal_border=np.array([d[4] for d in self.decals], dtype=np.float64),
            decal_border_colour=np.array([d[5] for d in self.decals], dtype=np.float64).reshape(-1, 3),
            light=light, light_colour=np.asarray(light_colour, dtype=np.float64),
            ambient=np.asarray(ambient, dtype=np.float64), sky=sky, walk=walk,
            extent_lo=np.asarray(extent[0], dtype=np.float64), extent_hi=np.asarray(extent[1], dtype=np.float64),
        )
        scene.shadow_map = ShadowMap.build(scene, shadow_resolution) if np.any(scene.casts_shadow) else None
        return scene


# ---------------------------------------------------------------------------------------------
# Ray casting
# ---------------------------------------------------------------------------------------------

def _safe_inverse(d: np.ndarray) -> np.ndarray:
    """1/d with zero components replaced by a huge finite value (so slab tests never see 0·∞)."""
    tiny = np.float32(1e-20) if d.dtype == np.float32 else 1e-300
    return 1.0 / np.where(np.abs(d) < tiny, np.where(d < 0, -tiny, tiny), d)


def _slab(origin_minus_lo, origin_minus_hi, inverse, inside):
    """Visible-hit ray parameters against boxes (the slab test). ``origin_minus_*`` are
    (lo - o) and (hi - o), shape (B, 3) for a shared origin or (N, B, 3); ``inverse`` is 1/d,
    (N, 3). Returns (N, B): the entry parameter for an ordinary box, the exit for a box seen
    from inside, ``inf`` where the ray misses. Axis by axis with elementwise operations:
    reducing over a length-3 axis is several times slower in numpy."""
    near = far = None
    for axis in range(3):
        scale = inverse[:, axis, None]
        t1 = origin_minus_lo[..., axis] * scale
        t2 = origin_minus_hi[..., axis] * scale
        axis_near, axis_far = np.minimum(t1, t2), np.maximum(t1, t2)
        near = axis_near if near is None else np.maximum(near, axis_near)
        far = axis_far if far is None else np.minimum(far, axis_far)
    hit = np.where(inside[None, :], far, near)
    valid = (near <= far) & (hit > 1e-4)
    return np.where(valid, hit, np.float32(np.inf))


def _nearest_hit(scene: Scene, origin: np.ndarray, directions: np.ndarray, keep: np.ndarray | None = None):
    """Nearest visible box along each ray from one ``origin``: (parameter, box index or -1)."""
    n = len(directions)
    best_t = np.full(n, np.inf, dtype=np.float32)
    best_box = np.full(n, -1, dtype=np.int64)
    for group in scene.groups:
        select = np.ones(len(group["index"]), dtype=bool) if keep is None else keep[group["index"]]
        if not np.any(select):
            continue
        index = group["index"][select]
        o = _rotate_z(origin[None], -group["yaw"])[0].astype(np.float32)
        d = _rotate_z(directions, -group["yaw"]).astype(np.float32)
        inverse = _safe_inverse(d)
        lo, hi = group["lo"][select] - o, group["hi"][select] - o
        inside = group["inside"][select]
        chunk = max(256, int(3_000_000 // (3 * len(index))))
        for start in range(0, n, chunk):
            part = slice(start, start + chunk)
            t = _slab(lo, hi, inverse[part], inside)
            j = np.argmin(t, axis=1)
            tj = t[np.arange(len(j)), j]
            better = tj < best_t[part]
            best_t[part] = np.where(better, tj, best_t[part])
            best_box[part] = np.where(better, index[j], best_box[part])
    best_box[~np.isfinite(best_t)] = -1
    return best_t.astype(np.float64), best_box


def _visible_boxes(scene: Scene, camera: Camera, pose: np.ndarray) -> np.ndarray:
    """Boxes that may appear in the image: those not entirely behind the camera or entirely
    outside one side of the view frustum (a conservative test on the 8 corners)."""
    local = (scene.corners - pose[:3, 3]) @ pose[:3, :3]  # camera-frame corners, B×8×3
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    outside = (np.all(z < 1e-3, axis=1)
               | np.all(x + z * (camera.cx + 1) / camera.fx < 0, axis=1)
               | np.all(x - z * (camera.width - camera.cx) / camera.fx > 0, axis=1)
               | np.all(y + z * (camera.cy + 1) / camera.fy < 0, axis=1)
               | np.all(y - z * (camera.height - camera.cy) / camera.fy > 0, axis=1))
    return ~outside | scene.inside


def _surface(scene: Scene, points: np.ndarray, box: np.ndarray):
    """Face, outward-facing normal (inward for shells) and face coordinates (u, v) in metres of
    hit ``points`` on boxes ``box``. On a vertical face u runs horizontally and v upwards; on a
    horizontal face (u, v) are the box's own (x, y). Coordinates start at the box's lower corner."""
    c, h, yaw = scene.centre[box], scene.half[box], scene.yaw[box]
    cos, sin = np.cos(yaw), np.sin(yaw)
    rel = points - c
    local = np.stack([cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], 1)
    axis = np.argmax(np.abs(local) / h, axis=1)
    rows = np.arange(len(box))
    sign = np.where(local[rows, axis] >= 0, 1.0, -1.0)
    face = 2 * axis + (sign > 0)
    normal_local = np.zeros_like(local)
    normal_local[rows, axis] = np.where(scene.inside[box], -sign, sign)
    normal = np.stack([cos * normal_local[:, 0] - sin * normal_local[:, 1],
                       sin * normal_local[:, 0] + cos * normal_local[:, 1], normal_local[:, 2]], 1)
    corner = local + h
    u = np.where(axis == 0, corner[:, 1], corner[:, 0])
    v = np.where(axis == 2, corner[:, 1], corner[:, 2])
    return face, normal, u, v


def _albedo(scene: Scene, materials: np.ndarray, u, v, w, seeds) -> np.ndarray:
    """Evaluate each pixel's material, one texture function per texture kind present."""
    out = np.zeros((len(materials), 3))
    kinds = scene.texture[materials]
    for kind in np.unique(kinds):
        sel = np.nonzero(kinds == kind)[0]
        m = materials[sel]
        params = scene.params[m]
        colour = TEXTURES[_TEXTURE_NAMES[kind]](u[sel], v[sel], w[sel], params, scene.colours[m], seeds[sel])
        grime = params[:, 4]
        colour = colour * (1 + grime * _fbm(u[sel] / 1.7, v[sel] / 1.7, seeds[sel] + 77, w[sel] / 1.7, 2))[:, None]
        out[sel] = colour
    return out


class ShadowMap:
    """Heights along the light direction of the first shadow caster seen from the light, on a
    grid across the light's beam (an orthographic shadow map). Built once per scene by casting a
    ray per texel against each caster's footprint only, so shadows are a property of surface
    points and cost one look-up per pixel and frame."""

    def __init__(self, light, e1, e2, a0, b0, texel, heights):
        self.light, self.e1, self.e2 = light, e1, e2
        self.a0, self.b0, self.texel, self.heights = a0, b0, texel, heights

    @staticmethod
    def build(scene: Scene, resolution: int) -> "ShadowMap":
        light = scene.light
        helper = np.array([0.0, 0.0, 1.0]) if abs(light[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(light, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(light, e1)
        casters = np.nonzero(scene.casts_shadow)[0]
        corners = scene.corners[casters]
        a, b, h = corners @ e1, corners @ e2, corners @ light
        a0, b0 = a.min() - 0.01, b.min() - 0.01
        texel = max(a.max() - a0, b.max() - b0) / (resolution - 2)
        heights = np.full((resolution, resolution), -np.inf, dtype=np.float32)
        top = h.max() + 1.0
        for k, box in enumerate(casters):
            i0, i1 = int((a[k].min() - a0) / texel), int(math.ceil((a[k].max() - a0) / texel))
            j0, j1 = int((b[k].min() - b0) / texel), int(math.ceil((b[k].max() - b0) / texel))
            i1, j1 = min(i1 + 1, resolution), min(j1 + 1, resolution)
            jj, ii = np.mgrid[j0:j1, i0:i1]
            along_e1 = (a0 + (ii.ravel() + 0.5) * texel)[:, None]
            along_e2 = (b0 + (jj.ravel() + 0.5) * texel)[:, None]
            origin = along_e1 * e1 + along_e2 * e2 + top * light
            yaw = scene.yaw[box]
            o = _rotate_z(origin - scene.centre[box], -yaw)
            d = _rotate_z(-light[None], -yaw)
            inverse = _safe_inverse(d)
            t = _slab(-scene.half[box][None, None, :] - o[:, None, :], scene.half[box][None, None, :] - o[:, None, :],
                      np.repeat(inverse, len(o), 0), np.zeros(1, dtype=bool))[:, 0]
            hit_height = np.where(np.isfinite(t), top - t, -np.inf).reshape(jj.shape)
            np.maximum(heights[j0:j1, i0:i1], hit_height.astype(np.float32), out=heights[j0:j1, i0:i1])
        return ShadowMap(light, e1, e2, a0, b0, texel, heights)

    def lit(self, points: np.ndarray, facing: np.ndarray) -> np.ndarray:
        """Fraction (0..1) of each point that the light reaches, bilinear over 2×2 texels (soft
        one-texel edges); ``facing`` = n·l sets a slope-scaled bias against self-shadowing."""
        size = self.heights.shape[0]
        fi = (points @ self.e1 - self.a0) / self.texel - 0.5
        fj = (points @ self.e2 - self.b0) / self.texel - 0.5
        height = points @ self.light
        slope = np.sqrt(np.maximum(1 - facing ** 2, 0)) / np.maximum(facing, 0.2)
        bias = self.texel * (1.5 + 2.0 * slope) + 1e-4
        i0, j0 = np.floor(fi).astype(np.int64), np.floor(fj).astype(np.int64)
        wi, wj = fi - i0, fj - j0
        lit = np.zeros(len(points))
        for di, dj, weight in ((0, 0, (1 - wi) * (1 - wj)), (1, 0, wi * (1 - wj)), (0, 1, (1 - wi) * wj),
                               (1, 1, wi * wj)):
            i, j = i0 + di, j0 + dj
            inside = (i >= 0) & (i < size) & (j >= 0) & (j < size)
            blocker = np.full(len(points), -np.inf)
            blocker[inside] = self.heights[j[inside], i[inside]]
            lit += weight * (height >= blocker - bias)
        return lit


def _sky_colour(scene: Scene, directions: np.ndarray) -> np.ndarray:
    """Sky of a direction only (a point at infinity looks the same from every camera position):
    horizon-to-zenith gradient with noise clouds on a far plane."""
    horizon, zenith, cloud = (np.asarray(c, dtype=np.float64) for c in scene.sky)
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    up = np.clip(d[:, 2], 0, 1)
    colour = _mix(horizon, zenith, np.sqrt(up))
    plane = d[:, :2] / (up[:, None] + 0.08) * 1.5
    cover = np.clip((_fbm(plane[:, 0], plane[:, 1], 4242, 0.0, 4) - 0.05) * 2.5, 0, 1) * np.clip(up * 8, 0, 1)
    return _mix(colour, cloud, 0.8 * cover)


@dataclass
class View:
    """One rendered frame: ``rgb`` H×W×3 floats in [0, 1] (before photometric effects),
    ``depth`` H×W z-depth in metres (``inf`` where nothing is hit) and ``box`` H×W hit box (-1)."""

    rgb: np.ndarray
    depth: np.ndarray
    box: np.ndarray


def render_view(scene: Scene, camera: Camera, pose: np.ndarray, rays: np.ndarray | None = None) -> View:
    """Ray-cast one frame from a camera-to-world ``pose`` (4×4)."""
    pose = np.asarray(pose, dtype=np.float64)
    rays = camera.rays() if rays is None else rays
    rotation, origin = pose[:3, :3], pose[:3, 3]
    directions = rays @ rotation.T
    t, box = _nearest_hit(scene, origin, directions, _visible_boxes(scene, camera, pose))
    hit = box >= 0
    rgb = np.zeros((len(rays), 3))
    if scene.sky is not None and not np.all(hit):
        rgb[~hit] = _sky_colour(scene, directions[~hit])
    if np.any(hit):
        rgb[hit] = _shade(scene, camera, origin, directions[hit], t[hit], box[hit])
    depth = np.where(hit, t, np.inf)
    shape = (camera.height, camera.width)
    return View(rgb.reshape(shape + (3,)), depth.reshape(shape), box.reshape(shape))


def _shade(scene: Scene, camera: Camera, origin, directions, t, box) -> np.ndarray:
    """Colour of hit points: texture (with decals) × (ambient + light · Lambert · shadow) × corner darkening."""
    points = origin + t[:, None] * directions
    face, normal, u, v = _surface(scene, points, box)
    ray_length = np.linalg.norm(directions, axis=1)
    incidence = np.abs(np.sum(normal * directions, axis=1)) / ray_length
    footprint = t * ray_length / camera.fx / np.sqrt(np.maximum(incidence, 0.05))
    materials = scene.face_material[box, face]
    seeds = scene.material_seed[materials] + 7919 * (box * 6 + face)
    offset = scene.uv_offset[box, face]
    albedo = _albedo(scene, materials, u + offset[:, 0], v + offset[:, 1], footprint, seeds)
    for k in range(len(scene.decal_box)):
        u0, v0, u1, v1 = scene.decal_rect[k]
        near = np.nonzero((box == scene.decal_box[k]) & (face == scene.decal_face[k])
                          & (u > u0 - footprint) & (u < u1 + footprint)
                          & (v > v0 - footprint) & (v < v1 + footprint))[0]
        if len(near) == 0:
            continue
        du, dv, w = u[near] - u0, v[near] - v0, footprint[near]
        edge = np.minimum(np.minimum(du, u1 - u[near]), np.minimum(dv, v1 - v[near]))
        m = np.full(len(near), scene.decal_material[k])
        decal = _albedo(scene, m, du, dv, w, scene.material_seed[m] + 31 * k)
        if scene.decal_border[k] > 0:
            border = np.clip((scene.decal_border[k] - edge) / np.maximum(w, 1e-6) + 0.5, 0, 1)
            decal = _mix(decal, scene.decal_border_colour[k], border)
        cover = np.clip(edge / np.maximum(w, 1e-6) + 0.5, 0, 1)
        albedo[near] = _mix(albedo[near], decal, cover)
    facing = np.sum(normal * scene.light, axis=1)
    direct = np.maximum(facing, 0.0)
    if scene.shadow_map is not None:
        lit_side = np.nonzero(direct > 0)[0]
        direct[lit_side] *= scene.shadow_map.lit(points[lit_side], facing[lit_side])
    light = scene.ambient[None] + direct[:, None] * scene.light_colour[None]
    return albedo * light * _occlusion(scene, points, box, normal)[:, None]


def _occlusion(scene: Scene, points, box, normal) -> np.ndarray:
    """A view-independent stand-in for ambient occlusion. In a room (the first shell box):
    darker near corners and where things meet the floor, by the distance to the nearest shell
    plane other than the point's own. Without a shell: vertical faces darken towards the ground."""
    shells = np.nonzero(scene.inside)[0]
    if len(shells) == 0:
        vertical = np.abs(normal[:, 2]) < 0.5
        return 1.0 - 0.25 * np.exp(-np.maximum(points[:, 2], 0) / 0.8) * vertical
    shell = shells[0]
    lo, hi = scene.centre[shell] - scene.half[shell], scene.centre[shell] + scene.half[shell]
    distances = np.sort(np.abs(np.concatenate([points - lo, hi - points], axis=1)), axis=1)
    nearest = np.where(box == shell, distances[:, 1], distances[:, 0])
    return 1.0 - 0.3 * np.exp(-nearest / 0.35)


# ---------------------------------------------------------------------------------------------
# Scene generators
# ---------------------------------------------------------------------------------------------

def _hsv(h, s, v) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1))))


class _Palette:
    """A scene's colour scheme: a base hue and an accent hue; muted and bright colours near them."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.base = rng.uniform()
        self.accent = (self.base + rng.uniform(0.3, 0.7)) % 1.0

    def muted(self, v=(0.55, 0.85), s=(0.08, 0.3), hue=None):
        """Mostly near the base hue, sometimes the accent hue or any hue (a scene is not one colour)."""
        if hue is None:
            pick = self.rng.uniform()
            hue = self.base if pick < 0.6 else self.accent if pick < 0.8 else self.rng.uniform()
            hue += self.rng.normal(0, 0.05)
        return _hsv(hue, self.rng.uniform(*s), self.rng.uniform(*v))

    def bright(self, v=(0.5, 0.95), s=(0.45, 0.9)):
        hue = (self.accent if self.rng.uniform() < 0.6 else self.rng.uniform()) + self.rng.normal(0, 0.04)
        return _hsv(hue, self.rng.uniform(*s), self.rng.uniform(*v))

    def wood(self):
        return _hsv(self.rng.uniform(0.05, 0.11), self.rng.uniform(0.35, 0.65), self.rng.uniform(0.35, 0.75))

    def shade(self, colour, factor):
        return np.clip(np.asarray(colour) * factor, 0, 1)


def _poster(b: SceneBuilder, pal: _Palette, width: float, height: float) -> int:
    rng = b.rng
    kind = rng.choice(["stripes", "checker", "dots", "rings", "plaster", "tiles"])
    c = [pal.bright(), pal.bright(), pal.bright(v=(0.8, 1.0), s=(0.0, 0.3))]
    if kind == "stripes":
        return b.material("stripes", c, (rng.choice([0.0, math.pi / 2, math.pi / 4, rng.uniform(0, math.pi)]),
                                         rng.uniform(0.06, 0.25) * max(width, height), rng.uniform(0.3, 0.7)), 0.0)
    if kind == "checker":
        size = rng.uniform(0.1, 0.3) * max(width, height)
        return b.material("checker", c, (size, size), 0.0)
    if kind == "dots":
        return b.material("dots", [c[2], c[0], c[1]],
                          (rng.uniform(0.15, 0.35) * min(width, height), rng.uniform(0.25, 0.45), 0.8), 0.0)
    if kind == "rings":
        return b.material("rings", c, (rng.uniform(0.2, 0.8) * width, rng.uniform(0.2, 0.8) * height,
                                       rng.uniform(0.06, 0.18) * max(width, height)), 0.0)
    if kind == "tiles":
        return b.material("tiles", c, (width / rng.integers(2, 5), height / rng.integers(2, 5), 0.02 * width, 1.0), 0.0)
    return b.material("plaster", c[:2], (0.25 * max(width, height), 1.2), 0.0)


def _window_material(b: SceneBuilder, pal: _Palette, pane: float) -> int:
    sky = _hsv(0.58 + b.rng.normal(0, 0.02), b.rng.uniform(0.15, 0.35), b.rng.uniform(0.85, 1.0))
    return b.material("tiles", [sky, np.array([0.95, 0.97, 1.0]), pal.muted(v=(0.2, 0.5))],
                      (pane, pane * b.rng.uniform(1.0, 1.6), 0.05, 0.6), 0.0)


def _wall_material(b: SceneBuilder, pal: _Palette, accent: bool = False) -> int:
    rng = b.rng
    if not accent:
        base = pal.muted(v=(0.7, 0.92))
        return b.material("plaster", [base, pal.shade(base, 0.9)], (rng.uniform(0.3, 0.8), 0.6))
    kind = rng.choice(["stripes", "bricks", "tiles", "checker"])
    if kind == "stripes":
        return b.material("stripes", [pal.muted(v=(0.6, 0.9)), pal.muted(v=(0.45, 0.8), s=(0.2, 0.5))],
                          (math.pi / 2, rng.uniform(0.12, 0.4), rng.uniform(0.3, 0.6)))
    if kind == "bricks":
        red = _hsv(rng.uniform(0.0, 0.08), rng.uniform(0.4, 0.7), rng.uniform(0.45, 0.7))
        return b.material("bricks", [red, pal.shade(red, 0.75), [0.75, 0.73, 0.7]], (0.24, 0.075, 0.012, 1.0))
    if kind == "tiles":
        return b.material("tiles", [pal.muted(v=(0.75, 0.95)), pal.bright(), pal.muted(v=(0.4, 0.6))],
                          (0.2, 0.2, 0.01, 0.35))
    return b.material("checker", [pal.muted(v=(0.7, 0.9)), pal.muted(v=(0.45, 0.65), s=(0.2, 0.4))], (0.3, 0.3))


def _floor_material(b: SceneBuilder, pal: _Palette, big: bool = False) -> int:
    rng = b.rng
    kind = rng.choice(["planks", "tiles", "checker", "carpet"] if not big else ["tiles", "checker"])
    if kind == "planks":
        wood = pal.wood()
        return b.material("planks", [wood, pal.shade(wood, 0.8), pal.shade(wood, 0.5)],
                          (rng.uniform(0.12, 0.2), rng.uniform(0.9, 1.6), 0.006, 0.15))
    if kind == "tiles":
        size = rng.uniform(0.3, 0.6) * (2 if big else 1)
        return b.material("tiles", [pal.muted(v=(0.5, 0.85)), pal.muted(v=(0.4, 0.7)), pal.muted(v=(0.25, 0.4))],
                          (size, size, 0.012 * (2 if big else 1), 1.0))
    if kind == "checker":
        size = rng.uniform(0.3, 0.5) * (2.5 if big else 1)
        return b.material("checker", [pal.muted(v=(0.75, 0.95)), pal.muted(v=(0.2, 0.4))], (size, size))
    base = pal.muted(v=(0.35, 0.6), s=(0.15, 0.45))
    return b.material("plaster", [base, pal.shade(base, 0.75)], (0.15, 0.8))


def _ceiling_material(b: SceneBuilder, pal: _Palette, panel: float = 0.6) -> int:
    if b.rng.uniform() < 0.5:
        return b.material("plaster", [[0.92, 0.92, 0.9], [0.85, 0.85, 0.84]], (0.8, 0.5))
    return b.material("tiles", [[0.93, 0.93, 0.92], [0.86, 0.86, 0.85], [0.6, 0.6, 0.62]], (panel, panel, 0.02, 0.4))


def _fabric(b: SceneBuilder, pal: _Palette) -> int:
    rng = b.rng
    colour = pal.bright(v=(0.35, 0.75), s=(0.3, 0.7))
    if rng.uniform() < 0.35:
        return b.material("stripes", [colour, pal.shade(colour, 0.7)], (0.0, rng.uniform(0.05, 0.15), 0.5))
    if rng.uniform() < 0.3:
        return b.material("dots", [colour, pal.bright(), pal.muted()], (0.12, 0.3, 0.7))
    return b.material("plaster", [colour, pal.shade(colour, 0.75)], (0.1, 0.7))


def _wood_material(b: SceneBuilder, pal: _Palette) -> int:
    wood = pal.wood()
    return b.material("planks", [wood, pal.shade(wood, 0.85), pal.shade(wood, 0.6)],
                      (b.rng.uniform(0.3, 0.8), 2.0, 0.003, 0.2))


class _Floorplan:
    """Footprints already placed in a room (axis-aligned bounding rectangles), to avoid overlaps."""

    def __init__(self, rng, half_x, half_y, free_yaw):
        self.rng, self.half_x, self.half_y, self.free_yaw = rng, half_x, half_y, free_yaw
        self.rects: list[tuple[float, float, float, float]] = []

    def _fits(self, x0, y0, x1, y1, gap):
        if x0 < -self.half_x - 1e-9 or x1 > self.half_x + 1e-9 or y0 < -self.half_y - 1e-9 or y1 > self.half_y + 1e-9:
            return False
        return all(x1 + gap <= a0 or x0 - gap >= a1 or y1 + gap <= b0 or y0 - gap >= b1
                   for a0, b0, a1, b1 in self.rects)

    def against_wall(self, length, depth, gap=0.15, wall=None, tries=40):
        """A spot for an item backed against a wall: (wall, centre x, centre y) or None."""
        for _ in range(tries):
            side = wall or self.rng.choice(["-x", "+x", "-y", "+y"])
            along = self.half_y if side in ("-x", "+x") else self.half_x
            if length > 2 * along - 0.1:
                continue
            s = self.rng.uniform(-along + length / 2 + 0.05, along - length / 2 - 0.05)
            if side in ("-x", "+x"):
                x = (-self.half_x + depth / 2) if side == "-x" else (self.half_x - depth / 2)
                rect = (x - depth / 2, s - length / 2, x + depth / 2, s + length / 2)
                centre = (x, s)
            else:
                y = (-self.half_y + depth / 2) if side == "-y" else (self.half_y - depth / 2)
                rect = (s - length / 2, y - depth / 2, s + length / 2, y + depth / 2)
                centre = (s, y)
            if self._fits(*rect, gap):
                self.rects.append(rect)
                return side, centre
        return None

    def free_standing(self, size_x, size_y, region=0.6, gap=0.3, tries=40):
        """A spot away from the walls for an item turned by the room's free yaw: (x, y) or None."""
        c, s = abs(math.cos(self.free_yaw)), abs(math.sin(self.free_yaw))
        ex, ey = (c * size_x + s * size_y) / 2, (s * size_x + c * size_y) / 2
        for _ in range(tries):
            x = self.rng.uniform(-self.half_x * region, self.half_x * region)
            y = self.rng.uniform(-self.half_y * region, self.half_y * region)
            if self._fits(x - ex, y - ey, x + ex, y + ey, gap):
                self.rects.append((x - ex, y - ey, x + ex, y + ey))
                return x, y
        return None


def _wall_frame(side):
    """(inward face name, whether the item's length runs along x) for an item backed against ``side``."""
    return {"-x": ("+x", False), "+x": ("-x", False), "-y": ("+y", True), "+y": ("-y", True)}[side]


def _wall_item(b, plan, length, depth, height, material, front=None, z0=0.0, wall=None, gap=0.15, obstacle=True):
    """Add a box backed against a wall; ``front`` is the material of the face looking into the room."""
    spot = plan.against_wall(length, depth, gap=gap, wall=wall)
    if spot is None:
        return None
    side, (x, y) = spot
    face, along_x = _wall_frame(side)
    size = (length, depth, height) if along_x else (depth, length, height)
    faces = {face: front} if front is not None else None
    box = b.add_box((x, y, z0 + height / 2), size, material, faces=faces, obstacle=obstacle)
    return box, side, (x, y), along_x


def _add_room_shell(b: SceneBuilder, pal: _Palette, size_x, size_y, height, floor, ceiling, walls):
    faces = {"bottom": floor, "top": ceiling, "-x": walls[0], "+x": walls[1], "-y": walls[2], "+y": walls[3]}
    return b.add_box((0, 0, height / 2), (size_x, size_y, height), walls[0], faces=faces, inside=True)


def _decorate_walls(b, pal, shell, size_x, size_y, height, count, windows=1, door=True, big=1.0):
    """Posters, windows and a door on the shell's walls (decals, in each wall's own coordinates)."""
    rng = b.rng
    walls = [("-x", size_y), ("+x", size_y), ("-y", size_x), ("+y", size_x)]
    placed: dict[str, list] = {name: [] for name, _ in walls}

    def place(width, height_, v0, material, border, colour):
        for _ in range(30):
            name, length = walls[rng.integers(4)]
            if width > length - 0.4:
                continue
            u0 = rng.uniform(0.2, length - width - 0.2)
            if all(u0 + width + 0.15 < a or u0 - 0.15 > c for a, c in placed[name]):
                placed[name].append((u0, u0 + width))
                b.add_decal(shell, name, u0, v0, u0 + width, v0 + height_, material, border, colour)
                return

    if door:
        if rng.uniform() < 0.6:
            door_material = _wood_material(b, pal)
        else:
            door_material = b.material("plaster", [pal.muted(v=(0.5, 0.8)), pal.muted(v=(0.4, 0.7))], (0.5, 0.3))
        place(0.9 * big, min(2.05 * big, height - 0.3), 0.0, door_material, 0.06 * big, pal.muted(v=(0.2, 0.45)))
    for _ in range(windows):
        w_ = rng.uniform(1.0, 1.8) * big
        h_ = rng.uniform(1.0, 1.4) * big
        place(w_, h_, min(rng.uniform(0.8, 1.0) * big, height - h_ - 0.2),
              _window_material(b, pal, rng.uniform(0.35, 0.6) * big), 0.06 * big, pal.muted(v=(0.85, 1.0)))
    for _ in range(count):
        w_ = rng.uniform(0.4, 1.2) * big
        h_ = rng.uniform(0.5, 1.0) * big
        place(w_, h_, min(rng.uniform(1.1, 1.5) * big, height - h_ - 0.1), _poster(b, pal, w_, h_),
              rng.uniform(0.01, 0.04) * big, pal.muted(v=(0.1, 0.9)))


def _desk(b, plan, pal, with_monitor=True):
    rng = b.rng
    length, depth, height = rng.uniform(1.2, 1.6), rng.uniform(0.65, 0.8), rng.uniform(0.72, 0.76)
    spot = plan.against_wall(length, depth + 0.5)  # room for a chair in front
    if spot is None:
        return
    side, (x, y) = spot
    face, along_x = _wall_frame(side)
    inward = {"-x": (1, 0), "+x": (-1, 0), "-y": (0, 1), "+y": (0, -1)}[side]
    x -= inward[0] * 0.25
    y -= inward[1] * 0.25
    if rng.uniform() < 0.6:
        top = _wood_material(b, pal)
    else:
        top = b.material("plaster", [pal.muted(v=(0.8, 0.95)), pal.muted(v=(0.7, 0.9))], (0.5, 0.3))
    frame = b.material("plaster", [pal.muted(v=(0.25, 0.5)), pal.muted(v=(0.2, 0.4))], (0.4, 0.3))
    dims = (lambda a, c, h: (a, c, h)) if along_x else (lambda a, c, h: (c, a, h))
    b.add_box((x, y, height - 0.02), dims(length, depth, 0.04), top)
    for end in (-1, 1):
        ox, oy = (end * (length / 2 - 0.03), 0) if along_x else (0, end * (length / 2 - 0.03))
        b.add_box((x + ox, y + oy, (height - 0.04) / 2), dims(0.04, depth - 0.04, height - 0.04), frame)
    drawer = b.material("tiles", [pal.muted(v=(0.5, 0.8)), pal.muted(v=(0.5, 0.8)), pal.muted(v=(0.2, 0.35))],
                        (0.4, 0.2, 0.01, 0.0))
    sx = rng.choice([-1, 1]) * (length / 2 - 0.3)
    ox, oy = (sx, 0) if along_x else (0, sx)
    b.add_box((x + ox, y + oy, (height - 0.04) / 2), dims(0.4, depth - 0.1, height - 0.04), frame, faces={face: drawer})
    if with_monitor:
        screen = b.material("stripes", [[0.08, 0.1, 0.14], pal.bright(v=(0.4, 0.8))],
                            (0.0, rng.uniform(0.03, 0.06), 0.75), 0.0)
        case = b.material("plaster", [[0.12, 0.12, 0.13], [0.18, 0.18, 0.2]], (0.3, 0.3))
        back_off = -0.15 * np.array(inward)
        mx, my = x + back_off[0], y + back_off[1]
        b.add_box((mx, my, height + 0.08), dims(0.08, 0.08, 0.16), case)
        b.add_box((mx, my, height + 0.16 + 0.18), dims(0.55, 0.04, 0.36), case, faces={face: screen})
        kx, ky = x + 0.15 * inward[0], y + 0.15 * inward[1]
        b.add_box((kx, ky, height + 0.015), dims(0.45, 0.15, 0.03), case)
    # a chair in front of the desk
    cx, cy = x + inward[0] * (depth / 2 + 0.3), y + inward[1] * (depth / 2 + 0.3)
    seat = _fabric(b, pal)
    b.add_box((cx, cy, 0.46), (0.46, 0.46, 0.06), seat)
    b.add_box((cx, cy, 0.22), (0.08, 0.08, 0.43), frame)
    bx, by = cx + inward[0] * 0.22, cy + inward[1] * 0.22
    b.add_box((bx, by, 0.75), dims(0.44, 0.05, 0.5), seat)


def _shelf(b, plan, pal, height=None):
    rng = b.rng
    length, depth = rng.uniform(0.8, 1.4), 0.35
    height = height or rng.uniform(1.6, 2.1)
    wood = _wood_material(b, pal)
    books = b.material("books", [pal.bright(), pal.bright(), pal.wood()],
                       (rng.uniform(0.3, 0.4), rng.uniform(0.03, 0.06), 0.025), 0.0)
    _wall_item(b, plan, length, depth, height, wood, front=books)


def _cabinet(b, plan, pal, height=None):
    rng = b.rng
    colour = pal.muted(v=(0.4, 0.9)) if rng.uniform() < 0.6 else pal.bright(v=(0.4, 0.8), s=(0.3, 0.6))
    body = b.material("plaster", [colour, pal.shade(colour, 0.9)], (0.5, 0.3))
    doors = b.material("tiles", [colour, pal.shade(colour, 0.95), pal.shade(colour, 0.5)],
                       (rng.uniform(0.35, 0.5), rng.uniform(0.3, 0.8), 0.012, 0.3))
    return _wall_item(b, plan, rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.55), height or rng.uniform(0.8, 1.2), body,
                      front=doors)


def _plant(b, plan, pal):
    rng = b.rng
    spot = plan.against_wall(0.5, 0.5, gap=0.1)
    if spot is None:
        return
    _, (x, y) = spot
    pot = b.material("plaster", [pal.bright(v=(0.4, 0.8)), pal.muted()], (0.2, 0.4))
    greens = [_hsv(0.3, 0.6, 0.25), _hsv(rng.uniform(0.22, 0.35), 0.6, 0.55), _hsv(0.28, 0.5, 0.4)]
    leaves = b.material("dots", greens, (0.08, 0.4, 0.8), 0.0)
    b.add_box((x, y, 0.2), (0.32, 0.32, 0.4), pot)
    h = rng.uniform(0.5, 1.0)
    b.add_box((x, y, 0.4 + h / 2), (0.5, 0.5, h), leaves)


def _table(b, plan, pal, size=(1.2, 0.8), height=0.74, chairs=2):
    rng = b.rng
    spot = plan.free_standing(size[0] + 0.5, size[1] + 0.5)
    if spot is None:
        return
    x, y = spot
    yaw = plan.free_yaw
    top = _wood_material(b, pal)
    b.add_box((x, y, height - 0.02), (size[0], size[1], 0.04), top, yaw=yaw)
    legs = b.material("plaster", [pal.muted(v=(0.2, 0.4)), pal.muted(v=(0.2, 0.4))], (0.3, 0.2))
    for sx in (-1, 1):
        for sy in (-1, 1):
            offset = _rotate_z(np.array([[sx * (size[0] / 2 - 0.06), sy * (size[1] / 2 - 0.06), 0.0]]), yaw)[0]
            b.add_box((x + offset[0], y + offset[1], (height - 0.04) / 2), (0.05, 0.05, height - 0.04), legs,
                      yaw=yaw, obstacle=False)
    seat = _fabric(b, pal)
    for k in range(chairs):
        along = (k % 2) * 2 - 1
        offset = _rotate_z(np.array([[0.0, along * (size[1] / 2 + 0.3), 0.0]]), yaw)[0]
        if chairs > 2:
            offset = _rotate_z(np.array([[(k // 2 - 0.5) * size[0] * 0.5, along * (size[1] / 2 + 0.3), 0.0]]), yaw)[0]
        b.add_box((x + offset[0], y + offset[1], 0.45), (0.42, 0.42, 0.05), seat, yaw=yaw)
        back = _rotate_z(np.array([[0.0, along * 0.21, 0.0]]), yaw)[0]
        b.add_box((x + offset[0] + back[0], y + offset[1] + back[1], 0.72), (0.42, 0.04, 0.5), seat, yaw=yaw)
        b.add_box((x + offset[0], y + offset[1], 0.21), (0.06, 0.06, 0.42), legs, yaw=yaw)
    if rng.uniform() < 0.6:
        b.add_box((x + rng.uniform(-0.2, 0.2), y, height + 0.05), (0.25, 0.18, 0.1),
                  b.material("plaster", [pal.bright(), pal.bright()], (0.05, 0.8)), yaw=yaw)


def _room(kind: str):
    sizes = {"office": ((3.5, 5.0), (3.0, 4.5)), "kitchen": ((3.0, 4.5), (3.0, 4.0)),
             "lounge": ((4.0, 6.0), (3.5, 5.0))}

    def build(name: str, rng: np.random.Generator) -> Scene:
        b = SceneBuilder(name, kind, outdoor=False, rng=rng)
        pal = _Palette(rng)
        size_x, size_y = rng.uniform(*sizes[kind][0]), rng.uniform(*sizes[kind][1])
        height = rng.uniform(2.5, 2.9)
        walls = [_wall_material(b, pal)] * 4
        walls[rng.integers(4)] = _wall_material(b, pal, accent=True)
        if kind == "kitchen" and rng.uniform() < 0.7:
            tiles = [pal.muted(v=(0.8, 0.95)), pal.bright(), pal.muted(v=(0.5, 0.7))]
            walls[rng.integers(4)] = b.material("tiles", tiles, (0.15, 0.15, 0.006, 0.3))
        floor, ceiling = _floor_material(b, pal), _ceiling_material(b, pal)
        shell = _add_room_shell(b, pal, size_x, size_y, height, floor, ceiling, walls)
        free_yaw = float(rng.choice([0.0, rng.uniform(-0.6, 0.6)]))
        plan = _Floorplan(rng, size_x / 2, size_y / 2, free_yaw)
        if kind == "office":
            for _ in range(rng.integers(1, 3)):
                _desk(b, plan, pal)
            _shelf(b, plan, pal)
            _cabinet(b, plan, pal)
            if rng.uniform() < 0.7:
                _shelf(b, plan, pal)
            _plant(b, plan, pal)
            if rng.uniform() < 0.5:
                _table(b, plan, pal, size=(1.0, 1.0), chairs=2)
        elif kind == "kitchen":
            counter_colour = pal.muted(v=(0.5, 0.9)) if rng.uniform() < 0.5 else pal.bright(v=(0.4, 0.8), s=(0.3, 0.6))
            body = b.material("plaster", [counter_colour, pal.shade(counter_colour, 0.9)], (0.5, 0.3))
            door_colours = [counter_colour, pal.shade(counter_colour, 0.95), pal.shade(counter_colour, 0.45)]
            doors = b.material("tiles", door_colours, (0.5, 0.72, 0.01, 0.2))
            stone = b.material("plaster", [pal.muted(v=(0.2, 0.9)), pal.muted(v=(0.2, 0.9))], (0.05, 1.0))
            for _ in range(rng.integers(1, 3)):
                placed = _wall_item(b, plan, rng.uniform(1.6, min(3.0, size_x - 0.6)), 0.62, 0.88, body, front=doors)
                if placed is None:
                    continue
                box, side, (x, y), along_x = placed
                length = b.boxes[box]["half"][0 if along_x else 1] * 2
                top = (length, 0.64, 0.04) if along_x else (0.64, length, 0.04)
                b.add_box((x, y, 0.9), top, stone)
                # upper cabinets, backed against the same wall
                off = {"-x": (-0.135, 0), "+x": (0.135, 0), "-y": (0, -0.135), "+y": (0, 0.135)}[side]
                upper = (length, 0.35, 0.7) if along_x else (0.35, length, 0.7)
                face, _ = _wall_frame(side)
                b.add_box((x + off[0], y + off[1], 1.85), upper, body, faces={face: doors}, obstacle=False)
                splash = b.material("tiles", [pal.muted(v=(0.8, 0.95)), pal.bright(), pal.muted(v=(0.5, 0.7))],
                                    (0.1, 0.1, 0.005, 0.5), 0.0)
                along = (y if along_x else x) + (size_x if along_x else size_y) / 2 - length / 2
                b.add_decal(shell, side, along, 0.92, along + length, 1.5, splash)
            fridge = b.material("plaster", [pal.muted(v=(0.8, 0.95), s=(0.0, 0.1)), [0.8, 0.8, 0.82]], (0.6, 0.2))
            placed = _wall_item(b, plan, 0.7, 0.7, 1.85, fridge)
            if placed is not None:
                box, side, (x, y), along_x = placed
                face_dir = {"-x": (1, 0), "+x": (-1, 0), "-y": (0, 1), "+y": (0, -1)}[side]
                handle = b.material("plaster", [[0.3, 0.3, 0.32], [0.4, 0.4, 0.42]], (0.2, 0.2))
                hx, hy = x + face_dir[0] * 0.37, y + face_dir[1] * 0.37
                b.add_box((hx, hy, 1.1), (0.03, 0.03, 0.6), handle, obstacle=False)
            _table(b, plan, pal, size=(rng.uniform(1.0, 1.4), 0.8), chairs=int(rng.integers(2, 5)))
            _plant(b, plan, pal)
        else:  # lounge
            fabric = _fabric(b, pal)
            spot = plan.against_wall(2.0, 0.95)
            if spot is not None:
                side, (x, y) = spot
                face, along_x = _wall_frame(side)
                inward = np.array({"-x": (1, 0), "+x": (-1, 0), "-y": (0, 1), "+y": (0, -1)}[side], dtype=float)
                dims = (lambda a, c, h: (a, c, h)) if along_x else (lambda a, c, h: (c, a, h))
                b.add_box((x, y, 0.22), dims(2.0, 0.95, 0.44), fabric)
                back = np.array([x, y]) - inward * 0.37
                b.add_box((back[0], back[1], 0.6), dims(2.0, 0.2, 0.36), fabric, obstacle=False)
                for end in (-1, 1):
                    off = (end * 0.9, 0) if along_x else (0, end * 0.9)
                    b.add_box((x + off[0], y + off[1], 0.56), dims(0.2, 0.95, 0.24), fabric, obstacle=False)
                rug_pattern = str(rng.choice(["rings", "stripes", "dots"]))
                rug_params = {"rings": (1.2, 0.8, 0.25), "stripes": (0.0, 0.3, 0.5),
                              "dots": (0.25, 0.3, 0.7)}[rug_pattern]
                rug = b.material(rug_pattern, [pal.bright(v=(0.4, 0.8)), pal.bright(), pal.muted()], rug_params, 0.0)
                rc = np.array([x, y]) + inward * 1.6
                b.add_box((rc[0], rc[1], 0.005), dims(2.4, 1.6, 0.01), rug, casts_shadow=False, obstacle=False)
                table = _wood_material(b, pal)
                tc = np.array([x, y]) + inward * 1.45
                b.add_box((tc[0], tc[1], 0.21), dims(1.0, 0.55, 0.42), table)
                plan.rects.append((tc[0] - 0.6, tc[1] - 0.6, tc[0] + 0.6, tc[1] + 0.6))
            tv = _wall_item(b, plan, 1.6, 0.45, 0.5, _wood_material(b, pal))
            if tv is not None:
                box, side, (x, y), along_x = tv
                face, _ = _wall_frame(side)
                screen = b.material("plaster", [[0.05, 0.05, 0.07], pal.bright(v=(0.2, 0.4))], (0.4, 0.6), 0.0)
                case = b.material("plaster", [[0.1, 0.1, 0.1], [0.15, 0.15, 0.15]], (0.3, 0.2))
                b.add_box((x, y, 0.95), (1.2, 0.06, 0.7) if along_x else (0.06, 1.2, 0.7), case,
                          faces={face: screen}, obstacle=False)
            _shelf(b, plan, pal)
            if rng.uniform() < 0.7:
                _cabinet(b, plan, pal)
            spot = plan.free_standing(0.8, 0.8, region=0.75)
            if spot is not None:
                armchair = _fabric(b, pal)
                b.add_box((spot[0], spot[1], 0.22), (0.8, 0.8, 0.44), armchair, yaw=plan.free_yaw)
                back = _rotate_z(np.array([[0.0, 0.32, 0.0]]), plan.free_yaw)[0]
                b.add_box((spot[0] + back[0], spot[1] + back[1], 0.65), (0.8, 0.16, 0.42), armchair,
                          yaw=plan.free_yaw, obstacle=False)
            _plant(b, plan, pal)
            lamp = plan.against_wall(0.4, 0.4, gap=0.1)
            if lamp is not None:
                _, (x, y) = lamp
                pole = b.material("plaster", [[0.2, 0.2, 0.2], [0.3, 0.3, 0.3]], (0.2, 0.2))
                shade = b.material("plaster", [pal.bright(v=(0.8, 1.0), s=(0.1, 0.4)), [1.0, 0.95, 0.85]], (0.2, 0.3))
                b.add_box((x, y, 0.75), (0.04, 0.04, 1.5), pole, obstacle=False)
                b.add_box((x, y, 1.6), (0.4, 0.4, 0.3), shade)
                b.add_box((x, y, 0.02), (0.3, 0.3, 0.04), pole)
        _decorate_walls(b, pal, shell, size_x, size_y, height, count=int(rng.integers(2, 5)),
                        windows=int(rng.integers(1, 3)))
        walk = WalkSpace(lo=np.array([-size_x / 2, -size_y / 2]), hi=np.array([size_x / 2, size_y / 2]), margin=0.4,
                         heights=(1.15, 1.7), step=0.1, look_lo=np.array([-size_x / 2, -size_y / 2, 0.3]),
                         look_hi=np.array([size_x / 2, size_y / 2, 1.8]), min_view=1.4)
        light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
        return b.build(walk, light=light, light_colour=(0.5, 0.48, 0.44), ambient=(0.52, 0.52, 0.54),
                       extent=(np.array([-size_x / 2, -size_y / 2, 0]), np.array([size_x / 2, size_y / 2, height])))

    return build


def _hall(name: str, rng: np.random.Generator) -> Scene:
    """A large indoor space (15-20 m): pillars, benches, kiosks, banners, high windows."""
    b = SceneBuilder(name, "hall", outdoor=False, rng=rng)
    pal = _Palette(rng)
    size_x, size_y, height = rng.uniform(15, 20), rng.uniform(9, 13), rng.uniform(5, 7)
    walls = [_wall_material(b, pal)] * 4
    walls[rng.integers(4)] = _wall_material(b, pal, accent=True)
    walls[rng.integers(4)] = _wall_material(b, pal, accent=True)
    shell = _add_room_shell(b, pal, size_x, size_y, height, _floor_material(b, pal, big=True),
                            _ceiling_material(b, pal, 1.2), walls)
    stone = pal.muted(v=(0.6, 0.9))
    pillar = (b.material("stripes", [stone, pal.shade(stone, 0.85)], (0.0, 0.12, 0.5)) if rng.uniform() < 0.5
              else b.material("plaster", [stone, pal.shade(stone, 0.8)], (0.4, 0.6)))
    count = int(rng.integers(3, 6))
    side = rng.uniform(0.6, 0.9)
    rows_y = rng.uniform(0.22, 0.3) * size_y
    for k in range(count):
        x = -size_x / 2 + size_x * (k + 1) / (count + 1)
        for y in (-rows_y, rows_y):
            b.add_box((x, y, height / 2), (side, side, height), pillar)
    wood = _wood_material(b, pal)
    for _ in range(int(rng.integers(3, 6))):
        x = rng.uniform(-size_x / 2 + 2, size_x / 2 - 2)
        y = rng.choice([-1, 1]) * rng.uniform(rows_y + 0.9, size_y / 2 - 0.8)  # between a pillar row and a wall
        b.add_box((x, y, 0.23), (rng.uniform(1.5, 2.2), 0.5, 0.46), wood)
    for _ in range(int(rng.integers(2, 4))):
        x, y = rng.uniform(-size_x / 2 + 3, size_x / 2 - 3), rng.uniform(-rows_y + 1.5, rows_y - 1.5)
        w, d, h = rng.uniform(1.2, 2.0), rng.uniform(0.8, 1.2), rng.uniform(1.1, 2.2)
        body = b.material("plaster", [pal.bright(v=(0.4, 0.8), s=(0.3, 0.6)), pal.muted()], (0.5, 0.4))
        faces = {"-x": _poster(b, pal, d, h), "+y": _poster(b, pal, w, h)}
        b.add_box((x, y, h / 2), (w, d, h), body, faces=faces, yaw=float(rng.choice([0.0, 0.35])))
    # a reception desk against one end wall
    desk = b.material("tiles", [pal.bright(v=(0.3, 0.7), s=(0.3, 0.6)), pal.muted(), pal.muted(v=(0.2, 0.4))],
                      (0.6, 1.1, 0.02, 0.5))
    end = rng.choice([-1, 1])
    b.add_box((end * (size_x / 2 - 1.2), rng.uniform(-1, 1), 0.55), (0.8, rng.uniform(2.5, 4), 1.1), desk)
    leaves = b.material("dots", [_hsv(0.3, 0.6, 0.22), _hsv(0.3, 0.6, 0.5), _hsv(0.25, 0.55, 0.4)],
                        (0.12, 0.4, 0.85), 0.0)
    pot = b.material("plaster", [pal.muted(v=(0.3, 0.6)), pal.muted()], (0.2, 0.4))
    for _ in range(int(rng.integers(2, 5))):
        x, y = rng.uniform(-size_x / 2 + 1, size_x / 2 - 1), rng.choice([-1, 1]) * (size_y / 2 - 0.6)
        b.add_box((x, y, 0.3), (0.6, 0.6, 0.6), pot)
        b.add_box((x, y, 1.2), (0.9, 0.9, 1.2), leaves)
    # banners and high windows
    walls_named = [("-y", size_x), ("+y", size_x), ("-x", size_y), ("+x", size_y)]
    for wall, length in walls_named[:2]:
        n = int(length // 3.5)
        pane = rng.uniform(0.5, 0.8)
        window = _window_material(b, pal, pane)
        for k in range(n):
            u0 = (k + 0.5) * length / n - 0.9
            b.add_decal(shell, wall, u0, height - 2.6, u0 + 1.8, height - 0.6, window, 0.08, pal.muted(v=(0.8, 1.0)))
    for _ in range(int(rng.integers(3, 6))):
        wall, length = walls_named[rng.integers(4)]
        w, h = rng.uniform(1.2, 2.5), rng.uniform(1.5, 2.5)
        u0 = rng.uniform(0.5, length - w - 0.5)
        b.add_decal(shell, wall, u0, 1.3, u0 + w, 1.3 + h, _poster(b, pal, w, h), 0.05, pal.muted(v=(0.1, 0.9)))
    for wall, length in walls_named[2:]:
        door = _wood_material(b, pal)
        u0 = rng.uniform(1, length - 3)
        b.add_decal(shell, wall, u0, 0.0, u0 + 2.0, 2.6, door, 0.1, pal.muted(v=(0.2, 0.4)))
    walk = WalkSpace(lo=np.array([-size_x / 2, -size_y / 2]), hi=np.array([size_x / 2, size_y / 2]), margin=0.9,
                     heights=(1.3, 1.8), step=0.3, look_lo=np.array([-size_x / 2, -size_y / 2, 0.5]),
                     look_hi=np.array([size_x / 2, size_y / 2, 3.0]), min_view=4.0)
    light = np.array([rng.uniform(-0.5, 0.5), rng.choice([-1, 1]) * rng.uniform(0.3, 0.7), 1.0])
    return b.build(walk, light=light, light_colour=(0.45, 0.45, 0.42), ambient=(0.55, 0.55, 0.57),
                   extent=(np.array([-size_x / 2, -size_y / 2, 0]), np.array([size_x / 2, size_y / 2, height])))


def _facade(b: SceneBuilder, pal: _Palette):
    rng = b.rng
    kind = rng.uniform()
    if kind < 0.35:
        red = _hsv(rng.uniform(0.0, 0.08), rng.uniform(0.35, 0.65), rng.uniform(0.4, 0.7))
        wall = b.material("bricks", [red, pal.shade(red, 0.8), [0.7, 0.68, 0.65]], (0.3, 0.09, 0.015, 1.0))
    elif kind < 0.7:
        stone = _hsv(rng.uniform(0.08, 0.14), rng.uniform(0.1, 0.35), rng.uniform(0.6, 0.9))
        wall = b.material("tiles", [stone, pal.shade(stone, 0.88), pal.shade(stone, 0.7)],
                          (rng.uniform(0.6, 1.2), rng.uniform(0.3, 0.5), 0.02, 1.0))
    else:
        plaster = pal.muted(v=(0.55, 0.9), s=(0.1, 0.45))
        wall = b.material("plaster", [plaster, pal.shade(plaster, 0.85)], (1.5, 0.5))
    glass = _hsv(rng.uniform(0.5, 0.65), rng.uniform(0.1, 0.4), rng.uniform(0.2, 0.45))
    frame = pal.muted(v=(0.8, 1.0), s=(0.0, 0.15)) if rng.uniform() < 0.6 else pal.muted(v=(0.15, 0.35))
    spacing, floor_height = rng.uniform(2.5, 4.0), rng.uniform(3.0, 3.6)
    windows = b.material("windows", [b.materials[wall][2][0], glass, frame],
                         (spacing, floor_height, rng.uniform(0.35, 0.6), rng.uniform(0.35, 0.55)))
    return wall, windows


def _building(b, pal, centre_xy, size, roof):
    """A building block: window facades on its four sides, a roof; sometimes a shop band or a tower."""
    rng = b.rng
    wall, windows = _facade(b, pal)
    sx, sy, h = size
    box = b.add_box((centre_xy[0], centre_xy[1], h / 2), (sx, sy, h), windows, faces={"top": roof})
    if rng.uniform() < 0.3 and h > 10:
        tower = (sx * rng.uniform(0.3, 0.5), sy * rng.uniform(0.3, 0.5), rng.uniform(3, 8))
        b.add_box((centre_xy[0], centre_xy[1], h + tower[2] / 2), tower, wall, faces={"top": roof})
    return box


def _outdoor(kind: str):
    """Courtyard (~50 m, enclosed by buildings), plaza (~70 m, open, a monument) or street (~100 m long)."""

    def build(name: str, rng: np.random.Generator) -> Scene:
        b = SceneBuilder(name, kind, outdoor=True, rng=rng)
        pal = _Palette(rng)
        if kind == "courtyard":
            half_x, half_y = rng.uniform(20, 28), rng.uniform(17, 24)
        elif kind == "plaza":
            half_x, half_y = rng.uniform(30, 40), rng.uniform(26, 34)
        else:
            half_x, half_y = rng.uniform(45, 60), rng.uniform(8, 11)
        paving_colour = _hsv(rng.uniform(0.05, 0.15), rng.uniform(0.05, 0.25), rng.uniform(0.5, 0.75))
        size = rng.uniform(0.6, 1.2) if kind != "street" else 0.5
        paving = b.material("tiles", [paving_colour, pal.shade(paving_colour, 0.8), pal.shade(paving_colour, 0.6)],
                            (size, size * rng.choice([1.0, 0.5]), 0.03, 1.0), 0.15)
        b.add_box((0, 0, -0.5), (2000, 2000, 1.0), paving, casts_shadow=False, obstacle=False)
        roof = b.material("plaster", [[0.35, 0.33, 0.32], [0.45, 0.43, 0.4]], (2.0, 0.5))
        # buildings along the four sides (street: the two long sides), with gaps for lanes
        sides = [("-y", half_x), ("+y", half_x), ("-x", half_y), ("+x", half_y)]
        if kind == "street":
            sides = sides[:2]
        for side, half_length in sides:
            position = -half_length - (8 if side in ("-x", "+x") else 0)
            end = half_length + (8 if side in ("-x", "+x") else 0)
            while position < end:
                length = rng.uniform(10, 22) if kind != "plaza" else rng.uniform(12, 30)
                depth = rng.uniform(8, 14)
                h = rng.uniform(8, 20) if kind != "plaza" else rng.uniform(10, 25)
                gap = rng.uniform(3, 8) if rng.uniform() < (0.4 if kind == "courtyard" else 0.6) else 0.0
                length = min(length, end - position)
                if length > 4:
                    mid = position + length / 2
                    setback = rng.uniform(0, 2) if kind != "courtyard" else 0.0
                    if side in ("-y", "+y"):
                        y = (-half_y - depth / 2 - setback) if side == "-y" else (half_y + depth / 2 + setback)
                        _building(b, pal, (mid, y), (length, depth, h), roof)
                    else:
                        x = (-half_x - depth / 2 - setback) if side == "-x" else (half_x + depth / 2 + setback)
                        _building(b, pal, (x, mid), (depth, length, h), roof)
                position += length + gap
        if kind == "street":
            # the far ends of the street: big blocks so the view ends in buildings, not bare ground
            for end in (-1, 1):
                _building(b, pal, (end * (half_x + 25), 0), (20, 2 * half_y + 30, rng.uniform(12, 25)), roof)
        # things in the open space
        trunk = b.material("plaster", [_hsv(0.07, 0.5, 0.3), _hsv(0.07, 0.4, 0.2)], (0.3, 0.6))
        greens = [_hsv(0.28, 0.6, 0.2), _hsv(rng.uniform(0.2, 0.33), 0.6, 0.5), _hsv(0.25, 0.5, 0.35)]
        canopy = b.material("dots", greens, (0.35, 0.42, 0.85), 0.0)
        grass = b.material("plaster", [_hsv(0.25, 0.55, 0.35), _hsv(0.22, 0.5, 0.5)], (0.8, 0.8), 0.0)
        stone = pal.muted(v=(0.55, 0.85), s=(0.05, 0.2))
        stone_material = b.material("tiles", [stone, pal.shade(stone, 0.9), pal.shade(stone, 0.7)],
                                    (0.8, 0.4, 0.02, 0.8))
        metal = b.material("plaster", [[0.2, 0.22, 0.24], [0.3, 0.3, 0.32]], (0.3, 0.3))
        wood = _wood_material(b, pal)
        placed: list[tuple[float, float, float]] = []

        def spot(radius, margin=3.0, tries=60):
            for _ in range(tries):
                x = rng.uniform(-half_x + margin + radius, half_x - margin - radius)
                y = rng.uniform(-half_y + margin + radius, half_y - margin - radius)
                if all(math.hypot(x - a, y - c) > radius + r + 3.0 for a, c, r in placed):
                    placed.append((x, y, radius))
                    return x, y
            return None

        if kind == "plaza":
            base = rng.uniform(8, 12)
            b.add_box((0, 0, 0.5), (base, base, 1.0), stone_material)
            placed.append((0.0, 0.0, base * 0.75))
            tower_h = rng.uniform(12, 22)
            b.add_box((0, 0, 1 + tower_h / 2), (base * 0.3, base * 0.3, tower_h),
                      b.material("stripes", [stone, pal.shade(stone, 0.8)], (math.pi / 2, 1.0, 0.8)))
            b.add_box((0, 0, 1 + tower_h + 1), (base * 0.45, base * 0.45, 2), stone_material)
        if kind == "courtyard":
            fountain = spot(3.5)
            if fountain is not None:
                w = rng.uniform(4, 6)
                b.add_box((fountain[0], fountain[1], 0.3), (w, w, 0.6), stone_material)
                water = b.material("plaster", [_hsv(0.55, 0.5, 0.45), _hsv(0.55, 0.3, 0.7)], (0.5, 0.8), 0.0)
                b.add_box((fountain[0], fountain[1], 0.605), (w - 0.5, w - 0.5, 0.01), water, casts_shadow=False)
                b.add_box((fountain[0], fountain[1], 1.2), (0.6, 0.6, 2.4), stone_material)
            for _ in range(int(rng.integers(1, 3))):
                lawn = spot(6)
                if lawn is not None:
                    b.add_box((lawn[0], lawn[1], 0.02), (rng.uniform(6, 10), rng.uniform(6, 10), 0.04), grass,
                              casts_shadow=False, obstacle=False)
                    placed[-1] = (lawn[0], lawn[1], 1.0)
        trees = {"courtyard": (4, 8), "plaza": (6, 12), "street": (6, 12)}[kind]
        for _ in range(int(rng.integers(*trees))):
            if kind == "street":
                x, y = rng.uniform(-half_x + 3, half_x - 3), rng.choice([-1, 1]) * (half_y - 1.5)
            else:
                where = spot(1.5)
                if where is None:
                    continue
                x, y = where
            h = rng.uniform(2.2, 3.0)
            b.add_box((x, y, h / 2), (0.35, 0.35, h), trunk)
            c = rng.uniform(2.5, 4.5)
            b.add_box((x, y, h + c / 2 - 0.2), (c, c, c * rng.uniform(0.7, 1.0)), canopy, obstacle=False)
        for _ in range(int(rng.integers(3, 7))):
            where = spot(1.5)
            if where is None:
                continue
            yaw = float(rng.choice([0.0, math.pi / 2]))
            b.add_box((where[0], where[1], 0.23), (1.8, 0.5, 0.46), wood, yaw=yaw)
        for _ in range(int(rng.integers(1, 3))):
            where = spot(2.5)
            if where is None:
                continue
            w, d, h = rng.uniform(2.5, 4), rng.uniform(2, 3), rng.uniform(2.4, 3.0)
            body = b.material("plaster", [pal.bright(v=(0.4, 0.8), s=(0.3, 0.7)), pal.muted()], (0.8, 0.4))
            awning = b.material("stripes", [pal.bright(), [0.95, 0.95, 0.92]], (0.0, 0.5, 0.5))
            b.add_box((where[0], where[1], h / 2), (w, d, h), body,
                      faces={"top": awning, "-y": _poster(b, pal, w, h), "+x": _poster(b, pal, d, h)})
        if kind == "street":
            for _ in range(int(rng.integers(4, 9))):
                x = rng.uniform(-half_x + 5, half_x - 5)
                y = rng.choice([-1, 1]) * (half_y - 3.5)
                paint = b.material("plaster", [pal.bright(v=(0.3, 0.9), s=(0.2, 0.8)), pal.muted()], (0.6, 0.3))
                glass = b.material("plaster", [[0.1, 0.12, 0.15], [0.2, 0.22, 0.25]], (0.3, 0.3), 0.0)
                b.add_box((x, y, 0.5), (4.2, 1.8, 0.7), paint)
                b.add_box((x - 0.2, y, 1.15), (2.2, 1.6, 0.6), glass)
        for _ in range(int(rng.integers(3, 8))):
            x, y = rng.uniform(-half_x + 2, half_x - 2), rng.choice([-1, 1]) * (half_y - 1.0)
            if rng.uniform() < 0.5 and kind != "street":
                x, y = rng.choice([-1, 1]) * (half_x - 1.0), rng.uniform(-half_y + 2, half_y - 2)
            b.add_box((x, y, 2.0), (0.15, 0.15, 4.0), metal)
            b.add_box((x, y, 4.1), (0.5, 0.5, 0.25), metal)
        hue = rng.uniform(0.55, 0.62)
        sky = (_hsv(hue, 0.15, 0.95), _hsv(hue, rng.uniform(0.35, 0.6), rng.uniform(0.75, 0.9)), (1.0, 1.0, 1.0))
        elevation, azimuth = math.radians(rng.uniform(30, 55)), rng.uniform(0, 2 * math.pi)
        sun = (math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation))
        walk = WalkSpace(lo=np.array([-half_x, -half_y]), hi=np.array([half_x, half_y]), margin=2.0,
                         heights=(1.45, 1.85), step=0.8 if kind != "street" else 1.0,
                         look_lo=np.array([-half_x - 5, -half_y - 5, 0.5]),
                         look_hi=np.array([half_x + 5, half_y + 5, 8.0]), min_view=10.0)
        boxes = b.boxes[1:]
        lo = np.min([bx["centre"] - bx["half"] for bx in boxes], axis=0)
        hi = np.max([bx["centre"] + bx["half"] for bx in boxes], axis=0)
        lo[2] = 0.0
        return b.build(walk, light=sun, light_colour=(0.75, 0.7, 0.6), ambient=(0.38, 0.4, 0.46), sky=sky,
                       extent=(lo, hi))

    return build


#: Scene kind → (generator(name, rng) -> Scene, indoor/outdoor).
SCENE_KINDS = {
    "office": (_room("office"), "indoor"),
    "kitchen": (_room("kitchen"), "indoor"),
    "lounge": (_room("lounge"), "indoor"),
    "hall": (_hall, "indoor"),
    "courtyard": (_outdoor("courtyard"), "outdoor"),
    "plaza": (_outdoor("plaza"), "outdoor"),
    "street": (_outdoor("street"), "outdoor"),
}


def scene_name(kind: str, index: int) -> str:
    """``office_a``, ``courtyard_b``, …: the kind and a letter for the scene's position."""
    letters = ""
    index += 1
    while index > 0:
        index, rest = divmod(index - 1, 26)
        letters = chr(ord("a") + rest) + letters
    return f"{kind}_{letters}"


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, *keys]))


def build_scene(kind: str, index: int, seed: int = 0) -> Scene:
    """Scene number ``index`` of a data set (its layout depends on ``seed``, ``index`` and ``kind``).

    A layout whose largest connected walkable region is under :data:`MIN_WALKABLE` of its
    floor (furniture crowding a small kitchen, say) is drawn again with the next sub-seed, so
    every scene leaves the camera room to move.
    """
    if kind not in SCENE_KINDS:
        raise C2FError(f"unknown scene kind '{kind}': expected one of {', '.join(SCENE_KINDS)}")
    generator, _ = SCENE_KINDS[kind]
    for attempt in range(20):
        scene = generator(scene_name(kind, index), _rng(seed, index, list(SCENE_KINDS).index(kind), 1, attempt))
        if walkable_fraction(scene.walk) >= MIN_WALKABLE:
            return scene
    raise RuntimeError(f"scene {scene.name}: no layout with enough free space in 20 attempts")


#: Smallest share of a scene's floor rectangle that its largest connected free region may have.
MIN_WALKABLE = 0.2


def walkable_fraction(walk: WalkSpace, cells: int = 64) -> float:
    """Share of the floor rectangle covered by its largest connected free region (on a grid)."""
    xs = np.linspace(walk.lo[0], walk.hi[0], cells)
    ys = np.linspace(walk.lo[1], walk.hi[1], cells)
    grid = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    free = walk.is_free(grid).reshape(cells, cells).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(free, connectivity=4)
    if count <= 1:
        return 0.0
    return float(stats[1:, cv2.CC_STAT_AREA].max()) / (cells * cells)


# ---------------------------------------------------------------------------------------------
# Camera trajectories
# ---------------------------------------------------------------------------------------------

def _catmull_rom(points: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Uniform Catmull-Rom spline through ``points`` (K×D), evaluated at ``params`` in [0, K-1]."""
    padded = np.concatenate([2 * points[:1] - points[1:2], points, 2 * points[-1:] - points[-2:-1]])
    i = np.clip(np.floor(params).astype(np.int64), 0, len(points) - 2)
    s = (params - i)[:, None]
    p0, p1, p2, p3 = padded[i], padded[i + 1], padded[i + 2], padded[i + 3]
    return 0.5 * (2 * p1 + (p2 - p0) * s + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s ** 2
                  + (3 * p1 - p0 - 3 * p2 + p3) * s ** 3)


def _smooth_noise(count: int, rng: np.random.Generator, knots_every: float) -> np.ndarray:
    """A smooth random curve in about [-1, 1] over ``count`` frames (spline through random knots)."""
    knots = max(2, int(math.ceil(count / knots_every)) + 1)
    values = rng.uniform(-1, 1, (knots, 1))
    return _catmull_rom(values, np.linspace(0, knots - 1, count))[:, 0]


def _smooth(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing over frames (edges padded with the end values)."""
    radius = int(math.ceil(3 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    padded = np.concatenate([np.full(radius, values[0]), values, np.full(radius, values[-1])])
    return np.convolve(padded, kernel / kernel.sum(), mode="valid")


def look_rotation(yaw, pitch, roll) -> np.ndarray:
    """Camera-to-world rotations (…×3×3) of a camera looking along heading ``yaw`` (from +x
    towards +y), tilted up by ``pitch`` and rolled by ``roll`` (radians), in the z-up world.
    Columns: camera x (right), y (down), z (forward) in world coordinates."""
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (yaw, pitch, roll)))
    forward = np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)], -1)
    right = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], -1)
    down = np.cross(forward, right)
    c, s = np.cos(roll)[..., None], np.sin(roll)[..., None]
    right, down = c * right + s * down, c * down - s * right
    return np.stack([right, down, forward], -1)


#: Largest heading change per frame that a look-at keyframe may ask for (radians).
MAX_TURN_PER_FRAME = math.radians(5.0)


def _next_waypoint(walk: WalkSpace, waypoints: list, rng: np.random.Generator, count: int = 256):
    """A random free point at least a quarter of the scene away from the last waypoint, joined
    to it by a free straight segment, preferably without a hairpin turn (> ~110°); None if
    none of ``count`` candidates qualifies."""
    last = waypoints[-1]
    candidates = rng.uniform(walk.lo, walk.hi, (count, 2))
    offset = candidates - last
    step = np.linalg.norm(offset, axis=1)
    ok = (step >= 0.25 * walk.size) & walk.is_free(candidates)
    index = np.nonzero(ok)[0]
    if len(index) == 0:
        return None
    along = np.linspace(0, 1, 25)
    segments = last + along[None, :, None] * offset[index, None, :]
    index = index[walk.is_free(segments.reshape(-1, 2)).reshape(len(index), -1).all(axis=1)]
    if len(index) == 0:
        return None
    if len(waypoints) >= 2:
        before = last - waypoints[-2]
        gentle = index[offset[index] @ before >= -0.35 * np.linalg.norm(before) * step[index]]
        if len(gentle):
            index = gentle
    return candidates[index[0]]


def look_targets(scene: Scene, rng: np.random.Generator, count: int = 5) -> np.ndarray:
    """A scene's points of interest (count×3): the places every sequence of the scene looks at.

    People filming a room keep pointing the camera at the same things; sharing the look-at
    targets between sequences gives the held-out sequences viewpoints (position *and* heading)
    that the training sequences also saw, as in 7-Scenes, instead of headings drawn afresh.
    """
    return rng.uniform(scene.walk.look_lo, scene.walk.look_hi, (count, 3))


def camera_trajectory(scene: Scene, frames: int, rng: np.random.Generator, targets: np.ndarray | None = None) -> np.ndarray:
    """Camera-to-world poses (frames×4×4) of a handheld walk through the scene's free space.

    With ``targets`` (see :func:`look_targets`) each waypoint looks at one of them, jittered by
    5% of the scene's size; without, at a random point of the look-at box.

    A spline through random waypoints, each reachable from the previous by a straight free
    segment, is resampled at equal arc length (``walk.step`` metres apart). The camera looks
    towards random targets at least ``walk.min_view`` away, interpolated smoothly, with small
    pitch, a little roll and handheld wobble; the height drifts smoothly.
    """
    walk = scene.walk
    length = walk.step * (frames - 1)
    size = walk.size
    best = None
    for _attempt in range(40):
        starts = rng.uniform(walk.lo, walk.hi, (500, 2))
        free = np.nonzero(walk.is_free(starts))[0]
        if len(free) == 0:
            raise RuntimeError(f"no free space for the camera in scene {scene.name}")
        waypoints = [starts[free[0]]]
        travelled = 0.0
        while travelled < length * 1.05 and len(waypoints) < 60:
            candidate = _next_waypoint(walk, waypoints, rng)
            if candidate is None:
                break
            travelled += float(np.linalg.norm(candidate - waypoints[-1]))
            waypoints.append(candidate)
        if len(waypoints) < 2:
            continue
        points = np.array(waypoints)
        dense_params = np.linspace(0, len(points) - 1, 200 * (len(points) - 1) + 1)
        dense = _catmull_rom(points, dense_params)
        blocked = np.nonzero(~walk.is_free(dense, 0.7 * walk.margin))[0]
        if len(blocked):
            # keep the free part before the first waypoint leg the spline cuts through an obstacle
            keep = int(dense_params[blocked[0]])  # waypoints 0..keep are reached freely
            if keep < 1:
                continue
            points = points[: keep + 1]
            dense_params = np.linspace(0, len(points) - 1, 200 * (len(points) - 1) + 1)
            dense = _catmull_rom(points, dense_params)
            if not np.all(walk.is_free(dense, 0.7 * walk.margin)):
                continue
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
        if best is None or arc[-1] > best[3][-1]:
            best = (points, dense_params, dense, arc)
        if arc[-1] >= length:
            break
    if best is None:
        raise RuntimeError(f"could not plan a camera path in scene {scene.name}")
    points, dense_params, dense, arc = best
    wanted = np.linspace(0, min(length, arc[-1]), frames)
    params = np.interp(wanted, arc, dense_params)
    xy = _catmull_rom(points, params)

    # Look-at targets, one per waypoint. Headings are interpolated linearly in arc length, with
    # each keyframe's turn limited to MAX_TURN_PER_FRAME per frame of the leg before it, then
    # smoothed: a Gaussian average of a rate-limited curve stays rate-limited.
    key_arc = np.interp(np.arange(len(points)), dense_params, arc)
    yaws, pitches = [], []
    mean_height = rng.uniform(*walk.heights)
    for k, point in enumerate(points):
        for attempt in range(100):
            if targets is not None and attempt < 50:
                target = targets[rng.integers(len(targets))] + rng.normal(0.0, 0.05 * size, 3) * [1, 1, 0.3]
            else:
                target = rng.uniform(walk.look_lo, walk.look_hi)
            offset = target[:2] - point
            if np.linalg.norm(offset) >= walk.min_view:
                break
        yaw = math.atan2(offset[1], offset[0])
        if yaws:
            turn = (yaw - yaws[-1] + math.pi) % (2 * math.pi) - math.pi
            limit = MAX_TURN_PER_FRAME * max((key_arc[k] - key_arc[k - 1]) / walk.step, 1.0)
            yaw = yaws[-1] + float(np.clip(turn, -limit, limit))
        yaws.append(yaw)
        pitches.append(math.atan2(target[2] - mean_height, np.linalg.norm(offset)))
    yaw = _smooth(np.interp(wanted, key_arc, yaws), 3.0) + math.radians(4) * _smooth_noise(frames, rng, 12)
    pitch = np.clip(_smooth(np.interp(wanted, key_arc, pitches), 3.0), math.radians(-20), math.radians(12))
    pitch = pitch + math.radians(3) * _smooth_noise(frames, rng, 10)
    roll = math.radians(3) * _smooth_noise(frames, rng, 15)
    low, high = walk.heights
    height = np.clip(mean_height + 0.5 * (high - low) * 0.5 * _smooth_noise(frames, rng, 20), low, high)
    poses = np.zeros((frames, 4, 4))
    poses[:, :3, :3] = look_rotation(yaw, pitch, roll)
    poses[:, :2, 3] = xy
    poses[:, 2, 3] = height
    poses[:, 3, 3] = 1.0
    return poses


# ---------------------------------------------------------------------------------------------
# Photometric effects
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Photometric:
    """Per-sequence camera response: exposure gain and white balance, a slow exposure drift,
    vignetting strength, lens blur and sensor noise level."""

    gain: float
    white_balance: tuple[float, float, float]
    drift: float
    drift_phase: float
    vignetting: float
    blur_sigma: float
    noise_sigma: float

    @staticmethod
    def draw(rng: np.random.Generator) -> "Photometric":
        return Photometric(gain=float(rng.uniform(0.8, 1.2)),
                           white_balance=tuple(float(x) for x in np.clip(1 + rng.normal(0, 0.05, 3), 0.85, 1.15)),
                           drift=float(rng.uniform(0.0, 0.08)), drift_phase=float(rng.uniform(0, 2 * math.pi)),
                           vignetting=float(rng.uniform(0.1, 0.35)), blur_sigma=float(rng.uniform(0.3, 0.7)),
                           noise_sigma=float(rng.uniform(0.004, 0.012)))

    def apply(self, rgb: np.ndarray, frame: int, frames: int, rng: np.random.Generator) -> np.ndarray:
        height, width = rgb.shape[:2]
        gain = self.gain * (1 + self.drift * math.sin(2 * math.pi * frame / max(frames, 1) + self.drift_phase))
        y, x = np.mgrid[0:height, 0:width]
        half_w, half_h = (width - 1) / 2, (height - 1) / 2
        radius2 = ((x - half_w) ** 2 + (y - half_h) ** 2) / (half_w ** 2 + half_h ** 2)  # 1 in the corners
        image = rgb * (gain * np.array(self.white_balance))[None, None] * (1 - self.vignetting * radius2)[..., None]
        image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), self.blur_sigma)
        return image + rng.normal(0, self.noise_sigma, image.shape)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8)


def depth_to_millimetres(depth: np.ndarray) -> np.ndarray:
    """z-depth in metres → 16-bit millimetres, ``INVALID_DEPTH`` where nothing was hit or too far."""
    millimetres = np.round(np.where(np.isfinite(depth), depth, 0) * 1000.0)
    valid = np.isfinite(depth) & (millimetres < INVALID_DEPTH) & (millimetres > 0)
    return np.where(valid, millimetres, INVALID_DEPTH).astype(np.uint16)


def format_pose(matrix: np.ndarray) -> str:
    """7-Scenes' pose text: four lines of four tab-separated numbers."""
    return "".join("\t".join(f"{value:.9e}" for value in row) + "\n" for row in matrix)


# ---------------------------------------------------------------------------------------------
# Data sets
# ---------------------------------------------------------------------------------------------

def resolve_settings(preset="tiny", num_scenes=None, sequences=None, frames=None, width=None,
                     height=None, photometric=None, frame_stride=None) -> dict:
    """A preset's settings with the given overrides, checked (bad values are user errors)."""
    if preset not in SYNTH_PRESETS:
        raise C2FError(f"unknown synthetic preset '{preset}': expected one of {', '.join(SYNTH_PRESETS)}")
    settings = json.loads(json.dumps(SYNTH_PRESETS[preset]))
    kinds = list(settings["scenes"])
    if num_scenes is not None:
        if int(num_scenes) < 1:
            raise C2FError(f"--scenes must be at least 1, got {num_scenes}")
        order = kinds + [k for k in SCENE_KINDS if k not in kinds]
        settings["scenes"] = [order[i % len(order)] for i in range(int(num_scenes))]
    unknown = [k for k in settings["scenes"] if k not in SCENE_KINDS]
    if unknown:
        raise C2FError(f"preset '{preset}': unknown scene kind(s) {', '.join(unknown)} "
                       f"(known: {', '.join(SCENE_KINDS)})")
    if sequences is not None:
        settings["sequences"] = int(sequences)
    if settings["sequences"] < 2:
        raise C2FError(f"--sequences must be at least 2 (one is held out for testing), got {settings['sequences']}")
    settings["test_sequences"] = max(1, min(int(settings["test_sequences"]), settings["sequences"] - 1))
    if frames is not None:
        settings["frames"] = int(frames)
    if settings["frames"] < 2:
        raise C2FError(f"--frames must be at least 2, got {settings['frames']}")
    if width is not None and height is None:
        height = int(round(int(width) * 3 / 4))
    if height is not None and width is None:
        width = int(round(int(height) * 4 / 3))
    if width is not None:
        settings["width"], settings["height"] = int(width), int(height)
    if not (8 <= settings["width"] <= 4096 and 8 <= settings["height"] <= 4096):
        raise C2FError(f"--width/--height must be between 8 and 4096 pixels, "
                       f"got {settings['width']}×{settings['height']}")
    if photometric is not None:
        settings["photometric"] = bool(photometric)
    if frame_stride is not None:
        settings["frame_stride"] = int(frame_stride)
    if settings.setdefault("frame_stride", 1) < 1:
        raise C2FError(f"--frame-stride must be at least 1, got {settings['frame_stride']}")
    return settings


def _clear_previous_render(out: Path) -> None:
    """Refuse a folder with foreign content; remove a previous synthetic render's own files."""
    if not out.exists():
        return
    if not out.is_dir():
        raise C2FError(f"{out}: exists and is not a folder")
    entries = list(out.iterdir())
    if not entries:
        return
    manifest = out / MANIFEST_FILE
    if not manifest.is_file():
        raise C2FError(f"{out}: folder is not empty and holds no synthetic render ({MANIFEST_FILE}); "
                       f"choose a new or empty folder")
    try:
        previous = json.loads(manifest.read_text(encoding="utf-8"))
        names = list(previous["scene_names"])
    except (OSError, ValueError, KeyError, TypeError):
        raise C2FError(f"{manifest}: unreadable manifest of a previous render; remove {out} by hand") from None
    for name in names:
        if (out / name).is_dir():
            shutil.rmtree(out / name)
    for file in ("camera.json", "scenes.json", "train.csv", "test.csv", MANIFEST_FILE):
        if (out / file).is_file():
            (out / file).unlink()


def render_dataset(out_dir, preset="tiny", seed=0, num_scenes=None, sequences=None, frames=None, width=None,
                   height=None, photometric=None, progress=False, frame_stride=None) -> Path:
    """Render a preset's scenes into ``out_dir`` in the 7-Scenes layout and return ``out_dir``.

    Writes ``SCENE/seq-NN/frame-XXXXXX.{color.png,depth.png,pose.txt}``, ``SCENE/TrainSplit.txt``
    and ``TestSplit.txt``, and at the root ``camera.json`` (width, height, fx, fy, cx, cy),
    ``scenes.json`` (each scene's name, kind, extent in metres, frame counts and splits),
    ``synthetic.json`` (preset, seed, settings, renderer version) and ``train.csv`` / ``test.csv``
    (the labels, as :func:`~c2f.data.sevenscenes.prepare_7scenes` reads them off the folder).
    A folder holding a previous synthetic render is replaced; one with other content is
    refused. Frames are rendered one after the other: numpy's many small operations per frame
    gain nothing from threads, and worker processes would cost more to start than ``tiny`` takes.
    """
    from c2f.data.labels import write_labels
    from c2f.data.sevenscenes import prepare_7scenes

    settings = resolve_settings(preset, num_scenes, sequences, frames, width, height, photometric, frame_stride)
    out = Path(out_dir)
    _clear_previous_render(out)
    out.mkdir(parents=True, exist_ok=True)
    camera = Camera.like_7scenes(settings["width"], settings["height"])
    total = len(settings["scenes"]) * settings["sequences"] * settings["frames"]
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, unit="frame", desc=f"synth {preset}", mininterval=0.5)
    described = []
    try:
        for index, kind in enumerate(settings["scenes"]):
            described.append(_render_scene(out, build_scene(kind, index, seed), index, seed, settings, camera, bar))
    finally:
        if bar is not None:
            bar.close()

    _write_json(out / "camera.json", camera.as_json())
    _write_json(out / "scenes.json", {"world_frame": "metres, z up, floor or ground at z = 0",
                                      "scenes": described})
    labels = prepare_7scenes(out, scenes=[d["name"] for d in described])
    for split in ("train", "test"):
        write_labels(labels.select(split=split), out / f"{split}.csv")
    _write_json(out / MANIFEST_FILE, _manifest(preset, seed, settings, [d["name"] for d in described]))
    return out


def _render_scene(out: Path, scene: Scene, index: int, seed: int, settings: dict, camera: Camera, bar) -> dict:
    """Every sequence of one scene, its split files; returns its ``scenes.json`` entry."""
    count, frames = settings["sequences"], settings["frames"]
    scene_dir = out / scene.name
    numbers = list(range(1, count + 1))
    test = sorted(int(n) for n in _rng(seed, index, 2).choice(numbers, settings["test_sequences"], replace=False))
    train = [n for n in numbers if n not in test]
    rays = camera.rays()
    targets = look_targets(scene, _rng(seed, index, 6))
    positions = []
    for number in numbers:
        seq_dir = scene_dir / f"seq-{number:02d}"
        seq_dir.mkdir(parents=True, exist_ok=True)
        # Every ``frame_stride``-th pose of a longer walk: a short sequence still sweeps the whole
        # scene (as a 7-Scenes sequence of ~1000 frames does), so held-out sequences revisit the
        # places the training sequences saw instead of wandering into unseen corners.
        stride = settings["frame_stride"]
        poses = camera_trajectory(scene, (frames - 1) * stride + 1, _rng(seed, index, 3, number),
                                  targets)[::stride]
        positions.append(poses[:, :3, 3])
        photo = Photometric.draw(_rng(seed, index, 4, number)) if settings["photometric"] else None
        for frame, pose in enumerate(poses):
            view = render_view(scene, camera, pose, rays)
            rgb = view.rgb if photo is None else photo.apply(view.rgb, frame, frames,
                                                             _rng(seed, index, 5, number, frame))
            write_frame(seq_dir / f"frame-{frame:06d}", rgb, view.depth, pose)
            if bar is not None:
                bar.update(1)
    (scene_dir / "TrainSplit.txt").write_text("".join(f"sequence{n}\n" for n in train), encoding="utf-8", newline="\n")
    (scene_dir / "TestSplit.txt").write_text("".join(f"sequence{n}\n" for n in test), encoding="utf-8", newline="\n")
    positions = np.concatenate(positions)
    info = scene.describe()
    info.update({"sequences": count, "frames_per_sequence": frames, "frames": count * frames,
                 "train_sequences": [f"seq-{n:02d}" for n in train], "test_sequences": [f"seq-{n:02d}" for n in test],
                 "camera_extent_m": [round(float(x), 3) for x in positions.max(0) - positions.min(0)]})
    return info


def write_frame(stem: Path, rgb: np.ndarray, depth: np.ndarray, pose: np.ndarray) -> None:
    """``stem.color.png`` (8-bit, RGB on disk: OpenCV writes BGR arrays), ``stem.depth.png``
    (16-bit millimetres) and ``stem.pose.txt``."""
    cv2.imwrite(f"{stem}.color.png", cv2.cvtColor(to_uint8(rgb), cv2.COLOR_RGB2BGR), _PNG_PARAMS)
    cv2.imwrite(f"{stem}.depth.png", depth_to_millimetres(depth), _PNG_PARAMS)
    with open(f"{stem}.pose.txt", "w", encoding="utf-8", newline="\n") as handle:
        handle.write(format_pose(pose))


def _manifest(preset, seed, settings, names) -> dict:
    return {"format": "c2f synthetic 7-Scenes layout", "renderer_version": RENDERER_VERSION,
            "preset": preset, "seed": int(seed), "settings": settings, "scene_names": names}


def _write_json(path: Path, data) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n", encoding="utf-8", newline="\n")


def default_cache_root() -> Path:
    """``$C2F_DATA_CACHE`` if set, else ``<repository>/data/cache``."""
    if os.environ.get("C2F_DATA_CACHE"):
        return Path(os.environ["C2F_DATA_CACHE"])
    return Path(__file__).resolve().parents[2] / "data" / "cache"


def ensure_rendered(preset="tiny", seed=0, cache_root=None, progress=False) -> Path:
    """The folder of preset ``preset`` rendered with ``seed``, rendering it only if the cache
    lacks it (or holds it from another renderer version or other settings).

    The render goes into a temporary sibling folder that is renamed into place at the end, so an
    interrupted render never leaves a half-written cache; its ``synthetic.json`` is the marker.
    """
    settings = resolve_settings(preset)
    root = Path(cache_root) if cache_root is not None else default_cache_root()
    target = root / f"synthetic-{preset}-seed{int(seed)}"
    if _cache_is_valid(target, preset, seed, settings):
        return target
    root.mkdir(parents=True, exist_ok=True)
    temporary = root / f".{target.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        render_dataset(temporary, preset=preset, seed=seed, progress=progress)
        if target.exists():
            if _cache_is_valid(target, preset, seed, settings):  # another process finished first
                shutil.rmtree(temporary)
                return target
            shutil.rmtree(target)
        os.replace(temporary, target)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    return target


def _cache_is_valid(folder: Path, preset, seed, settings) -> bool:
    manifest = folder / MANIFEST_FILE
    if not manifest.is_file():
        return False
    try:
        data = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return data == _manifest(preset, seed, settings, data.get("scene_names"))
