"""Scene layouts: the kinds of scene and how scene ``i`` of a data set is drawn.

Rooms of a few metres (office, kitchen, lounge: :mod:`.rooms`), a hall of 15-20 m (:mod:`.hall`)
and outdoor spaces of tens of metres (courtyard, plaza, street: :mod:`.outdoor`), made of boxes
and of materials from :mod:`.materials`, rooms furnished by :mod:`.furniture`. Layouts, sizes and
palettes come from the seed; scene ``i`` is named ``<kind>_<letter i>``.
"""

from functools import partial

from c2f.data.synthetic.layouts.hall import build_hall
from c2f.data.synthetic.layouts.outdoor import build_outdoor
from c2f.data.synthetic.layouts.rooms import build_room
from c2f.data.synthetic.scene import Scene, walkable_fraction
from c2f.data.synthetic.seeding import LAYOUT, keyed_rng
from c2f.errors import C2FError

#: Scene kind → (generator(name, rng) -> Scene, indoor/outdoor).
SCENE_KINDS = {
    "office": (partial(build_room, "office"), "indoor"),
    "kitchen": (partial(build_room, "kitchen"), "indoor"),
    "lounge": (partial(build_room, "lounge"), "indoor"),
    "hall": (build_hall, "indoor"),
    "courtyard": (partial(build_outdoor, "courtyard"), "outdoor"),
    "plaza": (partial(build_outdoor, "plaza"), "outdoor"),
    "street": (partial(build_outdoor, "street"), "outdoor"),
}

#: Smallest share of a scene's floor rectangle that its largest connected free region may have.
MIN_WALKABLE = 0.2


def scene_name(kind: str, index: int) -> str:
    """``office_a``, ``courtyard_b``, …: the kind and a letter for the scene's position."""
    letters = ""
    index += 1
    while index > 0:
        index, rest = divmod(index - 1, 26)
        letters = chr(ord("a") + rest) + letters
    return f"{kind}_{letters}"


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
        scene = generator(
            scene_name(kind, index), keyed_rng(seed, index, list(SCENE_KINDS).index(kind), LAYOUT, attempt)
        )
        if walkable_fraction(scene.walk) >= MIN_WALKABLE:
            return scene
    raise RuntimeError(f"scene {scene.name}: no layout with enough free space in 20 attempts")
