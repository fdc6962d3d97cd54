import numpy as np
import pytest
from conftest import random_quaternions

from c2f import geometry as g
from c2f.clustering import Centroids, assign_clusters, fit_centroids, orientation_targets, quantisation_error
from c2f.data.labels import Labels, read_labels
from c2f.errors import C2FError


def make_labels(positions, quaternions, scenes, splits=None):
    n = len(positions)
    return Labels(
        list(scenes),
        list(splits or ["train"] * n),
        ["seq-01"] * n,
        [f"img{i}.png" for i in range(n)],
        positions,
        quaternions,
        "test.csv",
    )


def test_two_blobs_are_found_per_scene():
    rng = np.random.default_rng(0)
    centres = {"a": [[0, 0, 0], [10, 0, 0]], "b": [[0, 50, 0], [0, -50, 5]]}
    positions, scenes = [], []
    for scene, (c0, c1) in centres.items():
        for c in (c0, c1):
            positions.append(rng.normal(c, 0.1, size=(30, 3)))
            scenes += [scene] * 30
    positions = np.concatenate(positions)
    labels = make_labels(positions, random_quaternions(len(positions), rng), scenes)
    centroids = fit_centroids(labels, 2, 1)
    assert centroids.scene_names == ["a", "b"]
    assert centroids.position.shape == (2, 2, 3) and centroids.orientation.shape == (2, 1, 4)
    for s, scene in enumerate(["a", "b"]):
        found = sorted(map(tuple, np.round(centroids.position[s])))
        assert found == sorted(map(tuple, np.array(centres[scene], float)))
    position_ids, _ = assign_clusters(labels, centroids)
    # each blob of 30 rows lands in one cluster, the two blobs of a scene in different ones
    for blob in range(4):
        assert len(set(position_ids[blob * 30 : (blob + 1) * 30])) == 1
    assert position_ids[0] != position_ids[30] and position_ids[60] != position_ids[90]


def test_orientation_clusters_ignore_quaternion_sign():
    rng = np.random.default_rng(1)
    # two rotations 90° apart, each sampled with random sign: 2 true clusters, 4 sign-clusters
    centres = [g.axis_angle_to_quaternion([0, 0, 1], 0.0), g.axis_angle_to_quaternion([0, 0, 1], np.pi / 2)]
    qs = []
    for c in centres:
        noise = [g.axis_angle_to_quaternion(rng.standard_normal(3), rng.uniform(0, 0.05)) for _ in range(40)]
        qs.append(g.quaternion_multiply(c, np.array(noise)) * rng.choice([-1.0, 1.0], size=(40, 1)))
    qs = np.concatenate(qs)
    labels = make_labels(rng.normal(size=(80, 3)), qs, ["s"] * 80)
    centroids = fit_centroids(labels, 1, 2)
    np.testing.assert_allclose(np.linalg.norm(centroids.orientation[0], axis=1), 1.0, atol=1e-12)
    angles = sorted(g.orientation_error_deg(centroids.orientation[0], centres[0]))
    assert angles[0] < 3.0 and abs(angles[1] - 90.0) < 3.0
    _, orientation_ids = assign_clusters(labels, centroids)
    assert len(set(orientation_ids[:40])) == 1 and len(set(orientation_ids[40:])) == 1
    assert orientation_ids[0] != orientation_ids[40]


def test_only_training_rows_are_used():
    rng = np.random.default_rng(2)
    positions = np.concatenate([rng.normal(0, 0.1, (20, 3)), rng.normal(100, 0.1, (20, 3))])
    labels = make_labels(positions, random_quaternions(40, rng), ["s"] * 40, ["train"] * 20 + ["test"] * 20)
    centroids = fit_centroids(labels, 1, 1)
    assert np.linalg.norm(centroids.position[0, 0]) < 0.2


def test_k_larger_than_a_scene_is_a_clear_error():
    rng = np.random.default_rng(3)
    labels = make_labels(rng.normal(size=(7, 3)), random_quaternions(7, rng), ["big"] * 4 + ["small"] * 3)
    with pytest.raises(C2FError, match=r"scene 'small' has 3 training row\(s\), fewer than the 4 clusters"):
        fit_centroids(labels, 4, 1)


def test_zero_clusters_gives_empty_centroids_and_saves(tmp_path):
    rng = np.random.default_rng(4)
    labels = make_labels(rng.normal(size=(6, 3)), random_quaternions(6, rng), ["a"] * 3 + ["b"] * 3)
    centroids = fit_centroids(labels, 0, 0)
    assert centroids.position.shape == (2, 0, 3) and centroids.orientation.shape == (2, 0, 4)
    for suffix in (".json", ".npz"):
        loaded = Centroids.load(centroids.save(tmp_path / f"c{suffix}"))
        assert loaded.position.shape == (2, 0, 3) and loaded.scene_names == ["a", "b"]


