"""Furnishing rooms: a floor plan of what is placed, items backed against walls or free-standing,
the room's shell and its wall decorations (posters, windows, a door).

Items are boxes made of the palette's materials (:mod:`~c2f.data.synthetic.layouts.materials`);
their positions and sizes come from the scene's generator, in a fixed order of draws.
"""

import math
from dataclasses import dataclass

import numpy as np

from c2f.data.synthetic.boxes import rotate_z
from c2f.data.synthetic.layouts.materials import (
    Palette,
    fabric_material,
    hsv,
    poster_material,
    wall_material,
    window_material,
    wood_material,
)
from c2f.data.synthetic.scene import SIDES, SceneBuilder, Side, WalkSpace


class Floorplan:
    """Footprints already placed in a room (axis-aligned bounding rectangles), to avoid overlaps."""

    def __init__(self, rng, half_x, half_y, free_yaw):
        self.rng, self.half_x, self.half_y, self.free_yaw = rng, half_x, half_y, free_yaw
        self.rects: list[tuple[float, float, float, float]] = []

    def _fits(self, x0, y0, x1, y1, gap):
        if x0 < -self.half_x - 1e-9 or x1 > self.half_x + 1e-9 or y0 < -self.half_y - 1e-9 or y1 > self.half_y + 1e-9:
            return False
        return all(
            x1 + gap <= a0 or x0 - gap >= a1 or y1 + gap <= b0 or y0 - gap >= b1 for a0, b0, a1, b1 in self.rects
        )

    def against_wall(self, length, depth, gap=0.15, wall: Side | None = None, tries=40):
        """A spot for an item ``length`` along a wall and ``depth`` deep, backed against it:
        (the wall's :class:`Side`, (centre x, centre y)) or None."""
        halves = (self.half_x, self.half_y)
        for _ in range(tries):
            side = wall or SIDES[self.rng.integers(len(SIDES))]
            along = halves[1 - side.axis]
            if length > 2 * along - 0.1:
                continue
            s = self.rng.uniform(-along + length / 2 + 0.05, along - length / 2 - 0.05)
            centre = side.xy(s, side.sign * (halves[side.axis] - depth / 2))
            extent_x, extent_y = side.xy(length, depth)
            rect = (
                centre[0] - extent_x / 2,
                centre[1] - extent_y / 2,
                centre[0] + extent_x / 2,
                centre[1] + extent_y / 2,
            )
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


def wall_item(b, plan, length, depth, height, material, front=None, z0=0.0, wall=None, gap=0.15, obstacle=True):
    """Add a box backed against a wall; ``front`` is the material of the face looking into the
    room. Returns (box, the wall's :class:`Side`, (centre x, centre y)) or None."""
    spot = plan.against_wall(length, depth, gap=gap, wall=wall)
    if spot is None:
        return None
    side, (x, y) = spot
    faces = {side.facing_room: front} if front is not None else None
    box = b.add_box(
        (x, y, z0 + height / 2), side.box_size(length, depth, height), material, faces=faces, obstacle=obstacle
    )
    return box, side, (x, y)


@dataclass(frozen=True)
class RoomShell:
    """A room's shell: the box seen from inside (its walls, floor and ceiling), centred on the
    origin, ``size_x`` × ``size_y`` × ``height`` metres."""

    box: int
    size_x: float
    size_y: float
    height: float

    @property
    def extent(self) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.array([-self.size_x / 2, -self.size_y / 2, 0]),
            np.array([self.size_x / 2, self.size_y / 2, self.height]),
        )

    def walk_space(self, margin, heights, step, look_heights, min_view) -> WalkSpace:
        """The whole floor less ``margin``; look-at targets anywhere between ``look_heights``."""
        return WalkSpace(
            lo=np.array([-self.size_x / 2, -self.size_y / 2]),
            hi=np.array([self.size_x / 2, self.size_y / 2]),
            margin=margin,
            heights=heights,
            step=step,
            look_lo=np.array([-self.size_x / 2, -self.size_y / 2, look_heights[0]]),
            look_hi=np.array([self.size_x / 2, self.size_y / 2, look_heights[1]]),
            min_view=min_view,
        )


def room_walls(b: SceneBuilder, pal: Palette, accents: int) -> list[int]:
    """Materials of the four walls (in the order of :data:`SIDES`): one plain material, and
    ``accents`` times a random wall given an accent material."""
    walls = [wall_material(b, pal)] * 4
    for _ in range(accents):
        walls[b.rng.integers(4)] = wall_material(b, pal, accent=True)
    return walls


def add_room_shell(b: SceneBuilder, size_x, size_y, height, floor, ceiling, walls) -> RoomShell:
    """Add the room's box seen from inside; ``walls`` in the order of :data:`SIDES`."""
    faces = {"bottom": floor, "top": ceiling} | {side.name: wall for side, wall in zip(SIDES, walls, strict=True)}
    box = b.add_box((0, 0, height / 2), (size_x, size_y, height), walls[0], faces=faces, inside=True)
    return RoomShell(box, size_x, size_y, height)


