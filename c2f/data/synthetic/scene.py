"""Scenes: textured boxes with materials and decals, a light, and the space a camera may walk in.

**World frame.** Metres, z up, the floor (or ground) at z = 0; a room's floor is centred on the
origin, an outdoor scene's open space too. Each scene is a list of boxes (axis-aligned, or turned
about the vertical axis), possibly one "shell" box seen from inside (a room's walls, floor and
ceiling). Outdoor scenes have a ground slab and a sky (rays that hit nothing: no depth). A face's
material is a procedural texture (:mod:`~c2f.data.synthetic.textures`) of its own coordinates in
metres; decals paste rectangles of other materials (posters, windows, doors) onto faces.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from c2f.data.synthetic.boxes import rotate_z
from c2f.data.synthetic.shadow import ShadowMap
from c2f.data.synthetic.textures import TEXTURE_NAMES

#: A box's faces in the order of its per-face arrays: two per axis, the negative side first.
FACES = {"-x": 0, "+x": 1, "-y": 2, "+y": 3, "bottom": 4, "top": 5}


@dataclass(frozen=True)
class Side:
    """One of the four vertical sides of a box or a room: the one at ``sign`` (-1 or +1) times the
    half size along the world axis ``axis`` (0: x, 1: y). ``name`` is its key in :data:`FACES`."""

    name: str
    axis: int
    sign: int

    @property
    def along_x(self) -> bool:
        """Whether this side runs along x (the ±y sides)."""
        return self.axis == 1

    @property
    def inward(self) -> tuple[int, int]:
        """The unit (x, y) step from this wall into the room."""
        return self.xy(0, -self.sign)

    @property
    def facing_room(self) -> str:
        """The face that an item backed against this wall turns towards the room."""
        return ("+" if self.sign < 0 else "-") + "xy"[self.axis]

    def xy(self, along, across):
        """(x, y) of a point ``along`` this side and ``across`` on its axis."""
        return (along, across) if self.along_x else (across, along)

    def span(self, size_x, size_y):
        """This side's length on a rectangle of ``size_x`` × ``size_y``."""
        return size_x if self.along_x else size_y

    def box_size(self, length, depth, height) -> tuple:
        """Size (x, y, z) of a box ``length`` along this side and ``depth`` across it."""
        return (*self.xy(length, depth), height)


MINUS_X, PLUS_X, MINUS_Y, PLUS_Y = Side("-x", 0, -1), Side("+x", 0, 1), Side("-y", 1, -1), Side("+y", 1, 1)
#: The four sides in the order of :data:`FACES`.
SIDES = (MINUS_X, PLUS_X, MINUS_Y, PLUS_Y)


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


@dataclass
class Scene:
    """A renderable scene: boxes with per-face materials, decals, a light, maybe a sky.

    Boxes are stored as centre, half size and yaw (turn about +z). A box with ``inside`` set is
    seen from inside (a room's shell). Build one with :class:`SceneBuilder`.
    """

    name: str
    kind: str
    outdoor: bool
    centre: np.ndarray  # B×3
    half: np.ndarray  # B×3
    yaw: np.ndarray  # B
    inside: np.ndarray  # B bool
    casts_shadow: np.ndarray  # B bool
    face_material: np.ndarray  # B×6 material index
    uv_offset: np.ndarray  # B×6×2 texture offsets (metres), so equal materials do not repeat
    texture: np.ndarray  # M texture index into TEXTURE_NAMES
    params: np.ndarray  # M×5
    colours: np.ndarray  # M×3×3
    material_seed: np.ndarray  # M
    decal_box: np.ndarray  # D
    decal_face: np.ndarray  # D
    decal_rect: np.ndarray  # D×4 (u0, v0, u1, v1) in face coordinates
    decal_material: np.ndarray  # D
    decal_border: np.ndarray  # D border width (metres)
    decal_border_colour: np.ndarray  # D×3
    light: np.ndarray  # unit vector towards the light
    light_colour: np.ndarray
    ambient: np.ndarray
    sky: tuple | None  # (horizon colour, zenith colour, cloud colour) or None
    walk: WalkSpace
    extent_lo: np.ndarray
    extent_hi: np.ndarray
    shadow_map: ShadowMap | None = None
    groups: list = field(default_factory=list)
    corners: np.ndarray = field(default=None)  # type: ignore[assignment]  # B×8×3

    def __post_init__(self):
        _prepare_geometry(self)

    @property
    def extent(self) -> np.ndarray:
        """Size (x, y, z) in metres of the modelled part (the ground slab excluded)."""
        return self.extent_hi - self.extent_lo

    def describe(self) -> dict:
        return {
            "name": self.name,
            "kind": self.kind,
            "outdoor": bool(self.outdoor),
            "extent_m": [round(float(e), 3) for e in self.extent],
            "bounds_m": [[round(float(x), 3) for x in self.extent_lo], [round(float(x), 3) for x in self.extent_hi]],
            "walk_area_m": [round(float(x), 3) for x in (self.walk.hi - self.walk.lo)],
            "boxes": int(len(self.centre)),
        }


