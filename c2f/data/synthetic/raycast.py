"""Ray casting and shading: one frame of a scene from a camera pose.

Every pixel's ray is cast exactly against the boxes (slab tests, after culling the boxes outside
the view frustum), so images obey real projective geometry: parallax, occlusion.

**Appearance is view-independent.** A hit's colour is its face's texture (with decals), lit by a
fixed directional light (Lambert + ambient) with shadows from the scene's shadow map, times a
corner darkening that depends only on the surface point. So with photometric effects off, a
surface point has the same colour in every frame. Rays that hit nothing see the sky (outdoors)
and have no depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from c2f.data.synthetic.boxes import rotate_z, safe_inverse, slab_hits
from c2f.data.synthetic.camera import Camera
from c2f.data.synthetic.scene import Scene
from c2f.data.synthetic.textures import TEXTURE_NAMES, TEXTURES, fbm, mix, surface_detail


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
        o = rotate_z(origin[None], -group["yaw"])[0].astype(np.float32)
        d = rotate_z(directions, -group["yaw"]).astype(np.float32)
        inverse = safe_inverse(d)
        lo, hi = group["lo"][select] - o, group["hi"][select] - o
        inside = group["inside"][select]
        chunk = max(256, int(3_000_000 // (3 * len(index))))
        for start in range(0, n, chunk):
            part = slice(start, start + chunk)
            t = slab_hits(lo, hi, inverse[part], inside)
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
    outside = (
        np.all(z < 1e-3, axis=1)
        | np.all(x + z * (camera.cx + 1) / camera.fx < 0, axis=1)
        | np.all(x - z * (camera.width - camera.cx) / camera.fx > 0, axis=1)
        | np.all(y + z * (camera.cy + 1) / camera.fy < 0, axis=1)
        | np.all(y - z * (camera.height - camera.cy) / camera.fy > 0, axis=1)
    )
    return ~outside | scene.inside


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
    _paste_decals(scene, albedo, box, face, u, v, footprint)
    facing = np.sum(normal * scene.light, axis=1)
    direct = np.maximum(facing, 0.0)
    if scene.shadow_map is not None:
        lit_side = np.nonzero(direct > 0)[0]
        direct[lit_side] *= scene.shadow_map.lit(points[lit_side], facing[lit_side])
    light = scene.ambient[None] + direct[:, None] * scene.light_colour[None]
    return albedo * light * _occlusion(scene, points, box, normal)[:, None]


def _paste_decals(scene: Scene, albedo, box, face, u, v, footprint) -> None:
    """Blend each decal (with its border) into ``albedo`` over its rectangle, edges anti-aliased
    by the footprint."""
    for k in range(len(scene.decal_box)):
        u0, v0, u1, v1 = scene.decal_rect[k]
        near = np.nonzero(
            (box == scene.decal_box[k])
            & (face == scene.decal_face[k])
            & (u > u0 - footprint)
            & (u < u1 + footprint)
            & (v > v0 - footprint)
            & (v < v1 + footprint)
        )[0]
        if len(near) == 0:
            continue
        du, dv, w = u[near] - u0, v[near] - v0, footprint[near]
        edge = np.minimum(np.minimum(du, u1 - u[near]), np.minimum(dv, v1 - v[near]))
        m = np.full(len(near), scene.decal_material[k])
        decal = _albedo(scene, m, du, dv, w, scene.material_seed[m] + 31 * k)
        if scene.decal_border[k] > 0:
            border = np.clip((scene.decal_border[k] - edge) / np.maximum(w, 1e-6) + 0.5, 0, 1)
            decal = mix(decal, scene.decal_border_colour[k], border)
        cover = np.clip(edge / np.maximum(w, 1e-6) + 0.5, 0, 1)
        albedo[near] = mix(albedo[near], decal, cover)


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
    normal = np.stack(
        [
            cos * normal_local[:, 0] - sin * normal_local[:, 1],
            sin * normal_local[:, 0] + cos * normal_local[:, 1],
            normal_local[:, 2],
        ],
        1,
    )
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
        colour = TEXTURES[TEXTURE_NAMES[kind]](u[sel], v[sel], w[sel], params, scene.colours[m], seeds[sel])
        grime = params[:, 4]
        colour = colour * (1 + grime * fbm(u[sel] / 1.7, v[sel] / 1.7, seeds[sel] + 77, w[sel] / 1.7, 2))[:, None]
        colour = colour * surface_detail(u[sel], v[sel], w[sel], seeds[sel])[:, None]
        out[sel] = colour
    return out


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


def _sky_colour(scene: Scene, directions: np.ndarray) -> np.ndarray:
    """Sky of a direction only (a point at infinity looks the same from every camera position):
    horizon-to-zenith gradient with noise clouds on a far plane."""
    horizon, zenith, cloud = (np.asarray(c, dtype=np.float64) for c in scene.sky)
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    up = np.clip(d[:, 2], 0, 1)
    colour = mix(horizon, zenith, np.sqrt(up))
    plane = d[:, :2] / (up[:, None] + 0.08) * 1.5
    cover = np.clip((fbm(plane[:, 0], plane[:, 1], 4242, 0.0, 4) - 0.05) * 2.5, 0, 1) * np.clip(up * 8, 0, 1)
    return mix(colour, cloud, 0.8 * cover)