def decorate_walls(b, pal, room: RoomShell, count, windows=1, door=True, big=1.0):
    """Posters, windows and a door on the room's walls (decals, in each wall's own coordinates)."""
    rng = b.rng
    size_x, size_y, height = room.size_x, room.size_y, room.height
    placed: dict[Side, list] = {side: [] for side in SIDES}

    def place(width, height_, v0, material, border, colour):
        for _ in range(30):
            side = SIDES[rng.integers(4)]
            length = side.span(size_x, size_y)
            if width > length - 0.4:
                continue
            u0 = rng.uniform(0.2, length - width - 0.2)
            if all(u0 + width + 0.15 < a or u0 - 0.15 > c for a, c in placed[side]):
                placed[side].append((u0, u0 + width))
                b.add_decal(room.box, side.name, u0, v0, u0 + width, v0 + height_, material, border, colour)
                return

    if door:
        if rng.uniform() < 0.6:
            door_material = wood_material(b, pal)
        else:
            door_material = b.material("plaster", [pal.muted(v=(0.5, 0.8)), pal.muted(v=(0.4, 0.7))], (0.5, 0.3))
        place(0.9 * big, min(2.05 * big, height - 0.3), 0.0, door_material, 0.06 * big, pal.muted(v=(0.2, 0.45)))
    for _ in range(windows):
        w_ = rng.uniform(1.0, 1.8) * big
        h_ = rng.uniform(1.0, 1.4) * big
        place(
            w_,
            h_,
            min(rng.uniform(0.8, 1.0) * big, height - h_ - 0.2),
            window_material(b, pal, rng.uniform(0.35, 0.6) * big),
            0.06 * big,
            pal.muted(v=(0.85, 1.0)),
        )
    for _ in range(count):
        w_ = rng.uniform(0.4, 1.2) * big
        h_ = rng.uniform(0.5, 1.0) * big
        place(
            w_,
            h_,
            min(rng.uniform(1.1, 1.5) * big, height - h_ - 0.1),
            poster_material(b, pal, w_, h_),
            rng.uniform(0.01, 0.04) * big,
            pal.muted(v=(0.1, 0.9)),
        )


def add_desk(b, plan, pal, with_monitor=True):
    rng = b.rng
    length, depth, height = rng.uniform(1.2, 1.6), rng.uniform(0.65, 0.8), rng.uniform(0.72, 0.76)
    spot = plan.against_wall(length, depth + 0.5)  # room for a chair in front
    if spot is None:
        return
    side, (x, y) = spot
    face, inward = side.facing_room, side.inward
    x -= inward[0] * 0.25
    y -= inward[1] * 0.25
    if rng.uniform() < 0.6:
        top = wood_material(b, pal)
    else:
        top = b.material("plaster", [pal.muted(v=(0.8, 0.95)), pal.muted(v=(0.7, 0.9))], (0.5, 0.3))
    frame = b.material("plaster", [pal.muted(v=(0.25, 0.5)), pal.muted(v=(0.2, 0.4))], (0.4, 0.3))
    b.add_box((x, y, height - 0.02), side.box_size(length, depth, 0.04), top)
    for end in (-1, 1):
        ox, oy = side.xy(end * (length / 2 - 0.03), 0)
        b.add_box((x + ox, y + oy, (height - 0.04) / 2), side.box_size(0.04, depth - 0.04, height - 0.04), frame)
    drawer = b.material(
        "tiles", [pal.muted(v=(0.5, 0.8)), pal.muted(v=(0.5, 0.8)), pal.muted(v=(0.2, 0.35))], (0.4, 0.2, 0.01, 0.0)
    )
    sx = rng.choice([-1, 1]) * (length / 2 - 0.3)
    ox, oy = side.xy(sx, 0)
    b.add_box(
        (x + ox, y + oy, (height - 0.04) / 2),
        side.box_size(0.4, depth - 0.1, height - 0.04),
        frame,
        faces={face: drawer},
    )
    if with_monitor:
        screen = b.material(
            "stripes", [[0.08, 0.1, 0.14], pal.bright(v=(0.4, 0.8))], (0.0, rng.uniform(0.03, 0.06), 0.75), 0.0
        )
        case = b.material("plaster", [[0.12, 0.12, 0.13], [0.18, 0.18, 0.2]], (0.3, 0.3))
        back_off = -0.15 * np.array(inward)
        mx, my = x + back_off[0], y + back_off[1]
        b.add_box((mx, my, height + 0.08), side.box_size(0.08, 0.08, 0.16), case)
        b.add_box((mx, my, height + 0.16 + 0.18), side.box_size(0.55, 0.04, 0.36), case, faces={face: screen})
        kx, ky = x + 0.15 * inward[0], y + 0.15 * inward[1]
        b.add_box((kx, ky, height + 0.015), side.box_size(0.45, 0.15, 0.03), case)
    # a chair in front of the desk
    cx, cy = x + inward[0] * (depth / 2 + 0.3), y + inward[1] * (depth / 2 + 0.3)
    seat = fabric_material(b, pal)
    b.add_box((cx, cy, 0.46), (0.46, 0.46, 0.06), seat)
    b.add_box((cx, cy, 0.22), (0.08, 0.08, 0.43), frame)
    bx, by = cx + inward[0] * 0.22, cy + inward[1] * 0.22
    b.add_box((bx, by, 0.75), side.box_size(0.44, 0.05, 0.5), seat)


