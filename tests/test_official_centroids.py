"""The authors' weights get the authors' centroids and the authors' oracle rule.

Their classifiers learned the ids of one scikit-learn ``KMeans(n_clusters=K, random_state=170)``
per scene (``n_init=10``, k-means++) on the raw training positions and raw quaternions of the
labels file their commands train on, in KMeans' own centroid order; a test pose's cluster is
``kmeans.predict`` of its raw vector (``../shared/reference/README.md``, "Centroids"). These tests
refit that recipe independently, from the CSV text, and compare it with what a converted model
carries, on the authors' own labels files.
"""

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import absent_shared
from sklearn.cluster import KMeans

from c2f.checkpoint import make_checkpoint, read_checkpoint, save_atomic
from c2f.clustering import assign_clusters, fit_centroids
from c2f.data.labels import Labels, read_labels
from c2f.errors import C2FError
from c2f.evaluate import model_centroids, oracle_targets
from c2f.geometry import orientation_error_deg
from c2f.official import convert_official, load_official
from c2f.predictor import Predictor

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference"
LABELS = REFERENCE / "labels"
# the training file their commands use, the per-scene test files, Kx, Kq (their configs)
DATASETS = {
    "7scenes": (
        "7scenes_all_scenes.csv",
        [f"7scenes_{s}_test.csv" for s in ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs")],
        1,
        2,
    ),
    "cambridge": (
        "cambridge_four_scenes.csv",
        [f"cambridge_{s}_test.csv" for s in ("KingsCollege", "OldHospital", "ShopFacade", "StMarysChurch")],
        4,
        4,
    ),
}


def raw_rows(path: Path) -> dict[str, np.ndarray]:
    """Per scene, the raw ``t1..q4`` numbers of a labels CSV in file order, read with csv alone."""
    rows: dict[str, list] = {}
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            rows.setdefault(row["scene"], []).append(
                [float(row[k]) for k in ("t1", "t2", "t3", "q1", "q2", "q3", "q4")]
            )
    return {scene: np.array(values) for scene, values in rows.items()}


def authors_kmeans(points: np.ndarray, clusters: int) -> KMeans:
    return KMeans(n_clusters=clusters, random_state=170, n_init=10).fit(points)


def authors_layout_state_dict(reference: dict, scenes: int, kx: int, kq: int) -> dict:
    """The small reference model's weights (the authors' key layout) resized to ``scenes`` scene
    queries and ``kx`` / ``kq`` cluster classes, as their 7-Scenes or Cambridge files have."""
    state_dict = dict(reference["state_dict"])
    generator = torch.Generator().manual_seed(0)
    d = state_dict["query_embed_t.weight"].shape[1]
    for key, rows in (
        ("query_embed_t.weight", scenes),
        ("query_embed_rot.weight", scenes),
        ("t_cluster_embed.weight", kx),
        ("rot_cluster_embed.weight", kq),
    ):
        state_dict[key] = torch.randn(rows, d, generator=generator) * 0.1
    state_dict["t_cluster_embed.bias"] = torch.zeros(kx)
    state_dict["rot_cluster_embed.bias"] = torch.zeros(kq)
    return state_dict


@pytest.fixture(scope="module", params=sorted(DATASETS))
def converted(request, tmp_path_factory):
    """(dataset name, the converted checkpoint read back, per-scene independent KMeans)."""
    small = REFERENCE / "official_c2f_small.pt"
    if not small.is_file() or not LABELS.is_dir():
        absent_shared("reference")
    train_file, _, kx, kq = DATASETS[request.param]
    train = raw_rows(LABELS / train_file)
    scenes = sorted(train)  # their scene ids are the sorted names
    state_dict = authors_layout_state_dict(torch.load(small, weights_only=True), len(scenes), kx, kq)
    out = tmp_path_factory.mktemp(request.param) / "converted.pt"
    convert_official(state_dict, out, labels=LABELS / train_file, source=train_file)
    kmeans = {
        scene: (authors_kmeans(train[scene][:, :3], kx), authors_kmeans(train[scene][:, 3:], kq)) for scene in scenes
    }
    return request.param, read_checkpoint(out), kmeans


def test_a_converted_model_carries_the_authors_kmeans_centroids_index_for_index(converted):
    name, checkpoint, kmeans = converted
    assert checkpoint["clustering"] == "authors"
    assert checkpoint["scene_names"] == sorted(kmeans)
    position = checkpoint["model"]["position_centroids"].double().numpy()
    orientation = checkpoint["model"]["orientation_centroids"].double().numpy()
    for s, scene in enumerate(checkpoint["scene_names"]):
        position_kmeans, orientation_kmeans = kmeans[scene]
        # the model's buffers are float32: equal up to its rounding (6e-8 relative), far inside 1e-6
        np.testing.assert_allclose(position[s], position_kmeans.cluster_centers_, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(orientation[s], orientation_kmeans.cluster_centers_, rtol=1e-6, atol=1e-6)
    # ... and the float64 fit behind them is the independent one to 1e-6 absolute
    train_file, _, kx, kq = DATASETS[name]
    fitted = fit_centroids(read_labels(LABELS / train_file), kx, kq, clustering="authors")
    for s, scene in enumerate(fitted.scene_names):
        np.testing.assert_allclose(fitted.position[s], kmeans[scene][0].cluster_centers_, rtol=0, atol=1e-6)
        np.testing.assert_allclose(fitted.orientation[s], kmeans[scene][1].cluster_centers_, rtol=0, atol=1e-6)


def test_our_hemisphere_clustering_would_have_paired_their_classifiers_with_other_centroids(converted):
    # The test of the test: the recipe matters. On the authors' labels our own clustering puts
    # orientation centroids elsewhere (index for index, beyond 0.5 degrees; ours are also unit
    # length, theirs raw means) in redkitchen, ShopFacade and StMarysChurch, so comparing with our
    # recipe would have failed the test above.
    name, checkpoint, kmeans = converted
    train_file, _, kx, kq = DATASETS[name]
    ours = fit_centroids(read_labels(LABELS / train_file), kx, kq)
    differs = {
        scene
        for s, scene in enumerate(ours.scene_names)
        if orientation_error_deg(ours.orientation[s], kmeans[scene][1].cluster_centers_).max() > 0.5
    }
    assert differs == ({"redkitchen"} if name == "7scenes" else {"ShopFacade", "StMarysChurch"})


def test_the_authors_protocol_gives_a_converted_model_kmeans_predict_of_every_test_row(converted):
    name, checkpoint, kmeans = converted
    _, test_files, _, _ = DATASETS[name]
    predictor = Predictor.from_checkpoint(checkpoint)
    test = Labels.concatenate([read_labels(LABELS / file) for file in test_files], source="test")
    targets = oracle_targets(test, predictor.model, predictor.scene_names)
    rule_differs = 0
    offset = 0
    for file in test_files:
        for scene, rows in raw_rows(LABELS / file).items():
            position_kmeans, orientation_kmeans = kmeans[scene]
            count = len(rows)
            expected_position = position_kmeans.predict(rows[:, :3])
            expected_orientation = orientation_kmeans.predict(rows[:, 3:])
            assert np.array_equal(targets.position_cluster[offset : offset + count], expected_position), scene
            assert np.array_equal(targets.orientation_cluster[offset : offset + count], expected_orientation), scene
            # our rule (largest |<q, c>|) on the same centroids: not always the same cluster
            ours = np.abs(rows[:, 3:] @ orientation_kmeans.cluster_centers_.T).argmax(1)
            rule_differs += int((ours != expected_orientation).sum())
            offset += count
    assert offset == len(test)
    if name == "cambridge":
        assert rule_differs > 0  # the two rules disagree on some of their test rows: the rule matters


def test_the_cluster_rule_follows_the_centroids_recipe():
    # q and -q: our rule gives both the same cluster, the authors' (Euclidean on raw vectors) does not
    centroids = fit_centroids(
        Labels(
            ["s"] * 4,
            ["train"] * 4,
            ["seq"] * 4,
            [f"{i}.png" for i in range(4)],
            np.zeros((4, 3)),
            np.array([[1, 0, 0, 0], [0.99, 0.141, 0, 0], [0.7, 0, 0.714, 0], [0.69, 0, 0.724, 0]]),
        ),
        1,
        2,
        clustering="authors",
    )
    near_first = np.array([[0.995, 0.1, 0, 0]])
    query = Labels(
        ["s"] * 2, ["test"] * 2, ["q"] * 2, ["a", "b"], np.zeros((2, 3)), np.vstack([near_first, -near_first])
    )
    authors = assign_clusters(query, centroids)[1]
    ours = assign_clusters(query, type(centroids)(centroids.scene_names, centroids.position, centroids.orientation))[1]
    first = int(np.argmax(centroids.orientation[0] @ near_first[0]))
    assert ours.tolist() == [first, first]
    assert authors[0] == first and authors[1] != first


def test_an_older_conversion_with_zero_centroids_refuses_to_predict(tmp_path):
    small = REFERENCE / "official_c2f_small.pt"
    if not small.is_file():
        absent_shared("reference")
    reference = torch.load(small, weights_only=True)
    model = load_official(
        reference["state_dict"], reference["inputs"]["position_centroids"], reference["inputs"]["orientation_centroids"]
    )
    model.set_centroids(torch.zeros(2, 3), torch.zeros(2, 4))  # what convert-official without labels used to write
    path = save_atomic(make_checkpoint(model), tmp_path / "old.pt")
    with pytest.raises(C2FError, match=r"old.pt: position_centroids are all zero.*--labels TRAIN.csv"):
        Predictor.from_checkpoint(path)
    assert model_centroids(model, ["a", "b", "c"]).clustering == "authors"
