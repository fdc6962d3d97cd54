"""Pose geometry: quaternions, rotation matrices, 4×4 poses and pose errors (numpy only).

Conventions used everywhere in c2f:

* A quaternion is ``(w, x, y, z)``, scalar first, as in the authors' labels files.
  ``q`` and ``-q`` are the same rotation; :func:`canonical_quaternion` picks ``w >= 0``.
* A pose is a 7-vector ``[x, y, z, qw, qx, qy, qz]`` or a 4×4 matrix ``[[R, t], [0, 1]]``.
  For 7-Scenes the matrix is camera-to-world: ``t`` is the camera centre in world coordinates
  and ``R`` turns camera axes into world axes.
* The camera frame is OpenCV's: x right, y down, z forward (the optical axis).

Every function accepts a single item or a stack (leading dimensions are broadcast) and returns
float64 arrays.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def _as_quaternions(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternions need a last dimension of 4, got shape {q.shape}")
    return q


def quaternion_norm(q) -> np.ndarray:
    """The Euclidean norm over the last axis without overflow: a finite quaternion of huge
    components (1e200, say) has a finite norm, where squaring them would give inf."""
    q = _as_quaternions(q)
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(q, axis=-1)
    overflow = ~np.isfinite(norm) & np.all(np.isfinite(q), axis=-1)
    if np.any(overflow):  # rescale only those: every other norm keeps numpy's exact bits
        scale = np.max(np.abs(q[overflow]), axis=-1)
        norm = np.array(norm, copy=True)
        norm[overflow] = scale * np.linalg.norm(q[overflow] / scale[:, None], axis=-1)
    return norm


def normalize_quaternion(q) -> np.ndarray:
    """Scale quaternions to unit norm; a zero (or non-finite) quaternion is an error, not a NaN."""
    q = _as_quaternions(q)
    norm = quaternion_norm(q)[..., None]
    if not np.all(np.isfinite(norm)) or np.any(norm < _EPS):
        raise ValueError("cannot normalise a quaternion of zero or non-finite norm")
    return q / norm


def canonical_quaternion(q) -> np.ndarray:
    """Unit quaternions with ``w >= 0`` (the sign convention of the authors' 7-Scenes labels).

    A rotation by exactly 180° has ``w = 0``; then the first non-zero of ``x, y, z`` is made
    positive, so that ``q`` and ``-q`` always give the same output.
    """
    q = normalize_quaternion(q)
    nonzero = q != 0
    first = np.argmax(nonzero, axis=-1)[..., None]  # every unit quaternion has a non-zero part
    leading = np.take_along_axis(q, first, axis=-1)
    return np.where(leading < 0, -q, q) + 0.0  # + 0.0 turns -0.0 into 0.0: bit-identical outputs


def align_to(q, reference) -> np.ndarray:
    """``q`` (unit, …×4) flipped onto the hemisphere of ``reference``: ``⟨q, reference⟩ >= 0``.

    ``q`` and ``-q`` are one rotation, but a loss that compares quaternions component-wise
    (``||q - q̂||``) sees them 2 apart. Aligning every target with the quaternion the prediction
    starts from (its centroid) makes the target the same whatever sign the label had. A target
    exactly 90° in 4-D from its reference (dot product 0) falls back to
    :func:`canonical_quaternion`, so the result never depends on the input's sign.
    """
    q = normalize_quaternion(q)
    dot = np.sum(q * np.asarray(reference, dtype=np.float64), axis=-1, keepdims=True)
    return np.where(dot < 0, -q, np.where(dot > 0, q, canonical_quaternion(q))) + 0.0


def quaternion_conjugate(q) -> np.ndarray:
    """``(w, -x, -y, -z)``: the inverse rotation for a unit quaternion."""
    q = _as_quaternions(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quaternion_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a ⊗ b``: the rotation ``b`` followed by ``a`` (as matrices, ``R(a) @ R(b)``)."""
    a = _as_quaternions(a)
    b = _as_quaternions(b)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrices (…×3×3) of quaternions; the input is normalised first."""
    w, x, y, z = np.moveaxis(normalize_quaternion(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quaternion(rotation) -> np.ndarray:
    """Unit quaternions (w >= 0) of rotation matrices (…×3×3).

    Shepperd's method: of the four candidate formulas (one per quaternion component) use the one
    whose component is largest, so no division is by a small number. This keeps the result
    accurate near 180°, where ``w`` → 0 and the textbook ``w = sqrt(1 + trace) / 2`` formula loses
    all precision in the other components.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices need shape (..., 3, 3), got {r.shape}")
    m00, m01, m02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    m10, m11, m12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    m20, m21, m22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    # 4·(component)² for each of w, x, y, z
    squares = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    # candidate quaternions, each scaled by 4·(its largest-component value)
    candidates = np.stack(
        [
            np.stack([squares[..., 0], m21 - m12, m02 - m20, m10 - m01], -1),
            np.stack([m21 - m12, squares[..., 1], m10 + m01, m02 + m20], -1),
            np.stack([m02 - m20, m10 + m01, squares[..., 2], m21 + m12], -1),
            np.stack([m10 - m01, m02 + m20, m21 + m12, squares[..., 3]], -1),
        ],
        axis=-2,
    )
    best = np.argmax(squares, axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    return canonical_quaternion(q)


def pose_to_matrix(position, quaternion) -> np.ndarray:
    """4×4 homogeneous matrices ``[[R(q), t], [0, 0, 0, 1]]``."""
    position = np.asarray(position, dtype=np.float64)
    rotation = quaternion_to_matrix(quaternion)
    shape = np.broadcast_shapes(position.shape[:-1], rotation.shape[:-2])
    matrix = np.zeros(shape + (4, 4))
    matrix[..., :3, :3] = rotation
    matrix[..., :3, 3] = position
    matrix[..., 3, 3] = 1.0
    return matrix


def matrix_to_pose(matrix) -> tuple[np.ndarray, np.ndarray]:
    """``(t, q)`` of 4×4 matrices, ``q`` with ``w >= 0``. The 3×3 block must be a rotation."""
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape[-2:] != (4, 4):
        raise ValueError(f"pose matrices need shape (..., 4, 4), got {matrix.shape}")
    return matrix[..., :3, 3].copy(), matrix_to_quaternion(matrix[..., :3, :3])


def invert_pose_matrix(matrix) -> np.ndarray:
    """Inverse of rigid 4×4 transforms (camera-to-world ↔ world-to-camera)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    rotation_t = np.swapaxes(matrix[..., :3, :3], -1, -2)
    inverse = np.zeros_like(matrix)
    inverse[..., :3, :3] = rotation_t
    inverse[..., :3, 3] = -(rotation_t @ matrix[..., :3, 3:4])[..., 0]
    inverse[..., 3, 3] = 1.0
    return inverse


def position_error(predicted, true) -> np.ndarray:
    """Euclidean distance between positions (in the labels' unit: metres)."""
    return np.linalg.norm(np.asarray(predicted, np.float64) - np.asarray(true, np.float64), axis=-1)


def orientation_error_deg(predicted, true) -> np.ndarray:
    """Angle of the relative rotation in degrees: the paper's ``2·acos(|⟨q̂, q⟩|)``, never NaN.

    ``acos`` is badly conditioned at 1 (an error of 0° comes out as ~3e-6° in float64, and
    rounding can push ``|⟨q̂, q⟩|`` above 1, where the authors' unclamped code returns NaN).
    We compute the same angle as ``2·atan2(|r_xyz|, |r_w|)`` of the relative quaternion
    ``r = q̂* ⊗ q``, which is exact at 0° and 180°; :func:`orientation_error_deg_acos` is the
    clamped textbook form, kept to show that the two agree.
    """
    relative = quaternion_multiply(quaternion_conjugate(normalize_quaternion(predicted)), normalize_quaternion(true))
    return np.degrees(2.0 * np.arctan2(np.linalg.norm(relative[..., 1:], axis=-1), np.abs(relative[..., 0])))


def orientation_error_deg_acos(predicted, true) -> np.ndarray:
    """``2·acos(|⟨q̂, q⟩|)`` in degrees with the dot product clamped to [0, 1]."""
    dot = np.abs(np.sum(normalize_quaternion(predicted) * normalize_quaternion(true), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


def align_hemisphere(quaternions) -> np.ndarray:
    """Flip quaternions (N×4) onto one hemisphere around their principal direction.

    Because ``q`` and ``-q`` are one rotation, averaging or clustering raw quaternions can cancel
    two nearly identical rotations into the zero vector. The principal direction ``m`` (top
    eigenvector of ``Σ q qᵀ``, which does not change when any ``q`` flips sign) gives a consistent
    hemisphere: every output has ``⟨q, m⟩ >= 0``. ``m`` itself is signed so that its ``w`` is
    non-negative, so the result is deterministic.
    """
    q = normalize_quaternion(quaternions)
    if q.ndim != 2:
        raise ValueError(f"align_hemisphere takes an N×4 array, got shape {q.shape}")
    if len(q) == 0:
        return q
    _, eigenvectors = np.linalg.eigh(q.T @ q)
    principal = eigenvectors[:, -1]
    if principal[0] < 0 or (principal[0] == 0 and principal[np.nonzero(principal)[0][0]] < 0):
        principal = -principal
    return np.where((q @ principal)[:, None] < 0, -q, q)


def axis_angle_to_quaternion(axis, angle_rad) -> np.ndarray:
    """Quaternion of a rotation by ``angle_rad`` about ``axis`` (normalised here)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def nearest_rotation(block: np.ndarray) -> tuple[np.ndarray, float]:
    """The rotation closest to a 3×3 matrix in the Frobenius norm, and that distance.

    For a reflection-like block (``det < 0``) the closest *rotation* is returned, and its
    distance is large, so the caller's tolerance check rejects it.
    """
    u, _, vt = np.linalg.svd(block)
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    rotation = u @ fix @ vt
    return rotation, float(np.linalg.norm(block - rotation))
