"""Evaluation metrics against poses built with known errors, the two evaluation protocols, and
the device the model runs on and is timed on."""

import itertools
import math

import numpy as np
import pytest
import torch
from conftest import model_with_batch_statistics, random_quaternions

import c2f.evaluate
from c2f import geometry as g
from c2f.clustering import cluster_targets, fit_centroids
from c2f.data.dataset import PoseDataset
from c2f.data.labels import read_labels
from c2f.engine.devices import synchronize
from c2f.errors import C2FError
from c2f.evaluate import (
    PROTOCOLS,
    RECALL_THRESHOLDS,
    evaluate_model,
    format_report,
    model_centroids,
    pose_errors,
    pose_metrics,
    predict_dataset,
    recall_name,
)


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
    true_pose = np.concatenate([rng.normal(size=(9, 3)), random_quaternions(9, rng)], axis=1)
    distances = np.array([0.01, 0.02, 0.45, 0.04, 3.0, 0.2, 0.09, 0.3, 7.0])  # none on a threshold
    angles = np.array([1.0, 20.0, 3.0, 4.0, 9.0, 1.0, 1.5, 12.0, 5.0])
    predicted_scene = true_scene.copy()
    predicted_scene[[1, 6]] = 1 - predicted_scene[[1, 6]]
    predicted = perturbed(true_pose, distances, angles, rng)
    # a predicted quaternion of another sign and length is the same rotation
    predicted[::2, 3:] *= -2.5

    report = pose_metrics(predicted, true_pose, predicted_scene, true_scene, scene_names)
    # the per-image errors: exactly the perturbation, and what the report keeps
    position, orientation = pose_errors(predicted, true_pose)
    np.testing.assert_allclose(position, distances, rtol=0, atol=1e-9)
    np.testing.assert_allclose(orientation, angles, rtol=0, atol=1e-6)
    assert report["position_error_m"] == position.tolist()
    assert report["orientation_error_deg"] == orientation.tolist()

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


def test_authors_protocol_takes_the_true_scenes_centroids_and_the_true_cluster(mini_data):
    labels = read_labels(mini_data / "test.csv")
    scene_names = labels.scene_names
    model = model_with_batch_statistics("efficientnet-lite0", num_scenes=2, position_clusters=2, orientation_clusters=2)
    centroids = fit_centroids(read_labels(mini_data / "train.csv"), 2, 2, scene_names)
    # centroids far apart, so that a different scene or cluster moves the pose by metres
    model.set_centroids(
        torch.as_tensor(centroids.position * 10.0, dtype=torch.float32),
        torch.as_tensor(centroids.orientation, dtype=torch.float32),
    )
    stored = model_centroids(model, scene_names)
    dataset = PoseDataset(
        labels,
        mini_data,
        train=False,
        scene_names=scene_names,
        targets=cluster_targets(labels, stored),
        resize=48,
        crop=48,
    )
    ours = predict_dataset(model, dataset, protocol="ours")
    authors = predict_dataset(model, dataset, protocol="authors")
    true_scene, true_position_cluster = ours["true_scene"], dataset.position_clusters[ours["row"]]
    true_orientation_cluster = dataset.orientation_clusters[ours["row"]]
    # the case must separate the protocols: some images in another scene or another cluster
    assert np.any(ours["scene"] != true_scene)
    assert np.any(ours["position_cluster"] != true_position_cluster)
    assert np.any(ours["orientation_cluster"] != true_orientation_cluster)
    np.testing.assert_array_equal(authors["scene"], ours["scene"])  # embeddings of the predicted scene
    np.testing.assert_array_equal(authors["position_cluster"], true_position_cluster)
    np.testing.assert_array_equal(authors["orientation_cluster"], true_orientation_cluster)
    # same residual (same predicted-scene embedding), only the centroid differs
    ours_centroid = stored.position[ours["scene"], ours["position_cluster"]]
    true_centroid = stored.position[true_scene, true_position_cluster]
    np.testing.assert_allclose(authors["pose"][:, :3] - ours["pose"][:, :3], true_centroid - ours_centroid, atol=1e-4)
    report = evaluate_model(
        model, mini_data, labels, scene_names, resize=48, crop=48, progress=False, protocol="authors"
    )
    assert report["protocol"] == "authors"
    with pytest.raises(C2FError, match="unknown evaluation protocol 'oracle'"):
        evaluate_model(model, mini_data, labels, scene_names, protocol="oracle")


def test_authors_protocol_equals_ours_without_clusters(mini_data):
    labels = read_labels(mini_data / "test.csv")
    model = model_with_batch_statistics("efficientnet-lite0", num_scenes=2, position_clusters=0, orientation_clusters=0)
    reports = {
        protocol: evaluate_model(
            model, mini_data, labels, labels.scene_names, resize=48, crop=48, progress=False, protocol=protocol
        )
        for protocol in PROTOCOLS
    }
    assert reports["ours"]["scenes"] == reports["authors"]["scenes"]
    assert reports["ours"]["protocol"] == "ours"


def test_synchronize_waits_for_a_cuda_device_and_not_for_the_cpu(monkeypatch):
    waited = []
    # the machine may have no GPU: the fake records what c2f asks CUDA to wait for
    monkeypatch.setattr(torch.cuda, "synchronize", waited.append)
    synchronize(torch.device("cpu"))
    synchronize("cuda:1")
    assert waited == [torch.device("cuda", 1)]


def test_the_forward_pass_is_timed_between_two_waits_for_its_device(mini_data, monkeypatch):
    events, ticks = [], itertools.count()
    monkeypatch.setattr(c2f.evaluate, "synchronize", lambda device: events.append(f"wait {device}"))
    # a clock that moves one second per reading, so that the mean time per image is known
    monkeypatch.setattr(c2f.evaluate.time, "perf_counter", lambda: events.append("clock") or float(next(ticks)))
    model = model_with_batch_statistics("efficientnet-lite0", num_scenes=2, position_clusters=2, orientation_clusters=2)
    model.register_forward_pre_hook(lambda module, args: events.append("forward"))
    labels = read_labels(mini_data / "test.csv")
    dataset = PoseDataset(labels, mini_data, train=False, scene_names=labels.scene_names, resize=48, crop=48)
    predictions = predict_dataset(model, dataset, batch_size=3)
    batches = math.ceil(len(dataset) / 3)
    assert events == ["wait cpu", "clock", "forward", "wait cpu", "clock"] * batches
    assert predictions["ms_per_image"] == pytest.approx(1000.0 * batches / len(dataset))
    assert predictions["device"] == "cpu"