def test_save_load_round_trip_without_pickle(tmp_path):
    rng = np.random.default_rng(5)
    labels = make_labels(rng.normal(size=(20, 3)), random_quaternions(20, rng), ["a"] * 10 + ["b"] * 10)
    centroids = fit_centroids(labels, 3, 2)
    for suffix in (".json", ".npz"):
        loaded = Centroids.load(centroids.save(tmp_path / f"c{suffix}"))
        assert loaded.scene_names == centroids.scene_names
        np.testing.assert_array_equal(loaded.position, centroids.position)
        np.testing.assert_array_equal(loaded.orientation, centroids.orientation)
    (tmp_path / "bad.json").write_text('{"position": 1}')
    with pytest.raises(C2FError, match="bad.json"):
        Centroids.load(tmp_path / "bad.json")
    with pytest.raises(C2FError, match="pkl"):
        centroids.save(tmp_path / "c.pkl")


def test_quantisation_error_on_the_authors_labels(reference_dir):
    """The reference README's medians: chess 0.81 → 0.30 m, heads 0.41 → 0.12 m,
    King's College 28.8 → 5.8 m, Shop Facade 10.8 → 2.5 m for K = 1 → 8."""
    files = [
        "7scenes_chess_train.csv",
        "7scenes_heads_train.csv",
        "cambridge_KingsCollege_train.csv",
        "cambridge_ShopFacade_train.csv",
    ]
    labels = Labels.concatenate([read_labels(reference_dir / "labels" / f) for f in files])
    expected = {
        1: {"chess": 0.81, "heads": 0.41, "KingsCollege": 28.8, "ShopFacade": 10.8},
        8: {"chess": 0.30, "heads": 0.12, "KingsCollege": 5.8, "ShopFacade": 2.5},
    }
    for k, medians in expected.items():
        centroids = fit_centroids(labels, k, k)
        position, orientation = quantisation_error(labels, centroids)
        scene_ids = labels.scene_ids(centroids.scene_names)
        assert np.all(np.isfinite(orientation))
        for scene, median in medians.items():
            got = np.median(position[scene_ids == centroids.scene_names.index(scene)])
            assert got == pytest.approx(median, abs=0.01 if median < 1 else 0.1), scene


@pytest.mark.parametrize(
    "name, kx, kq, opposite",
    [("7scenes_redkitchen_train.csv", 1, 2, 46), ("cambridge_StMarysChurch_train.csv", 4, 4, 45)],
)
def test_orientation_targets_lie_on_their_centroids_hemisphere(reference_dir, name, kx, kq, opposite):
    """With the authors' K per data set: the labels as written put ``opposite`` rows on the far
    side of *our* hemisphere-aligned centroids, none on the far side of the authors' raw ones."""
    labels = read_labels(reference_dir / "labels" / name)
    authors = fit_centroids(labels, kx, kq, clustering="authors")
    authors_ids = assign_clusters(labels, authors)[1]
    theirs = authors.orientation[labels.scene_ids(authors.scene_names), authors_ids]
    assert int((np.sum(labels.raw_orientation * theirs, axis=1) < 0).sum()) == 0
    centroids = fit_centroids(labels, kx, kq)
    _, orientation_ids = assign_clusters(labels, centroids)
    assigned = centroids.orientation[labels.scene_ids(centroids.scene_names), orientation_ids]
    assert int((np.sum(labels.orientation * assigned, axis=1) < 0).sum()) == opposite
    targets = orientation_targets(labels, centroids, orientation_ids)
    assert np.all(np.sum(targets * assigned, axis=1) >= 0)
    # the same rotations, only signs changed
    np.testing.assert_allclose(np.abs(np.sum(targets * labels.orientation, axis=1)), 1.0, atol=1e-12)


def test_orientation_targets_do_not_depend_on_the_label_sign():
    rng = np.random.default_rng(4)
    quaternions = random_quaternions(60, rng)
    quaternions[:3] = [[0.0, 0.6, -0.8, 0.0], [0.0, 0.0, -1.0, 0.0], [0.5, -0.5, 0.5, -0.5]]  # w = 0 ties
    labels = make_labels(rng.normal(size=(60, 3)), quaternions, ["a"] * 30 + ["b"] * 30)
    negated = make_labels(
        labels.position, labels.orientation * np.where(np.arange(60) % 3 == 0, -1, 1)[:, None], labels.scene
    )
    for k in (0, 3):
        centroids = fit_centroids(labels, k, k)
        np.testing.assert_array_equal(fit_centroids(negated, k, k).orientation, centroids.orientation)
        expected = orientation_targets(labels, centroids if k else None)
        np.testing.assert_array_equal(orientation_targets(negated, centroids if k else None), expected)
        if k == 0:
            assert np.all(expected[:, 0] >= 0)