def _prepare_geometry(scene: Scene) -> None:
    """Group boxes by yaw (rays are turned once per group, then slab-tested against all its
    boxes as axis-aligned ones) and list every box's corners for view-frustum culling."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    local = signs[None] * scene.half[:, None, :]
    corners = np.empty((len(scene.centre), 8, 3))
    for b in range(len(scene.centre)):
        corners[b] = rotate_z(local[b], scene.yaw[b]) + scene.centre[b]
    scene.corners = corners
    scene.groups = []
    for yaw in sorted(set(float(y) for y in scene.yaw)):
        index = np.nonzero(scene.yaw == yaw)[0]
        centre = rotate_z(scene.centre[index], -yaw)  # box centres in the group's turned frame
        scene.groups.append(
            {
                "yaw": yaw,
                "index": index,
                "lo": (centre - scene.half[index]).astype(np.float32),
                "hi": (centre + scene.half[index]).astype(np.float32),
                "inside": scene.inside[index],
            }
        )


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
        self.materials.append((TEXTURE_NAMES.index(texture), params[:4] + [grime], colours, seed))
        return len(self.materials) - 1

    def add_box(
        self,
        centre,
        size,
        material: int,
        yaw: float = 0.0,
        faces: dict | None = None,
        casts_shadow: bool = True,
        obstacle: bool = True,
        inside: bool = False,
    ) -> int:
        face_material = [material] * 6
        for face, value in (faces or {}).items():
            face_material[FACES[face] if isinstance(face, str) else face] = value
        self.boxes.append(
            {
                "centre": np.asarray(centre, dtype=np.float64),
                "half": np.asarray(size, dtype=np.float64) / 2,
                "yaw": float(yaw),
                "faces": face_material,
                "casts_shadow": casts_shadow and not inside,
                "obstacle": obstacle and not inside,
                "inside": inside,
                "uv_offset": self.rng.uniform(0, 20, (6, 2)),
            }
        )
        return len(self.boxes) - 1

    def add_decal(
        self, box: int, face: str, u0, v0, u1, v1, material: int, border: float = 0.0, border_colour=(0.1, 0.1, 0.1)
    ) -> None:
        self.decals.append((box, FACES[face], (u0, v0, u1, v1), material, border, border_colour))

    def build(
        self,
        walk: WalkSpace | None = None,
        light=(0.35, 0.5, 0.8),
        light_colour=(0.55, 0.53, 0.5),
        ambient=(0.5, 0.5, 0.52),
        sky=None,
        extent=None,
        shadow_resolution: int = 1536,
    ) -> Scene:
        """The scene; ``walk`` defaults to the extent's floor rectangle (0.3 m margin, 1.2-1.7 m
        high, 0.1 m steps); ``extent`` (lo, hi) defaults to the bounds of all boxes."""
        centre = np.array([b["centre"] for b in self.boxes]).reshape(-1, 3)
        half = np.array([b["half"] for b in self.boxes]).reshape(-1, 3)
        yaw = np.array([b["yaw"] for b in self.boxes], dtype=np.float64)
        if extent is None:
            extent = _bounds(centre, half, yaw)
        if walk is None:
            walk = _floor_walk(extent)
        self._mark_obstacles(walk)
        light = np.asarray(light, dtype=np.float64)
        light = light / np.linalg.norm(light)
        scene = Scene(
            name=self.name,
            kind=self.kind,
            outdoor=self.outdoor,
            centre=centre,
            half=half,
            yaw=yaw,
            **self._box_arrays(),
            **self._material_arrays(),
            **self._decal_arrays(),
            light=light,
            light_colour=np.asarray(light_colour, dtype=np.float64),
            ambient=np.asarray(ambient, dtype=np.float64),
            sky=sky,
            walk=walk,
            extent_lo=np.asarray(extent[0], dtype=np.float64),
            extent_hi=np.asarray(extent[1], dtype=np.float64),
        )
        casters = np.nonzero(scene.casts_shadow)[0]
        if len(casters):
            scene.shadow_map = ShadowMap.build(
                scene.light,
                scene.corners[casters],
                scene.centre[casters],
                scene.half[casters],
                scene.yaw[casters],
                shadow_resolution,
            )
        return scene

    def _mark_obstacles(self, walk: WalkSpace) -> None:
        """Give ``walk`` the footprints of the obstacles a walker could bump into (those starting
        below 2 m)."""
        obstacles = [b for b in self.boxes if b["obstacle"] and b["centre"][2] - b["half"][2] < 2.0]
        walk.obstacle_centre = np.array([b["centre"][:2] for b in obstacles]).reshape(-1, 2)
        walk.obstacle_half = np.array([b["half"][:2] for b in obstacles]).reshape(-1, 2)
        walk.obstacle_yaw = np.array([b["yaw"] for b in obstacles], dtype=np.float64)

    def _box_arrays(self) -> dict:
        boxes = self.boxes
        return {
            "inside": np.array([b["inside"] for b in boxes], dtype=bool),
            "casts_shadow": np.array([b["casts_shadow"] for b in boxes], dtype=bool),
            "face_material": np.array([b["faces"] for b in boxes], dtype=np.int64).reshape(-1, 6),
            "uv_offset": np.array([b["uv_offset"] for b in boxes]).reshape(-1, 6, 2),
        }

    def _material_arrays(self) -> dict:
        materials = self.materials
        return {
            "texture": np.array([m[0] for m in materials], dtype=np.int64),
            "params": np.array([m[1] for m in materials], dtype=np.float64).reshape(-1, 5),
            "colours": np.array([m[2] for m in materials], dtype=np.float64).reshape(-1, 3, 3),
            "material_seed": np.array([m[3] for m in materials], dtype=np.int64),
        }

    def _decal_arrays(self) -> dict:
        decals = self.decals

        def integers(column):  # an empty list would make a float array
            return np.array([d[column] for d in decals], dtype=np.int64) if decals else np.zeros(0, dtype=np.int64)

        return {
            "decal_box": integers(0),
            "decal_face": integers(1),
            "decal_rect": np.array([d[2] for d in decals], dtype=np.float64).reshape(-1, 4),
            "decal_material": integers(3),
            "decal_border": np.array([d[4] for d in decals], dtype=np.float64),
            "decal_border_colour": np.array([d[5] for d in decals], dtype=np.float64).reshape(-1, 3),
        }


def _bounds(centre, half, yaw) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the axis-aligned bounding box of all boxes."""
    c, s = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
    reach = np.stack([c * half[:, 0] + s * half[:, 1], s * half[:, 0] + c * half[:, 1], half[:, 2]], 1)
    return np.min(centre - reach, axis=0), np.max(centre + reach, axis=0)


def _floor_walk(extent) -> WalkSpace:
    """The default walk space: the extent's floor rectangle."""
    lo, hi = np.asarray(extent[0], dtype=np.float64), np.asarray(extent[1], dtype=np.float64)
    return WalkSpace(
        lo=lo[:2].copy(),
        hi=hi[:2].copy(),
        margin=0.3,
        heights=(1.2, 1.7),
        step=0.1,
        look_lo=lo.copy(),
        look_hi=hi.copy(),
        min_view=1.0,
    )
