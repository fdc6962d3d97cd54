"""Camera walks: smooth hand-held trajectories in free space, and held-out sequences that revisit
the places the training sequences saw."""

import math

import numpy as np
import pytest

from c2f.data.labels import read_labels
from c2f.data.synthetic import SYNTH_PRESETS, build_scene, camera_trajectory, ensure_rendered


def _rotation_angle_deg(a, b) -> float:
    return math.degrees(math.acos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1)))


@pytest.mark.parametrize("kind", SYNTH_PRESETS["tiny"]["scenes"])
def test_trajectories_are_smooth_handheld_walks_in_free_space(kind):
    scene = build_scene(kind, 0, seed=1)
    poses = camera_trajectory(scene, 48, np.random.default_rng(7))
    positions, rotations = poses[:, :3, 3], poses[:, :3, :3]
    size = max(scene.walk.hi - scene.walk.lo)
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert steps.max() < 0.05 * size and steps.max() <= 1.1 * scene.walk.step
    turns = [_rotation_angle_deg(rotations[i], rotations[i + 1]) for i in range(len(poses) - 1)]
    assert max(turns) < 8.0
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", rotations, rotations), np.broadcast_to(np.eye(3), rotations.shape), atol=1e-12
    )
    forward, right = rotations[:, :, 2], rotations[:, :, 0]
    pitch, roll = np.degrees(np.arcsin(forward[:, 2])), np.degrees(np.arcsin(right[:, 2]))
    assert np.all(np.abs(pitch) < 25) and np.all(np.abs(roll) < 6)
    headings = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    assert np.ptp(headings) > math.radians(20)  # the camera looks around
    assert np.all(scene.walk.is_free(positions[:, :2], 0.69 * scene.walk.margin))  # away from walls and furniture
    low, high = scene.walk.heights
    assert np.all((positions[:, 2] >= low) & (positions[:, 2] <= high))


def test_held_out_sequences_revisit_the_places_the_training_sequences_saw():
    """As in 7-Scenes, test sequences cover the same space as the training ones (an absolute pose
    regressor cannot extrapolate to unseen parts of a scene). Uses the cached ``tiny`` render."""
    root = ensure_rendered("tiny", seed=0)
    train, test = read_labels(root / "train.csv"), read_labels(root / "test.csv")
    for scene in train.scene_names:
        seen = train.position[np.array([s == scene for s in train.scene])]
        query = test.position[np.array([s == scene for s in test.scene])]
        nearest = np.linalg.norm(query[:, None, :2] - seen[None, :, :2], axis=2).min(axis=1)
        extent = np.ptp(seen[:, :2], axis=0).max()
        assert np.median(nearest) < 0.05 * extent, (scene, np.median(nearest), extent)
        assert {q for s, q in zip(train.scene, train.seq, strict=True) if s == scene}.isdisjoint(
            {q for s, q in zip(test.scene, test.seq, strict=True) if s == scene}
        )  # whole sequences held out
