"""Rooms of 7-Scenes' scale (a few metres): office, kitchen and lounge.

A room is a shell (walls, floor, ceiling) furnished by its kind's furnishing step, then decorated
with posters, windows and a door; the camera walks the whole floor between the furniture.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from c2f.data.synthetic.boxes import rotate_z
from c2f.data.synthetic.layouts.furniture import (
    Floorplan,
    RoomShell,
    add_cabinet,
    add_desk,
    add_plant,
    add_room_shell,
    add_shelf,
    add_table,
    decorate_walls,
    room_walls,
    wall_item,
)
from c2f.data.synthetic.layouts.materials import (
    Palette,
    ceiling_material,
    fabric_material,
    floor_material,
    wood_material,
)
from c2f.data.synthetic.scene import Scene, SceneBuilder


def _furnish_office(b: SceneBuilder, plan: Floorplan, pal: Palette, room: RoomShell) -> None:
    rng = b.rng
    for _ in range(rng.integers(1, 3)):
        add_desk(b, plan, pal)
    add_shelf(b, plan, pal)
    add_cabinet(b, plan, pal)
    if rng.uniform() < 0.7:
        add_shelf(b, plan, pal)
    add_plant(b, plan, pal)
    if rng.uniform() < 0.5:
        add_table(b, plan, pal, size=(1.0, 1.0), chairs=2)


def _furnish_kitchen(b: SceneBuilder, plan: Floorplan, pal: Palette, room: RoomShell) -> None:
    rng = b.rng
    _add_counters(b, plan, pal, room)
    _add_fridge(b, plan, pal)
    add_table(b, plan, pal, size=(rng.uniform(1.0, 1.4), 0.8), chairs=int(rng.integers(2, 5)))
    add_plant(b, plan, pal)


def _add_counters(b: SceneBuilder, plan: Floorplan, pal: Palette, room: RoomShell) -> None:
    """One or two counters against walls, each with a stone top, upper cabinets and a tiled splash-back."""
    rng = b.rng
    counter_colour = pal.muted(v=(0.5, 0.9)) if rng.uniform() < 0.5 else pal.bright(v=(0.4, 0.8), s=(0.3, 0.6))
    body = b.material("plaster", [counter_colour, pal.shade(counter_colour, 0.9)], (0.5, 0.3))
    door_colours = [counter_colour, pal.shade(counter_colour, 0.95), pal.shade(counter_colour, 0.45)]
    doors = b.material("tiles", door_colours, (0.5, 0.72, 0.01, 0.2))
    stone = b.material("plaster", [pal.muted(v=(0.2, 0.9)), pal.muted(v=(0.2, 0.9))], (0.05, 1.0))
    for _ in range(rng.integers(1, 3)):
        length = rng.uniform(1.6, min(3.0, room.size_x - 0.6))
        placed = wall_item(b, plan, length, 0.62, 0.88, body, front=doors)
        if placed is None:
            continue
        _, side, (x, y) = placed
        b.add_box((x, y, 0.9), side.box_size(length, 0.64, 0.04), stone)
        # upper cabinets, backed against the same wall (their centre nearer to it)
        ox, oy = side.xy(0, 0.135 * side.sign)
        b.add_box(
            (x + ox, y + oy, 1.85),
            side.box_size(length, 0.35, 0.7),
            body,
            faces={side.facing_room: doors},
            obstacle=False,
        )
        splash = b.material(
            "tiles", [pal.muted(v=(0.8, 0.95)), pal.bright(), pal.muted(v=(0.5, 0.7))], (0.1, 0.1, 0.005, 0.5), 0.0
        )
        # The splash-back starts from the counter's coordinate *across* the wall, not along it, so
        # it does not line up with the counter; kept so that renders stay as they were.
        along = (x, y)[side.axis] + side.span(room.size_x, room.size_y) / 2 - length / 2
        b.add_decal(room.box, side.name, along, 0.92, along + length, 1.5, splash)


def _add_fridge(b: SceneBuilder, plan: Floorplan, pal: Palette) -> None:
    fridge = b.material("plaster", [pal.muted(v=(0.8, 0.95), s=(0.0, 0.1)), [0.8, 0.8, 0.82]], (0.6, 0.2))
    placed = wall_item(b, plan, 0.7, 0.7, 1.85, fridge)
    if placed is not None:
        _, side, (x, y) = placed
        inward = side.inward
        handle = b.material("plaster", [[0.3, 0.3, 0.32], [0.4, 0.4, 0.42]], (0.2, 0.2))
        hx, hy = x + inward[0] * 0.37, y + inward[1] * 0.37
        b.add_box((hx, hy, 1.1), (0.03, 0.03, 0.6), handle, obstacle=False)


def _furnish_lounge(b: SceneBuilder, plan: Floorplan, pal: Palette, room: RoomShell) -> None:
    rng = b.rng
    _add_sofa_corner(b, plan, pal)
    _add_television(b, plan, pal)
    add_shelf(b, plan, pal)
    if rng.uniform() < 0.7:
        add_cabinet(b, plan, pal)
    _add_armchair(b, plan, pal)
    add_plant(b, plan, pal)
    _add_floor_lamp(b, plan, pal)


def _add_sofa_corner(b: SceneBuilder, plan: Floorplan, pal: Palette) -> None:
    """A sofa against a wall, a rug and a low table in front of it."""
    rng = b.rng
    fabric = fabric_material(b, pal)
    spot = plan.against_wall(2.0, 0.95)
    if spot is None:
        return
    side, (x, y) = spot
    inward = np.array(side.inward, dtype=float)
    b.add_box((x, y, 0.22), side.box_size(2.0, 0.95, 0.44), fabric)
    back = np.array([x, y]) - inward * 0.37
    b.add_box((back[0], back[1], 0.6), side.box_size(2.0, 0.2, 0.36), fabric, obstacle=False)
    for end in (-1, 1):
        off = side.xy(end * 0.9, 0)
        b.add_box((x + off[0], y + off[1], 0.56), side.box_size(0.2, 0.95, 0.24), fabric, obstacle=False)
    rug_pattern = str(rng.choice(["rings", "stripes", "dots"]))
    rug_params = {"rings": (1.2, 0.8, 0.25), "stripes": (0.0, 0.3, 0.5), "dots": (0.25, 0.3, 0.7)}[rug_pattern]
    rug = b.material(rug_pattern, [pal.bright(v=(0.4, 0.8)), pal.bright(), pal.muted()], rug_params, 0.0)
    rc = np.array([x, y]) + inward * 1.6
    b.add_box((rc[0], rc[1], 0.005), side.box_size(2.4, 1.6, 0.01), rug, casts_shadow=False, obstacle=False)
    table = wood_material(b, pal)
    tc = np.array([x, y]) + inward * 1.45
    b.add_box((tc[0], tc[1], 0.21), side.box_size(1.0, 0.55, 0.42), table)
    plan.rects.append((tc[0] - 0.6, tc[1] - 0.6, tc[0] + 0.6, tc[1] + 0.6))


def _add_television(b: SceneBuilder, plan: Floorplan, pal: Palette) -> None:
    tv = wall_item(b, plan, 1.6, 0.45, 0.5, wood_material(b, pal))
    if tv is not None:
        _, side, (x, y) = tv
        screen = b.material("plaster", [[0.05, 0.05, 0.07], pal.bright(v=(0.2, 0.4))], (0.4, 0.6), 0.0)
        case = b.material("plaster", [[0.1, 0.1, 0.1], [0.15, 0.15, 0.15]], (0.3, 0.2))
        b.add_box((x, y, 0.95), side.box_size(1.2, 0.06, 0.7), case, faces={side.facing_room: screen}, obstacle=False)


def _add_armchair(b: SceneBuilder, plan: Floorplan, pal: Palette) -> None:
    spot = plan.free_standing(0.8, 0.8, region=0.75)
    if spot is not None:
        armchair = fabric_material(b, pal)
        b.add_box((spot[0], spot[1], 0.22), (0.8, 0.8, 0.44), armchair, yaw=plan.free_yaw)
        back = rotate_z(np.array([[0.0, 0.32, 0.0]]), plan.free_yaw)[0]
        b.add_box(
            (spot[0] + back[0], spot[1] + back[1], 0.65), (0.8, 0.16, 0.42), armchair, yaw=plan.free_yaw, obstacle=False
        )


def _add_floor_lamp(b: SceneBuilder, plan: Floorplan, pal: Palette) -> None:
    lamp = plan.against_wall(0.4, 0.4, gap=0.1)
    if lamp is not None:
        _, (x, y) = lamp
        pole = b.material("plaster", [[0.2, 0.2, 0.2], [0.3, 0.3, 0.3]], (0.2, 0.2))
        shade = b.material("plaster", [pal.bright(v=(0.8, 1.0), s=(0.1, 0.4)), [1.0, 0.95, 0.85]], (0.2, 0.3))
        b.add_box((x, y, 0.75), (0.04, 0.04, 1.5), pole, obstacle=False)
        b.add_box((x, y, 1.6), (0.4, 0.4, 0.3), shade)
        b.add_box((x, y, 0.02), (0.3, 0.3, 0.04), pole)


@dataclass(frozen=True)
class _RoomStyle:
    """What differs between the room kinds."""

    size_x: tuple[float, float]  # range of the floor's size along x (metres)
    size_y: tuple[float, float]
    tiled_wall: bool  # whether one wall may be tiled (7 rooms in 10)
    furnish: Callable[[SceneBuilder, Floorplan, Palette, RoomShell], None]


_ROOM_STYLES = {
    "office": _RoomStyle((3.5, 5.0), (3.0, 4.5), tiled_wall=False, furnish=_furnish_office),
    "kitchen": _RoomStyle((3.0, 4.5), (3.0, 4.0), tiled_wall=True, furnish=_furnish_kitchen),
    "lounge": _RoomStyle((4.0, 6.0), (3.5, 5.0), tiled_wall=False, furnish=_furnish_lounge),
}


def build_room(kind: str, name: str, rng: np.random.Generator) -> Scene:
    """A room of ``kind`` (office, kitchen or lounge), drawn from ``rng``."""
    style = _ROOM_STYLES[kind]
    b = SceneBuilder(name, kind, outdoor=False, rng=rng)
    pal = Palette(rng)
    room = _add_shell(b, pal, style)
    free_yaw = float(rng.choice([0.0, rng.uniform(-0.6, 0.6)]))
    plan = Floorplan(rng, room.size_x / 2, room.size_y / 2, free_yaw)
    style.furnish(b, plan, pal, room)
    decorate_walls(b, pal, room, count=int(rng.integers(2, 5)), windows=int(rng.integers(1, 3)))
    walk = room.walk_space(margin=0.4, heights=(1.15, 1.7), step=0.1, look_heights=(0.3, 1.8), min_view=1.4)
    light = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
    return b.build(walk, light=light, light_colour=(0.5, 0.48, 0.44), ambient=(0.52, 0.52, 0.54), extent=room.extent)


def _add_shell(b: SceneBuilder, pal: Palette, style: _RoomStyle) -> RoomShell:
    rng = b.rng
    size_x, size_y = rng.uniform(*style.size_x), rng.uniform(*style.size_y)
    height = rng.uniform(2.5, 2.9)
    walls = room_walls(b, pal, accents=1)
    if style.tiled_wall and rng.uniform() < 0.7:
        tiles = [pal.muted(v=(0.8, 0.95)), pal.bright(), pal.muted(v=(0.5, 0.7))]
        walls[rng.integers(4)] = b.material("tiles", tiles, (0.15, 0.15, 0.006, 0.3))
    floor, ceiling = floor_material(b, pal), ceiling_material(b, pal)
    return add_room_shell(b, size_x, size_y, height, floor, ceiling, walls)
