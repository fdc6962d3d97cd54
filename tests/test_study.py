"""The accuracy study's methods on tiny data: training lowers each trained method's error,
retrieval finds a training image's own pose, and the quick study fills every row and column."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO_ROOT, tiny_overrides

from c2f.checkpoint import read_checkpoint
from c2f.config import TrainConfig, apply_overrides, load_preset
from c2f.data.dataset import PoseDataset
from c2f.data.labels import read_labels
from c2f.data.synthetic import ensure_rendered
from c2f.evaluate import RECALL_THRESHOLDS, evaluate_model, predict_dataset, recall_name
from c2f.geometry import orientation_error_deg, position_error
from c2f.model import model_from_checkpoint
from c2f.study.accuracy import (
    ALL_SEEDS,
    MAIN_CLUSTERS,
    METHOD_LABELS,
    METHODS,
    run_accuracy,
    study_config,
    study_overrides,
)
from c2f.study.accuracy_report import format_accuracy
from c2f.study.baselines import ImageRetrieval, PoseNetAPR, train_apr
from c2f.study.cache import ensure_trained
from c2f.study.claims import claims
from c2f.study.intervals import average_of_scene_means, average_of_scene_medians
from c2f.train import start_run, train


def median_errors(predicted, true):
    return (
        float(np.median(position_error(predicted[:, :3], true[:, :3]))),
        float(np.median(orientation_error_deg(predicted[:, 3:], true[:, 3:]))),
    )


def one_scene(mini_data, train):
    labels = read_labels(mini_data / "train.csv")
    name = labels.scene_names[0]
    return PoseDataset(
        labels.select(scenes=[name]),
        mini_data,
        train=train,
        scene_names=[name],
        resize=48,
        crop=48,
        color_jitter=(0.0, 0.0, 0.0, 0.0),
    )


def test_posenet_starts_at_the_mean_pose_and_training_lowers_its_error(mini_data):
    torch.manual_seed(0)
    model = PoseNetAPR("efficientnet-lite0", pretrained=True, hidden=64)
    train_set, eval_set = one_scene(mini_data, True), one_scene(mini_data, False)
    model.set_mean_pose(train_set.poses)
    np.testing.assert_allclose(model.mean_pose[:3].numpy(), train_set.poses[:, :3].mean(axis=0), atol=1e-5)
    assert float(model.mean_pose[3:].norm()) == pytest.approx(1.0, abs=1e-6)
    before = median_errors(predict_dataset(model, eval_set)["pose"], eval_set.poses)
    mean_pose = np.tile(model.mean_pose.numpy(), (len(eval_set), 1))
    assert before == pytest.approx(median_errors(mean_pose, eval_set.poses), abs=1e-5)  # it starts at the mean
    losses = train_apr(model, train_set, TrainConfig(batch_size=4, lr=1e-3), steps=60, seed=0)
    after = median_errors(predict_dataset(model, eval_set)["pose"], eval_set.poses)
    assert len(losses) == 60 and all(math.isfinite(v) for v in losses)
    assert np.mean(losses[-10:]) < np.mean(losses[:10])
    # On its training images the regressor must beat the mean pose it started from.
    assert after[0] < 0.85 * before[0]
    assert after[1] < before[1]


def test_mean_pose_averages_quaternions_of_either_sign():
    model = PoseNetAPR("efficientnet-lite0", pretrained=False, hidden=8)
    poses = np.array([[0, 0, 0, *rotation_about_z(10.0)], [2, 4, 6, *-rotation_about_z(30.0)]])
    model.set_mean_pose(poses)
    mean = model.mean_pose.double().numpy()
    np.testing.assert_allclose(mean[:3], [1, 2, 3], atol=1e-6)
    assert orientation_error_deg(mean[None, 3:], rotation_about_z(20.0)[None])[0] < 1e-3


def test_retrieval_returns_a_training_images_own_pose_and_scene(mini_data):
    labels = read_labels(mini_data / "train.csv")
    train_set = PoseDataset(labels, mini_data, train=False, resize=48, crop=48)
    retrieval = ImageRetrieval(k=3).fit(train_set)
    predicted = retrieval.predict(train_set)
    expected = train_set.poses.astype(np.float64)
    expected[:, 3:] /= np.linalg.norm(expected[:, 3:], axis=1, keepdims=True)
    np.testing.assert_array_equal(predicted["neighbours"][:, 0], np.arange(len(train_set)))
    np.testing.assert_allclose(predicted["nearest"], expected, atol=1e-12)
    np.testing.assert_array_equal(predicted["scene"], train_set.scene_ids)
    assert np.all(predicted["distances"][:, 0] < 1e-3)
    # The exact match (distance 0 in float64) outweighs the others (1/1e-6 against 1/d): the
    # interpolation stays on it.
    position, orientation = median_errors(predicted["interpolated"], expected)
    assert position < 1e-3 and orientation < 0.1


def rotation_about_z(degrees):
    half = np.radians(degrees) / 2
    return np.array([np.cos(half), 0.0, 0.0, np.sin(half)])


def test_retrieval_neighbours_and_interpolation_match_independent_arithmetic():
    retrieval = ImageRetrieval.__new__(ImageRetrieval)
    retrieval.k = 2
    generator = np.random.default_rng(0)
    retrieval.descriptors = generator.normal(size=(8, 5)).astype(np.float32)
    retrieval.descriptors /= np.linalg.norm(retrieval.descriptors, axis=1, keepdims=True)
    # Rotations about z by 10°, 20°, ...; every other one stored with the opposite sign.
    angles = 10.0 * np.arange(1, 9)
    quaternions = np.array([rotation_about_z(a) * (-1) ** i for i, a in enumerate(angles)])
    retrieval.poses = np.concatenate([generator.normal(size=(8, 3)), quaternions], axis=1)
    retrieval.scenes = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    queries = generator.normal(size=(12, 5)).astype(np.float32)
    queries /= np.linalg.norm(queries, axis=1, keepdims=True)
    predicted = retrieval.predict_descriptors(queries)
    crossed = 0
    for i, query in enumerate(queries):
        distances = np.linalg.norm(retrieval.descriptors.astype(np.float64) - query, axis=1)
        ranked = np.argsort(distances)
        scene = retrieval.scenes[ranked[0]]
        crossed += retrieval.scenes[ranked[1]] != scene  # the global second is of another scene
        expected = [row for row in ranked if retrieval.scenes[row] == scene][:2]
        assert list(predicted["neighbours"][i]) == expected
        assert predicted["scene"][i] == scene
        weights = 1 / (distances[expected] + 1e-6)
        weights /= weights.sum()
        np.testing.assert_allclose(predicted["interpolated"][i, :3], weights @ retrieval.poses[expected, :3], atol=1e-5)
        # Opposite signs are one rotation: the average lies between the two angles (about z,
        # at the weighted mean angle up to the chordal-mean error), not at a cancelled zero.
        first, second = angles[expected]
        mean_angle = 2 * np.degrees(
            np.arctan2(abs(predicted["interpolated"][i, 6]), abs(predicted["interpolated"][i, 3]))
        )
        assert min(first, second) - 1e-6 <= mean_angle <= max(first, second) + 1e-6
        assert mean_angle == pytest.approx(weights @ angles[expected], abs=0.1)
        np.testing.assert_allclose(predicted["interpolated"][i, 4:6], 0.0, atol=1e-12)
    assert crossed > 0, "no query had a neighbour of another scene: the scene restriction went untested"


@pytest.mark.slow
def test_transformer_training_lowers_the_error_with_and_without_clusters(mini_data, tmp_path):
    for clusters in (0, 2):
        errors = []
        for steps in (1, 40):
            # The pretrained backbone: with a random one, eval-mode BatchNorm statistics (momentum
            # 0.01) are still those of initialisation after 40 steps, and eval means nothing.
            config = apply_overrides(
                load_preset("tiny"),
                tiny_overrides(
                    epochs=40,
                    max_steps=steps,
                    **{
                        "model.position_clusters": clusters,
                        "model.orientation_clusters": clusters,
                        "model.pretrained_backbone": True,
                    },
                ),
            )
            last = train(
                config, mini_data, mini_data / "train.csv", tmp_path / f"k{clusters}-{steps}", log=lambda *_: None
            )
            checkpoint = read_checkpoint(last)
            report = evaluate_model(
                model_from_checkpoint(checkpoint),
                mini_data,
                mini_data / "train.csv",
                checkpoint["scene_names"],
                resize=48,
                crop=48,
                progress=False,
            )
            errors.append(report["average"]["median_position_m"])
        assert errors[1] < errors[0], (clusters, errors)


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    """The quick study on two seeds, saved and read back as JSON (what the notebook reads)."""
    out = tmp_path_factory.mktemp("study") / "accuracy.json"
    study = run_accuracy(out=out, quick=True, repeats=2, log=None)
    return study, json.loads(out.read_text())


@pytest.mark.slow
def test_quick_study_fills_every_row_and_column(quick_study):
    study, saved = quick_study
    assert saved["methods"] == list(METHODS) and saved["seeds"] == [0, 1] and saved["quick"] is True
    statistics = [
        "median_position_m",
        "median_orientation_deg",
        "scene_accuracy",
        *(recall_name(m, d) for m, d in RECALL_THRESHOLDS),
    ]
    images = len(saved["test_scene_ids"])
    for method in METHODS:
        runs = saved["runs"][method]
        assert [run["seed"] for run in runs] == ([0, 1] if method in ALL_SEEDS else [0])
        c2f = method.startswith("c2f_")
        for run in runs:
            reports = [run, run["authors"]] if c2f else [run]
            assert ("authors" in run) == c2f
            for report in reports:
                assert set(report["scenes"]) == set(saved["scene_names"])
                assert all(math.isfinite(report["scenes"][s][k]) for s in saved["scene_names"] for k in statistics)
            if "steps" in run:  # a Transformer: per-image errors, for pairing
                assert all(len(report["errors"][key]) == images for report in reports for key in report["errors"])
        summary = saved["summary"][method]
        for scene in saved["scene_names"]:
            values = [run["scenes"][scene]["median_position_m"] for run in runs]
            cell = summary["scenes"][scene]["median_position_m"]
            assert cell["mean"] == pytest.approx(np.mean(values))
            assert cell["std"] == pytest.approx(np.std(values, ddof=1) if len(values) > 1 else 0.0)
        if c2f:
            authors = [run["authors"]["average"]["median_position_m"] for run in runs]
            assert summary["authors"]["average"]["median_position_m"]["mean"] == pytest.approx(np.mean(authors))
    assert set(saved["scene_extent_m"]) == set(saved["scene_names"])
    assert all(extent > 0 for extent in saved["scene_extent_m"].values())
    # The per-scene APRs are told the scene; the others have to find it.
    assert all(run["scene_accuracy"] == 1.0 for run in saved["runs"]["posenet"])
    keys = [row["key"] for row in saved["claims"]]
    assert keys == [claim.key for claim in claims(MAIN_CLUSTERS)] + ["scaling"]
    for row in saved["claims"]:
        protocols = {"ours"} if row["key"] in ("scene_classification", "scaling") else {"ours", "authors"}
        assert set(row["results"]) == protocols
        assert all(
            result["verdict"] in ("holds", "does not hold", "inconclusive") for result in row["results"].values()
        )
    text = format_accuracy(study)
    for label in study["labels"].values():
        assert label in text
    for scene in saved["scene_names"]:
        assert scene in text
    assert "spread over seeds" in text and "recall" in text and "authors' protocol" in text
    assert all(row["text"] in text for row in saved["claims"])


def test_per_image_errors_give_back_the_reported_medians(quick_study):
    _, saved = quick_study
    scene_ids = np.asarray(saved["test_scene_ids"])
    for method in METHODS:
        for run in saved["runs"][method]:
            for report in [run, run.get("authors")] if "errors" in run else []:
                if report is None:
                    continue
                errors = report["errors"]
                for key, name in (("position_m", "median_position_m"), ("orientation_deg", "median_orientation_deg")):
                    average = average_of_scene_medians(np.asarray(errors[key]), scene_ids)
                    assert average == pytest.approx(report["average"][name], abs=1e-3), (method, key)
                accuracy = average_of_scene_means(np.asarray(errors["scene_correct"]), scene_ids)
                assert accuracy == pytest.approx(report["average"]["scene_accuracy"])


def test_init_rows_start_from_the_ms_transformers_weights_and_train_its_schedule(quick_study, tmp_path):
    _, saved = quick_study
    base = ensure_trained("tiny", seed=0, overrides=study_overrides(True, 0), data_seed=0, log=None)
    rows = (("c2f_init", MAIN_CLUSTERS), ("ms_transformer_longer", 0), ("c2f_init_short", MAIN_CLUSTERS))
    for method, clusters in rows:
        overrides = study_overrides(True, clusters, init_from=base, method=method)
        trained = read_checkpoint(ensure_trained("tiny", seed=0, overrides=overrides, data_seed=0, log=None))
        assert trained["train_config"]["init_from"] == str(base)
        # The model such a run starts from: every tensor of the MS-Transformer that the c2f
        # model has, except the centroids; only the cluster classifiers are new.
        config = study_config("tiny", 0, True, clusters, init_from=base, method=method)
        data = ensure_rendered(config.synthetic, seed=0)
        start = start_run(config, data, data / "train.csv", tmp_path / method, resume=False, log=None)
        fresh = start.module.model.state_dict()
        ms_state = read_checkpoint(base)["model"]
        copied = [key for key in fresh if key in ms_state and "centroids" not in key]
        assert sorted(set(fresh) - set(copied) - {"position_centroids", "orientation_centroids"}) == (
            sorted(f"{b}_cluster_classifier.{p}" for b in ("orientation", "position") for p in ("bias", "weight"))
            if clusters
            else []
        )
        for key in copied:
            assert torch.equal(fresh[key], ms_state[key]), key
        row, base_row = saved["runs"][method][0], saved["runs"]["ms_transformer"][0]
        # the authors' main rows fine-tune for the whole schedule: as many steps as the MS-Transformer
        # took from scratch; the short variant half of them
        assert row["initialised_from"] == "ms_transformer"
        assert row["steps"] == (base_row["steps"] // 2 if method == "c2f_init_short" else base_row["steps"])
        assert row["total_steps"] == base_row["steps"] + row["steps"]
        assert row["total_train_s"] == pytest.approx(base_row["train_s"] + row["train_s"])


def test_bench_accuracy_rejects_a_bad_repeat_count():
    result = subprocess.run(
        [sys.executable, "-m", "c2f", "bench", "accuracy", "--quick", "--repeats", "0"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "argument --repeats: must be at least 1, got 0" in result.stderr


@pytest.mark.slow
def test_saved_rows_are_read_back_instead_of_recomputed(tmp_path, monkeypatch):
    import c2f.study.accuracy as study_module

    rows = tmp_path / "rows"
    first = study_module.accuracy_study(quick=True, seeds=(0,), log=None, rows_dir=rows)
    assert sorted(p.stem for p in rows.glob("*.json")) == sorted(f"{m}-seed0" for m in METHODS)

    def must_not_run(*args, **kwargs):
        raise AssertionError("a saved row was recomputed")

    monkeypatch.setattr(study_module, "run_transformer", must_not_run)
    monkeypatch.setattr(study_module, "run_posenet", must_not_run)
    monkeypatch.setattr(study_module, "run_retrieval", must_not_run)
    again = study_module.accuracy_study(quick=True, seeds=(0,), log=None, rows_dir=rows, train=False)
    assert again["runs"] == json.loads(json.dumps(first["runs"]))
    measured = [row["results"] for row in first["claims"] if row["key"] != "scaling"]  # timings are re-measured
    assert [row["results"] for row in again["claims"] if row["key"] != "scaling"] == measured
    # a row saved under other settings is not taken for this one
    path = rows / "c2f_init-seed0.json"
    saved = json.loads(path.read_text())
    path.write_text(json.dumps({**saved, "fingerprint": "0" * 16}))
    with pytest.raises(AssertionError, match="recomputed"):
        study_module.accuracy_study(quick=True, seeds=(0,), log=None, rows_dir=rows, train=False)


def test_without_training_missing_runs_make_a_partial_study(tmp_path, monkeypatch):
    import c2f.study.accuracy as study_module

    monkeypatch.setattr(study_module, "cached_run", lambda *args, **kwargs: (None, None, None, False))
    methods = ("ms_transformer", "c2f_init")
    partial = study_module.accuracy_study(quick=True, seeds=(0,), methods=methods, log=None, train=False)
    assert partial["partial"] is True and "summary" not in partial and "claims" not in partial
    assert [m.split(",")[0] for m in partial["missing"]] == [METHOD_LABELS[m] for m in methods]
