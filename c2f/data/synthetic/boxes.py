"""Box geometry shared by the ray caster and the shadow map: turning about the vertical axis and
the slab test of rays against axis-aligned boxes.

A box turned by ``yaw`` about +z is tested by turning the rays by ``-yaw`` instead, so every test
is against axis-aligned boxes.
"""

import math

import numpy as np


def rotate_z(points, angle) -> np.ndarray:
    """Rotate points (…×3) by ``angle`` about +z."""
    c, s = math.cos(angle), math.sin(angle)
    out = np.array(points, dtype=np.float64, copy=True)
    out[..., 0] = c * points[..., 0] - s * points[..., 1]
    out[..., 1] = s * points[..., 0] + c * points[..., 1]
    return out


def safe_inverse(d: np.ndarray) -> np.ndarray:
    """1/d with zero components replaced by a huge finite value (so slab tests never see 0·∞)."""
    tiny = np.float32(1e-20) if d.dtype == np.float32 else 1e-300
    return 1.0 / np.where(np.abs(d) < tiny, np.where(d < 0, -tiny, tiny), d)


def slab_hits(origin_minus_lo, origin_minus_hi, inverse, inside):
    """Visible-hit ray parameters against boxes (the slab test). ``origin_minus_*`` are
    (lo - o) and (hi - o), shape (B, 3) for a shared origin or (N, B, 3); ``inverse`` is 1/d,
    (N, 3). Returns (N, B): the entry parameter for an ordinary box, the exit for a box seen
    from inside, ``inf`` where the ray misses. Axis by axis with elementwise operations:
    reducing over a length-3 axis is several times slower in numpy."""
    near = far = None
    for axis in range(3):
        scale = inverse[:, axis, None]
        t1 = origin_minus_lo[..., axis] * scale
        t2 = origin_minus_hi[..., axis] * scale
        axis_near, axis_far = np.minimum(t1, t2), np.maximum(t1, t2)
        near = axis_near if near is None else np.maximum(near, axis_near)
        far = axis_far if far is None else np.minimum(far, axis_far)
    hit = np.where(inside[None, :], far, near)
    valid = (near <= far) & (hit > 1e-4)
    return np.where(valid, hit, np.float32(np.inf))
