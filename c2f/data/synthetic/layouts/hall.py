"""The hall: a large indoor space (15-20 m long), between 7-Scenes' rooms and outdoor scenes in scale.

Two rows of pillars along its length, benches between the pillars and the long walls, kiosks in
the middle, a reception desk at one end, plants, high windows on the long walls, banners and a
door at each end.
"""

import numpy as np

from c2f.data.synthetic.layouts.furniture import RoomShell, add_room_shell, room_walls
from c2f.data.synthetic.layouts.materials import (
    Palette,
    ceiling_material,
    floor_material,
    hsv,
    poster_material,
    window_material,
    wood_material,
)
from c2f.data.synthetic.scene import MINUS_X, MINUS_Y, PLUS_X, PLUS_Y, Scene, SceneBuilder


def build_hall(name: str, rng: np.random.Generator) -> Scene:
    """A hall drawn from ``rng``."""
    b = SceneBuilder(name, "hall", outdoor=False, rng=rng)
    pal = Palette(rng)
    size_x, size_y, height = rng.uniform(15, 20), rng.uniform(9, 13), rng.uniform(5, 7)
    walls = room_walls(b, pal, accents=2)
    room = add_room_shell(
        b, size_x, size_y, height, floor_material(b, pal, big=True), ceiling_material(b, pal, 1.2), walls
    )
    rows_y = _add_pillars(b, pal, room)
    _add_benches(b, pal, room, rows_y)
    _add_kiosks(b, pal, room, rows_y)
    _add_reception_desk(b, pal, room)
    _add_plants(b, pal, room)
    _decorate_hall_walls(b, pal, room)
    walk = room.walk_space(margin=0.9, heights=(1.3, 1.8), step=0.3, look_heights=(0.5, 3.0), min_view=4.0)
    light = np.array([rng.uniform(-0.5, 0.5), rng.choice([-1, 1]) * rng.uniform(0.3, 0.7), 1.0])
    return b.build(walk, light=light, light_colour=(0.45, 0.45, 0.42), ambient=(0.55, 0.55, 0.57), extent=room.extent)


def _add_pillars(b: SceneBuilder, pal: Palette, room: RoomShell) -> float:
    """Two rows of square pillars along x; returns the rows' distance from the centre line."""
    rng = b.rng
    stone = pal.muted(v=(0.6, 0.9))
    pillar = (
        b.material("stripes", [stone, pal.shade(stone, 0.85)], (0.0, 0.12, 0.5))
        if rng.uniform() < 0.5
        else b.material("plaster", [stone, pal.shade(stone, 0.8)], (0.4, 0.6))
    )
    count = int(rng.integers(3, 6))
    width = rng.uniform(0.6, 0.9)
    rows_y = rng.uniform(0.22, 0.3) * room.size_y
    for k in range(count):
        x = -room.size_x / 2 + room.size_x * (k + 1) / (count + 1)
        for y in (-rows_y, rows_y):
            b.add_box((x, y, room.height / 2), (width, width, room.height), pillar)
    return rows_y


def _add_benches(b: SceneBuilder, pal: Palette, room: RoomShell, rows_y: float) -> None:
    rng = b.rng
    size_x, size_y = room.size_x, room.size_y
    wood = wood_material(b, pal)
    for _ in range(int(rng.integers(3, 6))):
        x = rng.uniform(-size_x / 2 + 2, size_x / 2 - 2)
        y = rng.choice([-1, 1]) * rng.uniform(rows_y + 0.9, size_y / 2 - 0.8)  # between a pillar row and a wall
        b.add_box((x, y, 0.23), (rng.uniform(1.5, 2.2), 0.5, 0.46), wood)


def _add_kiosks(b: SceneBuilder, pal: Palette, room: RoomShell, rows_y: float) -> None:
    """Kiosks between the pillar rows, posters on two of their sides."""
    rng = b.rng
    for _ in range(int(rng.integers(2, 4))):
        x, y = rng.uniform(-room.size_x / 2 + 3, room.size_x / 2 - 3), rng.uniform(-rows_y + 1.5, rows_y - 1.5)
        w, d, h = rng.uniform(1.2, 2.0), rng.uniform(0.8, 1.2), rng.uniform(1.1, 2.2)
        body = b.material("plaster", [pal.bright(v=(0.4, 0.8), s=(0.3, 0.6)), pal.muted()], (0.5, 0.4))
        faces = {"-x": poster_material(b, pal, d, h), "+y": poster_material(b, pal, w, h)}
        b.add_box((x, y, h / 2), (w, d, h), body, faces=faces, yaw=float(rng.choice([0.0, 0.35])))


def _add_reception_desk(b: SceneBuilder, pal: Palette, room: RoomShell) -> None:
    """A reception desk against one end wall."""
    rng = b.rng
    desk = b.material(
        "tiles", [pal.bright(v=(0.3, 0.7), s=(0.3, 0.6)), pal.muted(), pal.muted(v=(0.2, 0.4))], (0.6, 1.1, 0.02, 0.5)
    )
    end = rng.choice([-1, 1])
    b.add_box((end * (room.size_x / 2 - 1.2), rng.uniform(-1, 1), 0.55), (0.8, rng.uniform(2.5, 4), 1.1), desk)


def _add_plants(b: SceneBuilder, pal: Palette, room: RoomShell) -> None:
    """Potted plants along the long walls."""
    rng = b.rng
    leaves = b.material("dots", [hsv(0.3, 0.6, 0.22), hsv(0.3, 0.6, 0.5), hsv(0.25, 0.55, 0.4)], (0.12, 0.4, 0.85), 0.0)
    pot = b.material("plaster", [pal.muted(v=(0.3, 0.6)), pal.muted()], (0.2, 0.4))
    for _ in range(int(rng.integers(2, 5))):
        x, y = rng.uniform(-room.size_x / 2 + 1, room.size_x / 2 - 1), rng.choice([-1, 1]) * (room.size_y / 2 - 0.6)
        b.add_box((x, y, 0.3), (0.6, 0.6, 0.6), pot)
        b.add_box((x, y, 1.2), (0.9, 0.9, 1.2), leaves)


def _decorate_hall_walls(b: SceneBuilder, pal: Palette, room: RoomShell) -> None:
    """High windows on the long walls, banners anywhere, a door in each end wall."""
    rng = b.rng
    height = room.height
    walls = [(side, side.span(room.size_x, room.size_y)) for side in (MINUS_Y, PLUS_Y, MINUS_X, PLUS_X)]
    for side, length in walls[:2]:
        n = int(length // 3.5)
        pane = rng.uniform(0.5, 0.8)
        window = window_material(b, pal, pane)
        for k in range(n):
            u0 = (k + 0.5) * length / n - 0.9
            b.add_decal(
                room.box, side.name, u0, height - 2.6, u0 + 1.8, height - 0.6, window, 0.08, pal.muted(v=(0.8, 1.0))
            )
    for _ in range(int(rng.integers(3, 6))):
        side, length = walls[rng.integers(4)]
        w, h = rng.uniform(1.2, 2.5), rng.uniform(1.5, 2.5)
        u0 = rng.uniform(0.5, length - w - 0.5)
        b.add_decal(
            room.box, side.name, u0, 1.3, u0 + w, 1.3 + h, poster_material(b, pal, w, h), 0.05, pal.muted(v=(0.1, 0.9))
        )
    for side, length in walls[2:]:
        door = wood_material(b, pal)
        u0 = rng.uniform(1, length - 3)
        b.add_decal(room.box, side.name, u0, 0.0, u0 + 2.0, 2.6, door, 0.1, pal.muted(v=(0.2, 0.4)))
