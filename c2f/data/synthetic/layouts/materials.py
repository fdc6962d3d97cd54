"""Colour schemes and material recipes shared by the scene layouts.

A scene draws a :class:`Palette` (a base hue and an accent hue) and makes its materials from it:
walls, floors, ceilings, fabric, wood, windows and posters, each a texture with parameters drawn
from the scene's generator, so the same seed gives the same materials.
"""

import colorsys
import math

import numpy as np

from c2f.data.synthetic.scene import SceneBuilder


def hsv(h, s, v) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1))))


class Palette:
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
        return hsv(hue, self.rng.uniform(*s), self.rng.uniform(*v))

    def bright(self, v=(0.5, 0.95), s=(0.45, 0.9)):
        hue = (self.accent if self.rng.uniform() < 0.6 else self.rng.uniform()) + self.rng.normal(0, 0.04)
        return hsv(hue, self.rng.uniform(*s), self.rng.uniform(*v))

    def wood(self):
        return hsv(self.rng.uniform(0.05, 0.11), self.rng.uniform(0.35, 0.65), self.rng.uniform(0.35, 0.75))

    def shade(self, colour, factor):
        return np.clip(np.asarray(colour) * factor, 0, 1)


def poster_material(b: SceneBuilder, pal: Palette, width: float, height: float) -> int:
    rng = b.rng
    kind = rng.choice(["stripes", "checker", "dots", "rings", "plaster", "tiles"])
    c = [pal.bright(), pal.bright(), pal.bright(v=(0.8, 1.0), s=(0.0, 0.3))]
    if kind == "stripes":
        return b.material(
            "stripes",
            c,
            (
                rng.choice([0.0, math.pi / 2, math.pi / 4, rng.uniform(0, math.pi)]),
                rng.uniform(0.06, 0.25) * max(width, height),
                rng.uniform(0.3, 0.7),
            ),
            0.0,
        )
    if kind == "checker":
        size = rng.uniform(0.1, 0.3) * max(width, height)
        return b.material("checker", c, (size, size), 0.0)
    if kind == "dots":
        return b.material(
            "dots",
            [c[2], c[0], c[1]],
            (rng.uniform(0.15, 0.35) * min(width, height), rng.uniform(0.25, 0.45), 0.8),
            0.0,
        )
    if kind == "rings":
        return b.material(
            "rings",
            c,
            (
                rng.uniform(0.2, 0.8) * width,
                rng.uniform(0.2, 0.8) * height,
                rng.uniform(0.06, 0.18) * max(width, height),
            ),
            0.0,
        )
    if kind == "tiles":
        return b.material("tiles", c, (width / rng.integers(2, 5), height / rng.integers(2, 5), 0.02 * width, 1.0), 0.0)
    return b.material("plaster", c[:2], (0.25 * max(width, height), 1.2), 0.0)


def window_material(b: SceneBuilder, pal: Palette, pane: float) -> int:
    sky = hsv(0.58 + b.rng.normal(0, 0.02), b.rng.uniform(0.15, 0.35), b.rng.uniform(0.85, 1.0))
    return b.material(
        "tiles",
        [sky, np.array([0.95, 0.97, 1.0]), pal.muted(v=(0.2, 0.5))],
        (pane, pane * b.rng.uniform(1.0, 1.6), 0.05, 0.6),
        0.0,
    )


def wall_material(b: SceneBuilder, pal: Palette, accent: bool = False) -> int:
    rng = b.rng
    if not accent:
        base = pal.muted(v=(0.7, 0.92))
        return b.material("plaster", [base, pal.shade(base, 0.9)], (rng.uniform(0.3, 0.8), 0.6))
    kind = rng.choice(["stripes", "bricks", "tiles", "checker"])
    if kind == "stripes":
        return b.material(
            "stripes",
            [pal.muted(v=(0.6, 0.9)), pal.muted(v=(0.45, 0.8), s=(0.2, 0.5))],
            (math.pi / 2, rng.uniform(0.12, 0.4), rng.uniform(0.3, 0.6)),
        )
    if kind == "bricks":
        red = hsv(rng.uniform(0.0, 0.08), rng.uniform(0.4, 0.7), rng.uniform(0.45, 0.7))
        return b.material("bricks", [red, pal.shade(red, 0.75), [0.75, 0.73, 0.7]], (0.24, 0.075, 0.012, 1.0))
    if kind == "tiles":
        return b.material(
            "tiles", [pal.muted(v=(0.75, 0.95)), pal.bright(), pal.muted(v=(0.4, 0.6))], (0.2, 0.2, 0.01, 0.35)
        )
    return b.material("checker", [pal.muted(v=(0.7, 0.9)), pal.muted(v=(0.45, 0.65), s=(0.2, 0.4))], (0.3, 0.3))


def floor_material(b: SceneBuilder, pal: Palette, big: bool = False) -> int:
    rng = b.rng
    kind = rng.choice(["planks", "tiles", "checker", "carpet"] if not big else ["tiles", "checker"])
    if kind == "planks":
        wood = pal.wood()
        return b.material(
            "planks",
            [wood, pal.shade(wood, 0.8), pal.shade(wood, 0.5)],
            (rng.uniform(0.12, 0.2), rng.uniform(0.9, 1.6), 0.006, 0.15),
        )
    if kind == "tiles":
        size = rng.uniform(0.3, 0.6) * (2 if big else 1)
        return b.material(
            "tiles",
            [pal.muted(v=(0.5, 0.85)), pal.muted(v=(0.4, 0.7)), pal.muted(v=(0.25, 0.4))],
            (size, size, 0.012 * (2 if big else 1), 1.0),
        )
    if kind == "checker":
        size = rng.uniform(0.3, 0.5) * (2.5 if big else 1)
        return b.material("checker", [pal.muted(v=(0.75, 0.95)), pal.muted(v=(0.2, 0.4))], (size, size))
    base = pal.muted(v=(0.35, 0.6), s=(0.15, 0.45))
    return b.material("plaster", [base, pal.shade(base, 0.75)], (0.15, 0.8))


def ceiling_material(b: SceneBuilder, pal: Palette, panel: float = 0.6) -> int:
    if b.rng.uniform() < 0.5:
        return b.material("plaster", [[0.92, 0.92, 0.9], [0.85, 0.85, 0.84]], (0.8, 0.5))
    return b.material("tiles", [[0.93, 0.93, 0.92], [0.86, 0.86, 0.85], [0.6, 0.6, 0.62]], (panel, panel, 0.02, 0.4))


def fabric_material(b: SceneBuilder, pal: Palette) -> int:
    rng = b.rng
    colour = pal.bright(v=(0.35, 0.75), s=(0.3, 0.7))
    if rng.uniform() < 0.35:
        return b.material("stripes", [colour, pal.shade(colour, 0.7)], (0.0, rng.uniform(0.05, 0.15), 0.5))
    if rng.uniform() < 0.3:
        return b.material("dots", [colour, pal.bright(), pal.muted()], (0.12, 0.3, 0.7))
    return b.material("plaster", [colour, pal.shade(colour, 0.75)], (0.1, 0.7))


def wood_material(b: SceneBuilder, pal: Palette) -> int:
    wood = pal.wood()
    return b.material(
        "planks", [wood, pal.shade(wood, 0.85), pal.shade(wood, 0.6)], (b.rng.uniform(0.3, 0.8), 2.0, 0.003, 0.2)
    )
