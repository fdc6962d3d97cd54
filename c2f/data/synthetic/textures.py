"""Procedural textures: colour as a function of a face's own surface coordinates in metres.

A face's albedo depends only on the surface point, never on the camera (plaster noise, stripes,
checkers, bricks, planks, tiles, dots, windows, book shelves, rings). Every pattern is
box-filtered over the pixel's footprint on the surface (analytic anti-aliasing), so distant
stripes fade to their mean instead of shimmering.

Each texture maps face coordinates (u, v) in metres, the pixel footprint w (metres), per-pixel
parameters P (n×5: four pattern numbers and a "grime" amount), colours C (n×3×3) and seeds S
(n,) to albedo (n×3). All are vectorised over pixels, with float64 surface coordinates.
"""

import math

import numpy as np

# Hashing, noise and box-filtered primitives


def _hash01(ix, iy, seed) -> np.ndarray:
    """A well-mixed uniform value in [0, 1) for integer lattice points (uint32 arithmetic wraps)."""
    h = (
        np.asarray(ix, dtype=np.int64).astype(np.uint32) * np.uint32(0x8DA6B343)
        ^ np.asarray(iy, dtype=np.int64).astype(np.uint32) * np.uint32(0xD8163841)
        ^ np.asarray(seed, dtype=np.int64).astype(np.uint32) * np.uint32(0xCB1AB31F)
    )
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


def fbm(x, y, seed, footprint, octaves=3) -> np.ndarray:
    """Fractal noise in about [-1, 1]; ``footprint`` is the pixel size in units of the first
    octave's cell. Octaves whose cells are smaller than ~2 pixels fade to their mean (0), the
    cheap equivalent of filtering them."""
    total = np.zeros_like(x)
    amplitude, weight = 1.0, 0.0
    for octave in range(octaves):
        cell = 0.5**octave
        fade = np.clip((cell / np.maximum(footprint, 1e-9) - 1.0) / 2.0, 0.0, 1.0)
        scale = 2.0**octave
        total += amplitude * fade * (2.0 * _value_noise(x * scale, y * scale, seed + 101 * octave) - 1.0)
        weight += amplitude
        amplitude *= 0.5
    return total / weight


def pulse(x, duty, width) -> np.ndarray:
    """Box-filtered periodic pulse: the fraction of ``[x - width/2, x + width/2]`` (in periods)
    where ``frac(x) < duty``. With ``width`` → 0 it is the sharp pulse; with ``width`` ≫ 1 it
    is ``duty``, the pulse's mean: the analytic anti-aliasing of stripes, checkers and joints."""
    width = np.maximum(width, 1e-6)

    def integral(z):
        whole = np.floor(z)
        return whole * duty + np.minimum(z - whole, duty)

    return (integral(x + width / 2) - integral(x - width / 2)) / width


def mix(a, b, t) -> np.ndarray:
    return a + (b - a) * np.asarray(t)[..., None]


#: Cell sizes (metres) of the two noise layers of :func:`surface_detail`: a fine one for what an
#: indoor camera sees from a metre or two, a coarser one that survives at outdoor distances.
DETAIL_CELLS = (0.12, 0.5)
#: How strongly :func:`surface_detail` modulates the albedo.
DETAIL_CONTRAST = 0.5


def surface_detail(u, v, w, seeds) -> np.ndarray:
    """A multiplicative factor (about 0.2 to 2) of non-repeating fractal noise on every surface:
    the scuffs, stains and grain that real walls and floors have and our plain materials lack.

    Without it, Structure-from-Motion (COLMAP's SIFT) found about 70 keypoints in a ``tiny``
    frame of a room and registered 16 % of lounge_c's frames; with it, over 200 keypoints and
    nearly all frames (see ``data/README.md``). Hashed per surface (``seeds``), so no two faces
    share a pattern, and filtered by the pixel footprint ``w`` like every texture."""
    detail = sum(
        fbm(u / cell, v / cell, seeds + 313 * (k + 1), w / cell, octaves=3) for k, cell in enumerate(DETAIL_CELLS)
    )
    return np.clip(1 + DETAIL_CONTRAST * detail, 0.2, 2.0)


# Textures


def _tex_plaster(u, v, w, P, C, S):
    """Two colours blended by fractal noise of cell P0 and contrast P1 (walls, stone, fabric, foliage)."""
    n = fbm(u / P[:, 0], v / P[:, 0], S, w / P[:, 0], octaves=4)
    return mix(C[:, 0], C[:, 1], np.clip(0.5 + P[:, 1] * n, 0, 1))


def _tex_stripes(u, v, w, P, C, S):
    """Stripes at angle P0 (radians), period P1, duty P2 (wallpaper, awnings, code on screens)."""
    s = (u * np.cos(P[:, 0]) + v * np.sin(P[:, 0])) / P[:, 1]
    return mix(C[:, 0], C[:, 1], pulse(s, P[:, 2], w / P[:, 1]))


def _tex_checker(u, v, w, P, C, S):
    """Checkerboard of P0 × P1 cells (floors). The box filter is separable, so the filtered
    XOR of two filtered square waves is exact."""
    fu, fv = pulse(u / P[:, 0], 0.5, w / P[:, 0]), pulse(v / P[:, 1], 0.5, w / P[:, 1])
    base = mix(C[:, 0], C[:, 1], fu * (1 - fv) + (1 - fu) * fv)
    return base * (1 + 0.08 * fbm(u / 0.7, v / 0.7, S, w / 0.7))[:, None]


