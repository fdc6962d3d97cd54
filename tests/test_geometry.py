import numpy as np
import pytest
from conftest import random_quaternions

from c2f import geometry as g


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def axis_angle_matrix(axis, angle):
    """Rodrigues' formula, written independently of c2f.geometry."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_quaternion_to_matrix_matches_rodrigues(rng):
    for _ in range(50):
        axis, angle = rng.standard_normal(3), rng.uniform(-np.pi, np.pi)
        q = g.axis_angle_to_quaternion(axis, angle)
        np.testing.assert_allclose(g.quaternion_to_matrix(q), axis_angle_matrix(axis, angle), atol=1e-12)


def test_random_rotations_round_trip(rng):
    q = random_quaternions(2000, rng)
    rotation = g.quaternion_to_matrix(q)
    np.testing.assert_allclose(
        rotation @ np.swapaxes(rotation, 1, 2), np.broadcast_to(np.eye(3), rotation.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0, atol=1e-12)
    back = g.matrix_to_quaternion(rotation)
    assert np.all(back[:, 0] >= 0)
    np.testing.assert_allclose(back, q, atol=1e-12)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (-1, 2, 3)])
def test_matrix_to_quaternion_near_180_degrees(axis):
    for angle in (np.pi, np.pi - 1e-9, np.pi - 1e-5, -np.pi + 1e-7):
        rotation = axis_angle_matrix(axis, angle)
        q = g.matrix_to_quaternion(rotation)
        assert abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(g.quaternion_to_matrix(q), rotation, atol=1e-12)
        # the recovered axis is the true axis (up to sign)
        unit = np.asarray(axis, float) / np.linalg.norm(axis)
        assert abs(abs(q[1:] @ unit) - np.linalg.norm(q[1:])) < 1e-9


def test_w_near_zero_is_canonicalised():
    q = g.canonical_quaternion([-1e-14, 0.6, -0.8, 0.0])
    assert q[0] >= 0
    np.testing.assert_allclose(np.abs(q), [1e-14, 0.6, 0.8, 0.0], atol=1e-15)
    q = g.canonical_quaternion([-0.2, 0.0, 0.0, 0.1])
    np.testing.assert_allclose(q, np.array([0.2, 0.0, 0.0, -0.1]) / np.hypot(0.2, 0.1))


def test_non_unit_input_is_normalised(rng):
    q = random_quaternions(10, rng)
    scaled = q * rng.uniform(0.1, 7.0, size=(10, 1))
    np.testing.assert_allclose(g.quaternion_to_matrix(scaled), g.quaternion_to_matrix(q), atol=1e-12)
    np.testing.assert_allclose(g.orientation_error_deg(scaled, q), 0.0, atol=1e-9)


def test_zero_quaternion_is_an_error_not_nan():
    with pytest.raises(ValueError, match="zero"):
        g.normalize_quaternion([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        g.orientation_error_deg([0, 0, 0, 0], [1, 0, 0, 0])


def test_product_composes_matrices_and_conjugate_inverts(rng):
    a, b = random_quaternions(100, rng), random_quaternions(100, rng)
    np.testing.assert_allclose(
        g.quaternion_to_matrix(g.quaternion_multiply(a, b)),
        g.quaternion_to_matrix(a) @ g.quaternion_to_matrix(b),
        atol=1e-12,
    )
    identity = g.quaternion_multiply(a, g.quaternion_conjugate(a))
    np.testing.assert_allclose(identity, np.tile([1.0, 0, 0, 0], (100, 1)), atol=1e-12)


def test_pose_matrix_round_trip_and_inverse(rng):
    t = rng.normal(scale=5.0, size=(20, 3))
    q = random_quaternions(20, rng)
    matrix = g.pose_to_matrix(t, q)
    t2, q2 = g.matrix_to_pose(matrix)
    np.testing.assert_allclose(t2, t, atol=1e-12)
    np.testing.assert_allclose(q2, q, atol=1e-12)
    np.testing.assert_allclose(
        g.invert_pose_matrix(matrix) @ matrix, np.broadcast_to(np.eye(4), matrix.shape), atol=1e-12
    )
    np.testing.assert_allclose(g.invert_pose_matrix(matrix), np.linalg.inv(matrix), atol=1e-10)


def test_position_error_is_euclidean():
    assert g.position_error([1.0, 2.0, 3.0], [4.0, 6.0, 3.0]) == pytest.approx(5.0)


def test_orientation_error_equals_rotation_angle(rng):
    for _ in range(100):
        q = random_quaternions(1, rng)[0]
        axis, angle = rng.standard_normal(3), rng.uniform(0, np.pi)
        rotated = g.quaternion_multiply(q, g.axis_angle_to_quaternion(axis, angle))
        assert g.orientation_error_deg(rotated, q) == pytest.approx(np.degrees(angle), abs=1e-8)
        # q and -q are one rotation
        assert g.orientation_error_deg(-rotated, q) == pytest.approx(np.degrees(angle), abs=1e-8)


def test_orientation_error_never_nan_and_agrees_with_clamped_acos(rng):
    q = random_quaternions(1000, rng)
    # identical inputs, where an unclamped acos of a dot product slightly above 1 gives NaN
    same = g.orientation_error_deg(q, q * (1 + 1e-16))
    assert np.all(np.isfinite(same)) and same.max() < 1e-6
    p = random_quaternions(1000, rng)
    np.testing.assert_allclose(g.orientation_error_deg(q, p), g.orientation_error_deg_acos(q, p), atol=1e-6)
    assert np.all(g.orientation_error_deg(q, p) <= 180.0 + 1e-9)


def test_align_hemisphere_flips_signs_only(rng):
    base = g.axis_angle_to_quaternion([0.3, 1.0, -0.2], 2.5)  # some rotation
    small = [g.axis_angle_to_quaternion(rng.standard_normal(3), rng.uniform(0, 0.3)) for _ in range(200)]
    cluster = g.quaternion_multiply(base, np.array(small))
    signs = rng.choice([-1.0, 1.0], size=(200, 1))
    aligned = g.align_hemisphere(cluster * signs)
    # every output is ±input
    assert np.all(np.isclose(np.abs(np.sum(aligned * cluster, axis=1)), 1.0))
    # all on one hemisphere: pairwise dot products of a tight cluster are positive
    assert (aligned @ aligned.T).min() > 0
    # the mean no longer cancels out
    assert np.linalg.norm(aligned.mean(axis=0)) > 0.9
    # independent of the input signs
    np.testing.assert_allclose(g.align_hemisphere(cluster), aligned, atol=1e-12)


def test_canonical_and_aligned_quaternions_ignore_the_sign(rng):
    q = np.concatenate([random_quaternions(20, rng), [[0.0, 0.0, -0.6, 0.8], [0.0, -1.0, 0.0, 0.0]]])
    reference = np.concatenate([random_quaternions(20, rng), [[1.0, 0, 0, 0], [0.0, 0.0, 1.0, 0.0]]])
    signs = np.where(np.arange(len(q)) % 2 == 0, -1.0, 1.0)[:, None]
    for function in (g.canonical_quaternion, lambda x: g.align_to(x, reference)):
        np.testing.assert_array_equal(function(q * signs), function(q))
        np.testing.assert_allclose(np.abs(np.sum(function(q) * q, axis=1)), 1.0, atol=1e-12)
    aligned = g.align_to(q, reference)
    assert np.all(np.sum(aligned * reference, axis=1) >= 0)
    np.testing.assert_array_equal(aligned[-2:], [[0.0, 0.0, 0.6, -0.8], [0.0, 1.0, 0.0, 0.0]])  # dot 0: canonical
