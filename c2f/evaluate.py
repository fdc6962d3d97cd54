"""Evaluation and prediction: the paper's metrics, under one of two protocols.

``ours`` (the default): the model sees nothing but the image. It picks the scene itself, and
that scene's cluster and centroids stored in the checkpoint, so a wrongly classified scene or
cluster costs what it would cost in deployment.

``authors``: what the authors' released test code really does, and so how the paper's c2f
numbers were measured. Their loop means to drop the ground-truth cluster ids but clears keys the
model never reads; the model then takes the embeddings of the *predicted* scene, but the
centroids of the *true* scene (named on their command line) and the cluster of the *true* test
pose (its nearest centroid). Cluster classification is bypassed: an oracle. With K = 0 the two
protocols are the same.

Metrics per scene, as the paper's tables: median position error (m) and median orientation error
(°, ``2·acos(|⟨q̂, q⟩|)``, never NaN); plus means, scene classification accuracy and the share of
images within the usual thresholds. ``average`` is the mean of the per-scene values (the
paper's "average" row), not a median over all images pooled.

Devices: a :class:`c2f.predictor.Predictor` runs where it was built (its runtime decides: the
compiled ones run on the CPU only). The report records the device, and its forward-pass time
waits for the device (:func:`c2f.engine.devices.synchronize`).
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm  # the text bar: a notebook keeps its final state (a widget bar is saved at 0 %)

from c2f.clustering import Centroids, cluster_targets
from c2f.data.dataset import PoseDataset
from c2f.data.labels import Labels, read_labels
from c2f.engine.devices import synchronize
from c2f.errors import C2FError
from c2f.files import write_json
from c2f.geometry import orientation_error_deg, position_error
from c2f.model import unit_quaternion_pose

RECALL_THRESHOLDS = ((0.05, 5.0), (0.10, 10.0), (0.25, 2.0), (0.50, 5.0), (5.0, 10.0))


def recall_name(metres: float, degrees: float) -> str:
    return f"recall_{int(round(metres * 100))}cm_{int(round(degrees))}deg"


def pose_errors(predicted_pose, true_pose) -> tuple[np.ndarray, np.ndarray]:
    """Per-image errors of N×7 poses: position (m) and orientation (°, ``2·acos(|⟨q̂, q⟩|)``)."""
    predicted_pose = np.asarray(predicted_pose, dtype=np.float64)
    true_pose = np.asarray(true_pose, dtype=np.float64)
    position = position_error(predicted_pose[:, :3], true_pose[:, :3])
    return position, orientation_error_deg(predicted_pose[:, 3:], true_pose[:, 3:])


def pose_metrics(predicted_pose, true_pose, predicted_scene, true_scene, scene_names) -> dict:
    """Per-scene and averaged metrics of predictions (N×7 poses, N scene indices each)."""
    predicted_pose = np.asarray(predicted_pose, dtype=np.float64)
    predicted_scene = np.asarray(predicted_scene)
    true_scene = np.asarray(true_scene)
    bad = ~np.all(np.isfinite(predicted_pose), axis=1)
    if bad.any():
        raise C2FError(
            f"{int(bad.sum())} of {len(bad)} predicted poses are not finite (first at row "
            f"{int(np.nonzero(bad)[0][0])}); the model is broken, no metric computed"
        )
    position, orientation = pose_errors(predicted_pose, true_pose)
    correct = predicted_scene == true_scene

    def summary(rows: np.ndarray) -> dict:
        values = {
            "images": int(rows.sum()),
            "median_position_m": float(np.median(position[rows])),
            "median_orientation_deg": float(np.median(orientation[rows])),
            "mean_position_m": float(np.mean(position[rows])),
            "mean_orientation_deg": float(np.mean(orientation[rows])),
            "scene_accuracy": float(np.mean(correct[rows])),
        }
        for metres, degrees in RECALL_THRESHOLDS:
            values[recall_name(metres, degrees)] = float(
                np.mean((position[rows] <= metres) & (orientation[rows] <= degrees))
            )
        return values

    scenes = {}
    for index, name in enumerate(scene_names):
        rows = true_scene == index
        if rows.any():
            scenes[name] = summary(rows)
    if not scenes:
        raise C2FError("no images to evaluate")
    average = {
        key: float(np.mean([s[key] for s in scenes.values()])) for key in next(iter(scenes.values())) if key != "images"
    }
    average["images"] = int(len(true_scene))
    return {
        "scenes": scenes,
        "average": average,
        "overall": summary(np.ones(len(true_scene), dtype=bool)),
        "scene_accuracy": float(np.mean(correct)),
        "position_error_m": position.tolist(),
        "orientation_error_deg": orientation.tolist(),
    }


PROTOCOLS = ("ours", "authors")


def check_protocol(protocol: str) -> str:
    if protocol not in PROTOCOLS:
        raise C2FError(f"unknown evaluation protocol '{protocol}': choose one of {', '.join(PROTOCOLS)}")
    return protocol


@torch.inference_mode()
def predict_dataset(model, dataset, batch_size: int = 32, progress: bool = False, protocol: str = "ours") -> dict:
    """Run ``model`` over a :class:`PoseDataset` under ``protocol`` (module docstring).

    ``model``: a :class:`c2f.model.C2FMSTransformer` (put in eval mode; training's validation)
    or a :class:`c2f.predictor.Predictor` (its runner, on its device). ``ours`` gives it the image
    alone; ``authors`` also the true scene's centroids and the true pose's cluster ids, which the
    dataset must then carry (build it with the model's centroids: :func:`oracle_targets`).
    """
    check_protocol(protocol)
    if protocol == "authors" and getattr(dataset, "position_clusters", None) is None:
        raise C2FError(
            "the authors' protocol needs each test pose's cluster: build the PoseDataset with "
            "targets=c2f.clustering.cluster_targets(rows, model centroids)"
        )
    if isinstance(model, torch.nn.Module):
        model.eval()
        device = next(model.parameters()).device
    else:
        device = model.device  # a Predictor's inputs go where its runner computes
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False)
    if progress:
        loader = tqdm(loader, desc="evaluate", unit="batch", dynamic_ncols=True, mininterval=0.5)
    poses, scenes, true_poses, true_scenes, rows, position_ids, orientation_ids = [], [], [], [], [], [], []
    seconds = 0.0
    for batch in loader:
        images = batch["image"].to(device)
        oracle = {}
        if protocol == "authors":
            oracle = {
                "centroid_scene": batch["scene"],
                "position_cluster": batch["position_cluster"],
                "orientation_cluster": batch["orientation_cluster"],
            }
        synchronize(device)  # CUDA runs asynchronously: time the forward pass, not the queue before it
        start = time.perf_counter()
        with torch.inference_mode():
            outputs = model(images, **oracle)
        synchronize(device)
        seconds += time.perf_counter() - start
        poses.append(unit_quaternion_pose(outputs["pose"]).cpu())
        scenes.append(outputs["scene"].cpu())
        position_ids.append(outputs.get("position_cluster", torch.full_like(batch["scene"], -1)).cpu())
        orientation_ids.append(outputs.get("orientation_cluster", torch.full_like(batch["scene"], -1)).cpu())
        true_poses.append(batch["pose"])
        true_scenes.append(batch["scene"])
        rows.append(batch["index"])
    count = sum(len(p) for p in poses)
    return {
        "pose": torch.cat(poses).numpy(),
        "scene": torch.cat(scenes).numpy(),
        "true_pose": torch.cat(true_poses).numpy(),
        "true_scene": torch.cat(true_scenes).numpy(),
        "position_cluster": torch.cat(position_ids).numpy(),
        "orientation_cluster": torch.cat(orientation_ids).numpy(),
        "row": torch.cat(rows).numpy(),
        "ms_per_image": 1000.0 * seconds / max(count, 1),
        "batch_size": batch_size,
        "protocol": protocol,
        "device": str(device),
    }


def model_centroids(model, scene_names) -> Centroids:
    """The centroids stored in a c2f model's buffers, with the recipe that made them."""
    return Centroids(
        scene_names,
        model.position_centroids.detach().cpu().numpy(),
        model.orientation_centroids.detach().cpu().numpy(),
        getattr(model, "clustering", "ours"),
    )


def oracle_targets(table: Labels, model, scene_names):
    """What the authors' protocol hands ``model`` for each row: the true pose's cluster in the
    true scene, by the rule of the model's centroids (:func:`c2f.clustering.assign_clusters`:
    their ``kmeans.predict`` for their weights, ours for our training)."""
    return cluster_targets(table, model_centroids(model, scene_names))


def evaluate_model(
    model,
    data_root,
    labels,
    scene_names,
    resize: int = 256,
    crop: int = 224,
    batch_size: int = 32,
    progress: bool = True,
    split: str | None = None,
    protocol: str = "ours",
    centroids_of=None,
) -> dict:
    """Metrics of ``model`` (as :func:`predict_dataset`) on the rows of a labels file (or table),
    under ``protocol``; ``centroids_of``: the model whose centroids give the oracle (default
    ``model``; a Predictor's is ``predictor.model``)."""
    check_protocol(protocol)
    table = labels if isinstance(labels, Labels) else read_labels(labels)
    if split is not None:
        table = table.select(split=split)
    targets = oracle_targets(table, centroids_of or model, scene_names) if protocol == "authors" else None
    dataset = PoseDataset(
        table, data_root, train=False, scene_names=scene_names, targets=targets, resize=resize, crop=crop
    )
    predictions = predict_dataset(model, dataset, batch_size=batch_size, progress=progress, protocol=protocol)
    report = pose_metrics(
        predictions["pose"], predictions["true_pose"], predictions["scene"], predictions["true_scene"], scene_names
    )
    report["ms_per_image"] = predictions["ms_per_image"]
    report["batch_size"] = batch_size
    report["protocol"] = protocol
    report["device"] = predictions["device"]
    report["predictions"] = predictions
    report["labels"] = table
    return report


def evaluate_predictor(
    predictor,
    data_root,
    labels,
    out_path=None,
    batch_size: int = 32,
    split: str | None = None,
    progress: bool = True,
    protocol: str = "ours",
) -> dict:
    """Evaluate a :class:`c2f.predictor.Predictor`; write ``REPORT.json`` and
    ``REPORT.predictions.csv`` beside it when ``out_path`` is given.

    ``labels``: a labels file or a :class:`~c2f.data.labels.Labels` table. When the run was
    trained on some ``scenes`` only (the ``cambridge`` preset's four), rows of other scenes are
    left out, and the report counts them under ``left_out``. ``protocol``: "ours" (the image
    alone) or "authors" (true scene's centroids and true cluster, as the paper's c2f numbers
    were measured). The report records the protocol, the runtime, the precision and the device.
    """
    check_protocol(protocol)
    if protocol == "authors" and predictor.runtime not in ("eager", "torch"):
        raise C2FError(
            "the authors' protocol gives the model the true scene and clusters: "
            f"use the PyTorch model (--runtime eager or torch), not --runtime {predictor.runtime}"
        )
    table = labels if isinstance(labels, Labels) else read_labels(labels)
    if split is not None:
        table = table.select(split=split)
    table, left_out = _rows_of_trained_scenes(table, predictor.scenes)
    report = evaluate_model(
        predictor,
        data_root,
        table,
        predictor.scene_names,
        resize=predictor.transform.resize,
        crop=predictor.transform.crop,
        batch_size=batch_size,
        progress=progress,
        protocol=protocol,
        centroids_of=predictor.model,
    )
    predictions, table = report.pop("predictions"), report.pop("labels")
    report.pop("position_error_m")
    report.pop("orientation_error_deg")
    report.update(
        {
            "checkpoint": predictor.source,
            "labels": table.source,
            "scene_names": predictor.scene_names,
            "left_out": left_out,
            "dropped_outliers": [outlier.img_path for outlier in table.dropped_outliers],
            "runtime": predictor.runtime,
            "precision": predictor.precision,
        }
    )
    if out_path is not None:
        out_path = write_json(out_path, report)
        write_predictions(predictions, table, predictor.scene_names, out_path.with_suffix(".predictions.csv"))
    return report


def _rows_of_trained_scenes(table: Labels, scenes) -> tuple[Labels, dict]:
    """The rows of the scenes a run was trained on (``scenes``; empty: every scene) and, per other
    scene, how many rows were left out."""
    if not scenes:
        return table, {}
    trained = set(scenes)
    left_out = {name: table.scene.count(name) for name in table.scene_names if name not in trained}
    table = table.subset([scene in trained for scene in table.scene])
    if len(table) == 0:
        raise C2FError(
            f"{table.source}: every row is of a scene the model was not trained on "
            f"({', '.join(left_out)}; the model's scenes: {', '.join(sorted(trained))})"
        )
    return table, left_out


def write_predictions(predictions: dict, table, scene_names, path) -> Path:
    """One row per image: true and predicted scene and pose, and both errors."""
    position, orientation = pose_errors(predictions["pose"], predictions["true_pose"])
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(
            [
                "img_path",
                "scene",
                "predicted_scene",
                "t1",
                "t2",
                "t3",
                "q1",
                "q2",
                "q3",
                "q4",
                "position_error_m",
                "orientation_error_deg",
            ]
        )
        for i, row in enumerate(predictions["row"]):
            writer.writerow(
                [table.img_path[row], scene_names[predictions["true_scene"][i]], scene_names[predictions["scene"][i]]]
                + [f"{v:.6f}" for v in predictions["pose"][i]]
                + [f"{position[i]:.6f}", f"{orientation[i]:.6f}"]
            )
    return Path(path)


def format_report(report: dict) -> str:
    """The paper-style table: per-scene median errors, their average over scenes, then the rest."""
    lines = [f"{'scene':<22}{'images':>7}{'median m':>10}{'median °':>10}{'mean m':>9}{'mean °':>9}{'scene acc':>11}"]
    rows = list(report["scenes"].items()) + [("average", report["average"])]
    for name, values in rows:
        if name == "average":
            lines.append("-" * len(lines[0]))
        lines.append(
            f"{name:<22}{values['images']:>7}{values['median_position_m']:>10.3f}"
            f"{values['median_orientation_deg']:>10.2f}{values['mean_position_m']:>9.3f}"
            f"{values['mean_orientation_deg']:>9.2f}{values['scene_accuracy']:>11.3f}"
        )
    recalls = ", ".join(
        f"{f'{m * 100:g} cm' if m < 1 else f'{m:g} m'}/{d:g}°: {report['overall'][recall_name(m, d)]:.3f}"
        for m, d in RECALL_THRESHOLDS
    )
    lines.append(f"recall (all images) {recalls}")
    device = f", {report['device']}" if report.get("device") else ""  # reports written before it was recorded
    lines.append(
        f"scene accuracy {report['scene_accuracy']:.3f}; inference {report['ms_per_image']:.1f} ms/image "
        f"(batch {report['batch_size']}{device}); protocol '{report.get('protocol', 'ours')}'"
    )
    if report.get("left_out"):
        counts = ", ".join(f"{name} {count}" for name, count in report["left_out"].items())
        lines.append(f"left out (scenes the model was not trained on): {counts} row(s)")
    return "\n".join(lines)