def _tex_bricks(u, v, w, P, C, S):
    """Running-bond bricks P0 long, P1 high, mortar P2; each brick's shade from its own hash."""
    row = np.floor(v / P[:, 1])
    x = u / P[:, 0] + 0.5 * np.mod(row, 2)
    mortar_v = pulse(v / P[:, 1], P[:, 2] / P[:, 1], w / P[:, 1])
    mortar_u = pulse(x, P[:, 2] / P[:, 0], w / P[:, 0])
    mortar = 1 - (1 - mortar_u) * (1 - mortar_v)
    column = np.floor(x)
    brick = mix(C[:, 0], C[:, 1], _hash01(column, row, S) * P[:, 3])
    brick = brick * (0.92 + 0.16 * _hash01(column, row, S + 7))[:, None]
    return mix(brick, C[:, 2], mortar)


def _tex_planks(u, v, w, P, C, S):
    """Wooden planks P0 wide (across v) and P1 long (along u), seams P2, grain along u."""
    row = np.floor(v / P[:, 0])
    x = u / P[:, 1] + _hash01(row, 0, S)
    seam_v = pulse(v / P[:, 0], P[:, 2] / P[:, 0], w / P[:, 0])
    seam_u = pulse(x, P[:, 2] / P[:, 1], w / P[:, 1])
    seam = 1 - (1 - seam_v) * (1 - seam_u)
    plank = mix(C[:, 0], C[:, 1], _hash01(np.floor(x), row, S))
    grain = fbm(u / 0.9, v / 0.03, S + 3, w / 0.03, octaves=2)
    plank = plank * (1 + P[:, 3] * grain)[:, None]
    return mix(plank, C[:, 2], seam)


def _tex_tiles(u, v, w, P, C, S):
    """Tiles or panels P0 × P1 with grout P2; each tile's colour between C0 and C1 by P3·hash."""
    iu, iv = np.floor(u / P[:, 0]), np.floor(v / P[:, 1])
    grout_u = pulse(u / P[:, 0], P[:, 2] / P[:, 0], w / P[:, 0])
    grout_v = pulse(v / P[:, 1], P[:, 2] / P[:, 1], w / P[:, 1])
    grout = 1 - (1 - grout_u) * (1 - grout_v)
    tile = mix(C[:, 0], C[:, 1], _hash01(iu, iv, S) * P[:, 3])
    return mix(tile, C[:, 2], grout)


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
    return mix(C[:, 0], disc, cover)


def _tex_windows(u, v, w, P, C, S):
    """A facade: a grid of windows every P0 metres along u and P1 up v, each P2 × P3 of its cell;
    glass C1 (some panes lighter), frames C2, wall C0 with noise."""
    wall = C[:, 0] * (1 + 0.12 * fbm(u / 1.5, v / 1.5, S, w / 1.5))[:, None]
    x, y = u / P[:, 0], v / P[:, 1]
    outer = pulse(x - (1 - P[:, 2]) / 2, P[:, 2], w / P[:, 0]) * pulse(y - 0.3, P[:, 3], w / P[:, 1])
    frame_u, frame_v = 0.06 / P[:, 0], 0.06 / P[:, 1]
    inner = pulse(x - (1 - P[:, 2]) / 2 - frame_u, P[:, 2] - 2 * frame_u, w / P[:, 0]) * pulse(
        y - 0.3 - frame_v, P[:, 3] - 2 * frame_v, w / P[:, 1]
    )
    pane = C[:, 1] * (0.65 + 0.7 * _hash01(np.floor(x), np.floor(y), S))[:, None]
    out = mix(wall, C[:, 2], outer)
    return mix(out, pane, inner)


def _tex_books(u, v, w, P, C, S):
    """A book shelf: rows P0 high with boards P2 thick, books about P1 wide of varied colour and height."""
    row = np.floor(v / P[:, 0])
    in_row = v / P[:, 0] - row
    x = u / P[:, 1] + _hash01(row, 5, S)
    book = np.floor(x)
    height = 0.55 + 0.4 * _hash01(book, row, S + 1)
    spine = np.clip((height - in_row) * P[:, 0] / np.maximum(w, 1e-6) + 0.5, 0, 1)
    spine = spine * (1 - pulse(x, 0.1, w / P[:, 1]))
    tint = _hash01(book, row, S + 2)
    colour = mix(C[:, 0], C[:, 1], tint) * (0.6 + 0.6 * _hash01(book, row, S + 3))[:, None]
    shelf = mix(C[:, 2] * 0.35, colour, spine)
    board = pulse(v / P[:, 0], P[:, 2] / P[:, 0], w / P[:, 0])
    return mix(shelf, C[:, 2], board)


def _tex_rings(u, v, w, P, C, S):
    """Concentric rings of period P2 around (P0, P1) (posters, rugs)."""
    r = np.hypot(u - P[:, 0], v - P[:, 1]) / P[:, 2]
    return mix(C[:, 0], C[:, 1], pulse(r, 0.5, w / P[:, 2]))


TEXTURES = {
    "plaster": _tex_plaster,
    "stripes": _tex_stripes,
    "checker": _tex_checker,
    "bricks": _tex_bricks,
    "planks": _tex_planks,
    "tiles": _tex_tiles,
    "dots": _tex_dots,
    "windows": _tex_windows,
    "books": _tex_books,
    "rings": _tex_rings,
}
TEXTURE_NAMES = list(TEXTURES)