def add_shelf(b, plan, pal, height=None):
    rng = b.rng
    length, depth = rng.uniform(0.8, 1.4), 0.35
    height = height or rng.uniform(1.6, 2.1)
    wood = wood_material(b, pal)
    books = b.material(
        "books", [pal.bright(), pal.bright(), pal.wood()], (rng.uniform(0.3, 0.4), rng.uniform(0.03, 0.06), 0.025), 0.0
    )
    wall_item(b, plan, length, depth, height, wood, front=books)


def add_cabinet(b, plan, pal, height=None):
    rng = b.rng
    colour = pal.muted(v=(0.4, 0.9)) if rng.uniform() < 0.6 else pal.bright(v=(0.4, 0.8), s=(0.3, 0.6))
    body = b.material("plaster", [colour, pal.shade(colour, 0.9)], (0.5, 0.3))
    doors = b.material(
        "tiles",
        [colour, pal.shade(colour, 0.95), pal.shade(colour, 0.5)],
        (rng.uniform(0.35, 0.5), rng.uniform(0.3, 0.8), 0.012, 0.3),
    )
    return wall_item(
        b, plan, rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.55), height or rng.uniform(0.8, 1.2), body, front=doors
    )


def add_plant(b, plan, pal):
    rng = b.rng
    spot = plan.against_wall(0.5, 0.5, gap=0.1)
    if spot is None:
        return
    _, (x, y) = spot
    pot = b.material("plaster", [pal.bright(v=(0.4, 0.8)), pal.muted()], (0.2, 0.4))
    greens = [hsv(0.3, 0.6, 0.25), hsv(rng.uniform(0.22, 0.35), 0.6, 0.55), hsv(0.28, 0.5, 0.4)]
    leaves = b.material("dots", greens, (0.08, 0.4, 0.8), 0.0)
    b.add_box((x, y, 0.2), (0.32, 0.32, 0.4), pot)
    h = rng.uniform(0.5, 1.0)
    b.add_box((x, y, 0.4 + h / 2), (0.5, 0.5, h), leaves)


def add_table(b, plan, pal, size=(1.2, 0.8), height=0.74, chairs=2):
    rng = b.rng
    spot = plan.free_standing(size[0] + 0.5, size[1] + 0.5)
    if spot is None:
        return
    x, y = spot
    yaw = plan.free_yaw
    top = wood_material(b, pal)
    b.add_box((x, y, height - 0.02), (size[0], size[1], 0.04), top, yaw=yaw)
    legs = b.material("plaster", [pal.muted(v=(0.2, 0.4)), pal.muted(v=(0.2, 0.4))], (0.3, 0.2))
    for sx in (-1, 1):
        for sy in (-1, 1):
            offset = rotate_z(np.array([[sx * (size[0] / 2 - 0.06), sy * (size[1] / 2 - 0.06), 0.0]]), yaw)[0]
            b.add_box(
                (x + offset[0], y + offset[1], (height - 0.04) / 2),
                (0.05, 0.05, height - 0.04),
                legs,
                yaw=yaw,
                obstacle=False,
            )
    seat = fabric_material(b, pal)
    for k in range(chairs):
        along = (k % 2) * 2 - 1
        offset = rotate_z(np.array([[0.0, along * (size[1] / 2 + 0.3), 0.0]]), yaw)[0]
        if chairs > 2:
            offset = rotate_z(np.array([[(k // 2 - 0.5) * size[0] * 0.5, along * (size[1] / 2 + 0.3), 0.0]]), yaw)[0]
        b.add_box((x + offset[0], y + offset[1], 0.45), (0.42, 0.42, 0.05), seat, yaw=yaw)
        back = rotate_z(np.array([[0.0, along * 0.21, 0.0]]), yaw)[0]
        b.add_box((x + offset[0] + back[0], y + offset[1] + back[1], 0.72), (0.42, 0.04, 0.5), seat, yaw=yaw)
        b.add_box((x + offset[0], y + offset[1], 0.21), (0.06, 0.06, 0.42), legs, yaw=yaw)
    if rng.uniform() < 0.6:
        b.add_box(
            (x + rng.uniform(-0.2, 0.2), y, height + 0.05),
            (0.25, 0.18, 0.1),
            b.material("plaster", [pal.bright(), pal.bright()], (0.05, 0.8)),
            yaw=yaw,
        )
