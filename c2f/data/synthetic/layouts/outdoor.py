"""Outdoor scenes of Cambridge Landmarks' scale: courtyard, plaza and street.

An open space paved to the horizon, lined with buildings (window facades, flat roofs, sometimes a
tower), holding trees, benches, kiosks and lamp posts under a sky and a sun. What differs between
the kinds is one :class:`_OutdoorStyle` each: a courtyard (~50 m) is enclosed by buildings and has
a fountain and lawns, a plaza (~70 m) is open with a monument in the middle, a street (~100 m
long) has buildings along its two long sides, closed ends, trees in rows and parked cars.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from c2f.data.synthetic.layouts.materials import Palette, hsv, poster_material, wood_material
from c2f.data.synthetic.scene import MINUS_X, MINUS_Y, PLUS_X, PLUS_Y, Scene, SceneBuilder, Side, WalkSpace


class _OpenSpace:
    """The open space (``half_x`` × ``half_y`` either side of the origin) and the things already
    placed in it (centre and radius), to keep them apart."""

    def __init__(self, rng: np.random.Generator, half_x: float, half_y: float):
        self.rng, self.half_x, self.half_y = rng, half_x, half_y
        self.placed: list[tuple[float, float, float]] = []

    def spot(self, radius, margin=3.0, tries=60):
        """A free spot for a thing of ``radius``, at least ``margin`` inside the edges: (x, y) or None."""
        for _ in range(tries):
            x = self.rng.uniform(-self.half_x + margin + radius, self.half_x - margin - radius)
            y = self.rng.uniform(-self.half_y + margin + radius, self.half_y - margin - radius)
            if all(math.hypot(x - a, y - c) > radius + r + 3.0 for a, c, r in self.placed):
                self.placed.append((x, y, radius))
                return x, y
        return None

    def spots(self, count, radius):
        """Free spots for up to ``count`` things of ``radius``, sought one at a time as the caller
        places each thing (those not found are left out)."""
        for _ in range(count):
            where = self.spot(radius)
            if where is not None:
                yield where


@dataclass(frozen=True)
class _OpenSpaceMaterials:
    """The materials of the things in the open space (``stone`` is a colour, the rest material ids)."""

    trunk: int
    canopy: int
    grass: int
    stone: np.ndarray
    stone_blocks: int
    metal: int
    wood: int


def _draw(rng: np.random.Generator, value):
    """``value`` itself, or a uniform draw if it is a (low, high) range."""
    return rng.uniform(*value) if isinstance(value, tuple) else value


def _add_monument(b: SceneBuilder, pal: Palette, materials: _OpenSpaceMaterials, space: _OpenSpace) -> None:
    """A plinth in the middle of the plaza with a striped tower and a cap."""
    rng = b.rng
    base = rng.uniform(8, 12)
    b.add_box((0, 0, 0.5), (base, base, 1.0), materials.stone_blocks)
    space.placed.append((0.0, 0.0, base * 0.75))
    tower_h = rng.uniform(12, 22)
    b.add_box(
        (0, 0, 1 + tower_h / 2),
        (base * 0.3, base * 0.3, tower_h),
        b.material("stripes", [materials.stone, pal.shade(materials.stone, 0.8)], (math.pi / 2, 1.0, 0.8)),
    )
    b.add_box((0, 0, 1 + tower_h + 1), (base * 0.45, base * 0.45, 2), materials.stone_blocks)


def _add_fountain_and_lawns(b: SceneBuilder, pal: Palette, materials: _OpenSpaceMaterials, space: _OpenSpace) -> None:
    rng = b.rng
    fountain = space.spot(3.5)
    if fountain is not None:
        w = rng.uniform(4, 6)
        b.add_box((fountain[0], fountain[1], 0.3), (w, w, 0.6), materials.stone_blocks)
        water = b.material("plaster", [hsv(0.55, 0.5, 0.45), hsv(0.55, 0.3, 0.7)], (0.5, 0.8), 0.0)
        b.add_box((fountain[0], fountain[1], 0.605), (w - 0.5, w - 0.5, 0.01), water, casts_shadow=False)
        b.add_box((fountain[0], fountain[1], 1.2), (0.6, 0.6, 2.4), materials.stone_blocks)
    for _ in range(int(rng.integers(1, 3))):
        lawn = space.spot(6)
        if lawn is not None:
            b.add_box(
                (lawn[0], lawn[1], 0.02),
                (rng.uniform(6, 10), rng.uniform(6, 10), 0.04),
                materials.grass,
                casts_shadow=False,
                obstacle=False,
            )
            space.placed[-1] = (lawn[0], lawn[1], 1.0)  # flat: later things may stand on it, off its middle


@dataclass(frozen=True)
class _OutdoorStyle:
    """What differs between the outdoor kinds; the defaults are an open space lined with buildings
    on all four sides. A (low, high) range is drawn from the scene's generator; a plain number is
    used as it is, without a draw."""

    half_x: tuple[float, float]  # half size of the open space along x (metres)
    half_y: tuple[float, float]
    paving_tile: float | tuple[float, float] = (0.6, 1.2)  # paving stones' size (metres)
    building_sides: tuple[Side, ...] = (MINUS_Y, PLUS_Y, MINUS_X, PLUS_X)  # sides lined with buildings
    block_length: tuple[float, float] = (10, 22)  # a building's length along its side
    block_height: tuple[float, float] = (8, 20)
    lane_chance: float = 0.6  # chance of a lane (a gap) after each building
    setback: float | tuple[float, float] = (0, 2)  # how far the buildings stand back from the open space
    closed_ends: bool = False  # big blocks across both ends, so the view ends in buildings, not bare ground
    centrepiece: Callable[[SceneBuilder, Palette, _OpenSpaceMaterials, _OpenSpace], None] | None = None
    trees: tuple[int, int] = (6, 12)  # range of the number of trees
    trees_in_rows: bool = False  # trees along the long sides (else anywhere free)
    parked_cars: bool = False
    lamps_at_ends: bool = True  # whether lamp posts may also stand along the ±x ends
    step: float = 0.8  # the camera's step between frames (metres)


_OUTDOOR_STYLES = {
    "courtyard": _OutdoorStyle(
        half_x=(20, 28),
        half_y=(17, 24),
        lane_chance=0.4,
        setback=0.0,
        centrepiece=_add_fountain_and_lawns,
        trees=(4, 8),
    ),
    "plaza": _OutdoorStyle(
        half_x=(30, 40), half_y=(26, 34), block_length=(12, 30), block_height=(10, 25), centrepiece=_add_monument
    ),
    "street": _OutdoorStyle(
        half_x=(45, 60),
        half_y=(8, 11),
        paving_tile=0.5,
        building_sides=(MINUS_Y, PLUS_Y),
        closed_ends=True,
        trees_in_rows=True,
        parked_cars=True,
        lamps_at_ends=False,
        step=1.0,
    ),
}


def build_outdoor(kind: str, name: str, rng: np.random.Generator) -> Scene:
    """An outdoor scene of ``kind`` (courtyard, plaza or street), drawn from ``rng``."""
    style = _OUTDOOR_STYLES[kind]
    b = SceneBuilder(name, kind, outdoor=True, rng=rng)
    pal = Palette(rng)
    space = _OpenSpace(rng, rng.uniform(*style.half_x), rng.uniform(*style.half_y))
    _lay_paving(b, pal, style)
    roof = b.material("plaster", [[0.35, 0.33, 0.32], [0.45, 0.43, 0.4]], (2.0, 0.5))
    for side in style.building_sides:
        _line_side_with_buildings(b, pal, style, space, side, roof)
    if style.closed_ends:
        for end in (-1, 1):
            _add_building(
                b, pal, (end * (space.half_x + 25), 0), (20, 2 * space.half_y + 30, rng.uniform(12, 25)), roof
            )
    materials = _open_space_materials(b, pal)
    if style.centrepiece is not None:
        style.centrepiece(b, pal, materials, space)
    _plant_trees(b, style, materials, space)
    _add_benches(b, materials, space)
    _add_kiosks(b, pal, space)
    if style.parked_cars:
        _park_cars(b, pal, space)
    _add_lamp_posts(b, style, materials, space)
    return _light_and_build(b, style, space)


def _lay_paving(b: SceneBuilder, pal: Palette, style: _OutdoorStyle) -> None:
    """A paved ground slab far beyond the open space (it casts no shadow and is no obstacle)."""
    rng = b.rng
    paving_colour = hsv(rng.uniform(0.05, 0.15), rng.uniform(0.05, 0.25), rng.uniform(0.5, 0.75))
    size = _draw(rng, style.paving_tile)
    paving = b.material(
        "tiles",
        [paving_colour, pal.shade(paving_colour, 0.8), pal.shade(paving_colour, 0.6)],
        (size, size * rng.choice([1.0, 0.5]), 0.03, 1.0),
        0.15,
    )
    b.add_box((0, 0, -0.5), (2000, 2000, 1.0), paving, casts_shadow=False, obstacle=False)


def _line_side_with_buildings(
    b: SceneBuilder, pal: Palette, style: _OutdoorStyle, space: _OpenSpace, side: Side, roof: int
) -> None:
    """Buildings one after the other along ``side`` of the open space, with lanes between some;
    along the ±x ends the row runs 8 m past the corners."""
    rng = b.rng
    half_length = side.span(space.half_x, space.half_y)
    overhang = 0 if side.along_x else 8
    position, end = -half_length - overhang, half_length + overhang
    half_across = space.half_y if side.along_x else space.half_x
    while position < end:
        length = rng.uniform(*style.block_length)
        depth = rng.uniform(8, 14)
        h = rng.uniform(*style.block_height)
        gap = rng.uniform(3, 8) if rng.uniform() < style.lane_chance else 0.0
        length = min(length, end - position)
        if length > 4:
            mid = position + length / 2
            setback = _draw(rng, style.setback)
            across = side.sign * (half_across + depth / 2 + setback)
            _add_building(b, pal, side.xy(mid, across), side.box_size(length, depth, h), roof)
        position += length + gap


def _add_building(b: SceneBuilder, pal: Palette, centre_xy, size, roof: int) -> int:
    """A building block: window facades on its four sides, a roof; sometimes a tower on top."""
    rng = b.rng
    wall, windows = _facade(b, pal)
    sx, sy, h = size
    box = b.add_box((centre_xy[0], centre_xy[1], h / 2), (sx, sy, h), windows, faces={"top": roof})
    if rng.uniform() < 0.3 and h > 10:
        tower = (sx * rng.uniform(0.3, 0.5), sy * rng.uniform(0.3, 0.5), rng.uniform(3, 8))
        b.add_box((centre_xy[0], centre_xy[1], h + tower[2] / 2), tower, wall, faces={"top": roof})
    return box


def _facade(b: SceneBuilder, pal: Palette) -> tuple[int, int]:
    """(wall, windows) materials of a building: brick, stone or plaster, with a grid of windows."""
    rng = b.rng
    kind = rng.uniform()
    if kind < 0.35:
        red = hsv(rng.uniform(0.0, 0.08), rng.uniform(0.35, 0.65), rng.uniform(0.4, 0.7))
        wall = b.material("bricks", [red, pal.shade(red, 0.8), [0.7, 0.68, 0.65]], (0.3, 0.09, 0.015, 1.0))
    elif kind < 0.7:
        stone = hsv(rng.uniform(0.08, 0.14), rng.uniform(0.1, 0.35), rng.uniform(0.6, 0.9))
        wall = b.material(
            "tiles",
            [stone, pal.shade(stone, 0.88), pal.shade(stone, 0.7)],
            (rng.uniform(0.6, 1.2), rng.uniform(0.3, 0.5), 0.02, 1.0),
        )
    else:
        plaster = pal.muted(v=(0.55, 0.9), s=(0.1, 0.45))
        wall = b.material("plaster", [plaster, pal.shade(plaster, 0.85)], (1.5, 0.5))
    glass = hsv(rng.uniform(0.5, 0.65), rng.uniform(0.1, 0.4), rng.uniform(0.2, 0.45))
    frame = pal.muted(v=(0.8, 1.0), s=(0.0, 0.15)) if rng.uniform() < 0.6 else pal.muted(v=(0.15, 0.35))
    spacing, floor_height = rng.uniform(2.5, 4.0), rng.uniform(3.0, 3.6)
    windows = b.material(
        "windows",
        [b.materials[wall][2][0], glass, frame],
        (spacing, floor_height, rng.uniform(0.35, 0.6), rng.uniform(0.35, 0.55)),
    )
    return wall, windows


def _open_space_materials(b: SceneBuilder, pal: Palette) -> _OpenSpaceMaterials:
    rng = b.rng
    trunk = b.material("plaster", [hsv(0.07, 0.5, 0.3), hsv(0.07, 0.4, 0.2)], (0.3, 0.6))
    greens = [hsv(0.28, 0.6, 0.2), hsv(rng.uniform(0.2, 0.33), 0.6, 0.5), hsv(0.25, 0.5, 0.35)]
    canopy = b.material("dots", greens, (0.35, 0.42, 0.85), 0.0)
    grass = b.material("plaster", [hsv(0.25, 0.55, 0.35), hsv(0.22, 0.5, 0.5)], (0.8, 0.8), 0.0)
    stone = pal.muted(v=(0.55, 0.85), s=(0.05, 0.2))
    stone_blocks = b.material("tiles", [stone, pal.shade(stone, 0.9), pal.shade(stone, 0.7)], (0.8, 0.4, 0.02, 0.8))
    metal = b.material("plaster", [[0.2, 0.22, 0.24], [0.3, 0.3, 0.32]], (0.3, 0.3))
    return _OpenSpaceMaterials(trunk, canopy, grass, stone, stone_blocks, metal, wood_material(b, pal))


def _plant_trees(b: SceneBuilder, style: _OutdoorStyle, materials: _OpenSpaceMaterials, space: _OpenSpace) -> None:
    rng = b.rng
    for _ in range(int(rng.integers(*style.trees))):
        if style.trees_in_rows:
            x, y = rng.uniform(-space.half_x + 3, space.half_x - 3), rng.choice([-1, 1]) * (space.half_y - 1.5)
        else:
            where = space.spot(1.5)
            if where is None:
                continue
            x, y = where
        h = rng.uniform(2.2, 3.0)
        b.add_box((x, y, h / 2), (0.35, 0.35, h), materials.trunk)
        c = rng.uniform(2.5, 4.5)
        b.add_box((x, y, h + c / 2 - 0.2), (c, c, c * rng.uniform(0.7, 1.0)), materials.canopy, obstacle=False)


def _add_benches(b: SceneBuilder, materials: _OpenSpaceMaterials, space: _OpenSpace) -> None:
    rng = b.rng
    for where in space.spots(int(rng.integers(3, 7)), 1.5):
        yaw = float(rng.choice([0.0, math.pi / 2]))
        b.add_box((where[0], where[1], 0.23), (1.8, 0.5, 0.46), materials.wood, yaw=yaw)


def _add_kiosks(b: SceneBuilder, pal: Palette, space: _OpenSpace) -> None:
    """Kiosks with a striped awning and posters on two sides."""
    rng = b.rng
    for where in space.spots(int(rng.integers(1, 3)), 2.5):
        w, d, h = rng.uniform(2.5, 4), rng.uniform(2, 3), rng.uniform(2.4, 3.0)
        body = b.material("plaster", [pal.bright(v=(0.4, 0.8), s=(0.3, 0.7)), pal.muted()], (0.8, 0.4))
        awning = b.material("stripes", [pal.bright(), [0.95, 0.95, 0.92]], (0.0, 0.5, 0.5))
        b.add_box(
            (where[0], where[1], h / 2),
            (w, d, h),
            body,
            faces={"top": awning, "-y": poster_material(b, pal, w, h), "+x": poster_material(b, pal, d, h)},
        )


def _park_cars(b: SceneBuilder, pal: Palette, space: _OpenSpace) -> None:
    """Cars (a painted body and a glass cabin) parked along both kerbs."""
    rng = b.rng
    for _ in range(int(rng.integers(4, 9))):
        x = rng.uniform(-space.half_x + 5, space.half_x - 5)
        y = rng.choice([-1, 1]) * (space.half_y - 3.5)
        paint = b.material("plaster", [pal.bright(v=(0.3, 0.9), s=(0.2, 0.8)), pal.muted()], (0.6, 0.3))
        glass = b.material("plaster", [[0.1, 0.12, 0.15], [0.2, 0.22, 0.25]], (0.3, 0.3), 0.0)
        b.add_box((x, y, 0.5), (4.2, 1.8, 0.7), paint)
        b.add_box((x - 0.2, y, 1.15), (2.2, 1.6, 0.6), glass)


def _add_lamp_posts(b: SceneBuilder, style: _OutdoorStyle, materials: _OpenSpaceMaterials, space: _OpenSpace) -> None:
    """Lamp posts along the edges of the open space."""
    rng = b.rng
    half_x, half_y = space.half_x, space.half_y
    for _ in range(int(rng.integers(3, 8))):
        x, y = rng.uniform(-half_x + 2, half_x - 2), rng.choice([-1, 1]) * (half_y - 1.0)
        if rng.uniform() < 0.5 and style.lamps_at_ends:  # the draw happens whatever the style
            x, y = rng.choice([-1, 1]) * (half_x - 1.0), rng.uniform(-half_y + 2, half_y - 2)
        b.add_box((x, y, 2.0), (0.15, 0.15, 4.0), materials.metal)
        b.add_box((x, y, 4.1), (0.5, 0.5, 0.25), materials.metal)


def _light_and_build(b: SceneBuilder, style: _OutdoorStyle, space: _OpenSpace) -> Scene:
    """Sky, sun and walk space; the extent covers every box but the ground slab, from the ground up."""
    rng = b.rng
    half_x, half_y = space.half_x, space.half_y
    hue = rng.uniform(0.55, 0.62)
    sky = (hsv(hue, 0.15, 0.95), hsv(hue, rng.uniform(0.35, 0.6), rng.uniform(0.75, 0.9)), (1.0, 1.0, 1.0))
    elevation, azimuth = math.radians(rng.uniform(30, 55)), rng.uniform(0, 2 * math.pi)
    sun = (math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation))
    walk = WalkSpace(
        lo=np.array([-half_x, -half_y]),
        hi=np.array([half_x, half_y]),
        margin=2.0,
        heights=(1.45, 1.85),
        step=style.step,
        look_lo=np.array([-half_x - 5, -half_y - 5, 0.5]),
        look_hi=np.array([half_x + 5, half_y + 5, 8.0]),
        min_view=10.0,
    )
    boxes = b.boxes[1:]
    lo = np.min([bx["centre"] - bx["half"] for bx in boxes], axis=0)
    hi = np.max([bx["centre"] + bx["half"] for bx in boxes], axis=0)
    lo[2] = 0.0
    return b.build(walk, light=sun, light_colour=(0.75, 0.7, 0.6), ambient=(0.38, 0.4, 0.46), sky=sky, extent=(lo, hi))
