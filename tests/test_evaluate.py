"""Evaluation metrics against poses built with known errors."""

import numpy as np
import pytest

from c2f import geometry as g
from c2f.errors import C2FError
from c2f.evaluate import RECALL_THRESHOLDS, format_report, pose_metrics, recall_name


def perturbed(true_pose, distances, angles_deg, rng):
    """Move each pose by exactly ``distances`` metres and rotate it by exactly ``angles_deg``."""
    directions = rng.standard_normal((len(true_pose), 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    rotations = g.axis_angle_to_quaternion(rng.standard_normal((len(true_pose), 3)), np.radians(angles_deg))
    predicted = np.empty_like(true_pose)
    predicted[:, :3] = true_pose[:, :3] + directions * np.asarray(distances)[:, None]
    predicted[:, 3:] = g.quaternion_multiply(true_pose[:, 3:], rotations)
    return predicted


def test_metrics_equal_hand_computed_values():
    rng = np.random.default_rng(0)
    scene_names = ["a", "b"]
    true_scene = np.array([0] * 5 + [1] * 4)
    true_pose = np.concatenate([rng.normal(size=(9, 3)), g.random_quaternions(9, rng)], axis=1)
    distances = np.array([0.01, 0.02, 0.45, 0.04, 3.0, 0.2, 0.09, 0.3, 7.0])  # none on a threshold
    angles = np.array([1.0, 20.0, 3.0, 4.0, 9.0, 1.0, 1.5, 12.0, 5.0])
    predicted_scene = true_scene.copy()
    predicted_scene[[1, 6]] = 1 - predicted_scene[[1, 6]]
    predicted = perturbed(true_pose, distances, angles, rng)
    # a predicted quaternion of another sign and length is the same rotation
    predicted[::2, 3:] *= -2.5

    report = pose_metrics(predicted, true_pose, predicted_scene, true_scene, scene_names)

    a, b = report["scenes"]["a"], report["scenes"]["b"]
    assert a["images"] == 5 and b["images"] == 4
    assert a["median_position_m"] == pytest.approx(0.04)
    assert a["median_orientation_deg"] == pytest.approx(4.0)
    assert b["median_position_m"] == pytest.approx((0.2 + 0.3) / 2)
    assert b["median_orientation_deg"] == pytest.approx((1.5 + 5.0) / 2)
    assert a["mean_position_m"] == pytest.approx(distances[:5].mean())
    assert b["mean_orientation_deg"] == pytest.approx(angles[5:].mean())
    assert a["scene_accuracy"] == pytest.approx(4 / 5) and b["scene_accuracy"] == pytest.approx(3 / 4)
    assert report["scene_accuracy"] == pytest.approx(7 / 9)
    # the paper's "average" row: mean of the per-scene medians
    assert report["average"]["median_position_m"] == pytest.approx((0.04 + 0.25) / 2)
    assert report["average"]["median_orientation_deg"] == pytest.approx((4.0 + 3.25) / 2)
    # recall at thresholds, by hand: both position and orientation must be within
    for metres, degrees in RECALL_THRESHOLDS:
        inside = (distances <= metres) & (angles <= degrees)
        assert report["overall"][recall_name(metres, degrees)] == pytest.approx(inside.mean()), (metres, degrees)
        assert report["scenes"]["a"][recall_name(metres, degrees)] == pytest.approx(inside[:5].mean())
    assert report["overall"]["recall_5cm_5deg"] == pytest.approx(2 / 9)  # rows 0 and 3 only (row 1 is 20° off)
    table = format_report({**report, "ms_per_image": 1.0, "batch_size": 4})
    assert "average" in table and "0.040" in table


def test_non_finite_predictions_are_reported_not_averaged():
    true_pose = np.tile([0, 0, 0, 1.0, 0, 0, 0], (3, 1))
    predicted = true_pose.copy()
    predicted[1, 0] = np.nan
    with pytest.raises(C2FError, match="1 of 3 predicted poses are not finite"):
        pose_metrics(predicted, true_pose, [0, 0, 0], [0, 0, 0], ["a"])
