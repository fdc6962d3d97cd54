"""The shadow map: shadows of a fixed directional light as a property of surface points.

Shadows are cast by the boxes marked ``casts_shadow`` (a room's shell and the ground slab cast
none). The map is built once per scene, so a surface point is lit or shadowed alike in every
frame.
"""

import math

import numpy as np

from c2f.data.synthetic.boxes import rotate_z, safe_inverse, slab_hits


class ShadowMap:
    """Heights along the light direction of the first shadow caster seen from the light, on a
    grid across the light's beam (an orthographic shadow map). Built once per scene by casting a
    ray per texel against each caster's footprint only, so shadows are a property of surface
    points and cost one look-up per pixel and frame."""

    def __init__(self, light, e1, e2, a0, b0, texel, heights):
        self.light, self.e1, self.e2 = light, e1, e2
        self.a0, self.b0, self.texel, self.heights = a0, b0, texel, heights

    @staticmethod
    def build(light, corners, centre, half, yaw, resolution: int) -> "ShadowMap":
        """The map of unit vector ``light`` (towards the light) for the shadow casters given by their
        corners (K×8×3), centres, half sizes (K×3) and yaws (K), ``resolution`` texels wide."""
        helper = np.array([0.0, 0.0, 1.0]) if abs(light[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(light, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(light, e1)
        a, b, h = corners @ e1, corners @ e2, corners @ light
        a0, b0 = a.min() - 0.01, b.min() - 0.01
        texel = max(a.max() - a0, b.max() - b0) / (resolution - 2)
        heights = np.full((resolution, resolution), -np.inf, dtype=np.float32)
        top = h.max() + 1.0
        for k in range(len(corners)):
            i0, i1 = int((a[k].min() - a0) / texel), int(math.ceil((a[k].max() - a0) / texel))
            j0, j1 = int((b[k].min() - b0) / texel), int(math.ceil((b[k].max() - b0) / texel))
            i1, j1 = min(i1 + 1, resolution), min(j1 + 1, resolution)
            jj, ii = np.mgrid[j0:j1, i0:i1]
            along_e1 = (a0 + (ii.ravel() + 0.5) * texel)[:, None]
            along_e2 = (b0 + (jj.ravel() + 0.5) * texel)[:, None]
            origin = along_e1 * e1 + along_e2 * e2 + top * light
            o = rotate_z(origin - centre[k], -yaw[k])
            d = rotate_z(-light[None], -yaw[k])
            inverse = safe_inverse(d)
            t = slab_hits(
                -half[k][None, None, :] - o[:, None, :],
                half[k][None, None, :] - o[:, None, :],
                np.repeat(inverse, len(o), 0),
                np.zeros(1, dtype=bool),
            )[:, 0]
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
        slope = np.sqrt(np.maximum(1 - facing**2, 0)) / np.maximum(facing, 0.2)
        bias = self.texel * (1.5 + 2.0 * slope) + 1e-4
        i0, j0 = np.floor(fi).astype(np.int64), np.floor(fj).astype(np.int64)
        wi, wj = fi - i0, fj - j0
        lit = np.zeros(len(points))
        for di, dj, weight in (
            (0, 0, (1 - wi) * (1 - wj)),
            (1, 0, wi * (1 - wj)),
            (0, 1, (1 - wi) * wj),
            (1, 1, wi * wj),
        ):
            i, j = i0 + di, j0 + dj
            inside = (i >= 0) & (i < size) & (j >= 0) & (j < size)
            blocker = np.full(len(points), -np.inf)
            blocker[inside] = self.heights[j[inside], i[inside]]
            lit += weight * (height >= blocker - bias)
        return lit
