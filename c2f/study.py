"""The accuracy study: c2f vs MS-Transformer vs single-scene APRs vs image retrieval, and K.

``python -m c2f bench accuracy`` trains and evaluates, on one synthetic multi-scene data set
(the ``bench`` preset: rooms of 7-Scenes scale and outdoor scenes of Cambridge scale, whole
sequences held out), with the same seeds and the same training budget:

- image retrieval, the pose of the nearest training image and the k = 3 interpolation
  (:class:`c2f.baselines.ImageRetrieval`; no training);
- a PoseNet-style APR per scene (:class:`c2f.baselines.PoseNetAPR`), each trained on its scene
  for the same epochs, so all of them together see as many images as one multi-scene model;
  evaluated on its own scene's test images (it is *told* the scene: scene accuracy 1 by
  construction, an advantage the multi-scene models do not have);
- MS-Transformer (Kx = Kq = 0) and c2f-MS-Transformer with Kx = Kq = K for K in 1, 2, 4, 8,
  all with the study preset's recipe (``c2f/presets/bench.json``) through ``c2f.train``.

The result is the paper-style table (per-scene median position / orientation error, their
average over scenes) and recall at the evaluation's thresholds, per method; with several seeds,
the mean and the spread (sample standard deviation) over seeds. The data set is rendered once
(data seed 0); the seeds change initialisation, sample order and augmentation. Transformer runs
are cached (``c2f.train.ensure_trained``) so a repeated study only re-evaluates them.

``quick=True`` runs every method on the ``tiny`` scenes (whatever ``preset`` says) with a few
training steps: every row and column of the real study in seconds, for tests and smoke runs,
not for conclusions. The scene accuracy in the table is the mean over scenes of each scene's
share of correctly classified test images.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from c2f.baselines import ImageRetrieval, PoseNetAPR, train_apr
from c2f.bench import machine_info
from c2f.config import apply_overrides, load_preset
from c2f.data.dataset import PoseDataset
from c2f.data.labels import read_labels
from c2f.data.synthetic import ensure_rendered
from c2f.errors import C2FError
from c2f.evaluate import RECALL_THRESHOLDS, evaluate_model, pose_metrics, predict_dataset, recall_name
from c2f.files import write_json
from c2f.predictor import Predictor
from c2f.train import ensure_trained, read_metrics

#: The committed results of the full study, which notebook 07 reads: seed 0, and seeds 0 and 1
#: (``--repeats 2``; the same seed-0 runs, from the cache, plus a second seed).
COMMITTED_RESULTS = Path(__file__).resolve().parents[1] / "data" / "results" / "accuracy_bench.json"
COMMITTED_TWO_SEEDS = COMMITTED_RESULTS.with_name("accuracy_bench_2seeds.json")
CLUSTER_COUNTS = (1, 2, 4, 8)
RETRIEVAL_K = 3
METHODS = (
    "retrieval_nearest",
    "retrieval_interpolated",
    "posenet",
    "ms_transformer",
    *(f"c2f_k{k}" for k in CLUSTER_COUNTS),
)
METHOD_LABELS = {
    "retrieval_nearest": "retrieval, nearest image",
    "retrieval_interpolated": f"retrieval, {RETRIEVAL_K}-NN interpolated",
    "posenet": "PoseNet-style APR per scene*",
    "ms_transformer": "MS-Transformer (K=0)",
    **{f"c2f_k{k}": f"c2f-MS-Transformer K={k}" for k in CLUSTER_COUNTS},
}
STATISTICS = (
    "median_position_m",
    "median_orientation_deg",
    "mean_position_m",
    "mean_orientation_deg",
    "scene_accuracy",
    *(recall_name(m, d) for m, d in RECALL_THRESHOLDS),
)
# The quick study: the tiny scenes, 64 px, a handful of steps; every method, every K.
QUICK_OVERRIDES = (
    "resize=64",
    "crop=64",
    "batch_size=8",
    "epochs=1",
    "max_steps=6",
    "lr_step=1",
    "progress=false",
    "log_every=50",
    "model.d_model=32",
    "model.feedforward=32",
    "model.head_hidden=32",
)


def study_overrides(quick: bool, clusters: int) -> list[str]:
    """The ``--set`` overrides of one Transformer run of the study (all but the seed)."""
    return (list(QUICK_OVERRIDES) if quick else []) + [
        f"model.position_clusters={clusters}",
        f"model.orientation_clusters={clusters}",
    ]


def study_config(preset: str, seed: int, quick: bool, clusters: int):
    """The training config of one Transformer run of the study."""

    return apply_overrides(load_preset(preset), [f"seed={seed}", *study_overrides(quick, clusters)])


def _metrics(pose, true_pose, scene, true_scene, scene_names) -> dict:
    report = pose_metrics(pose, true_pose, scene, true_scene, scene_names)
    report.pop("position_error_m")
    report.pop("orientation_error_deg")
    return report


def _datasets(data, config, scene_names):

    train_labels, test_labels = read_labels(data / "train.csv"), read_labels(data / "test.csv")
    size = {"resize": config.resize, "crop": config.crop}
    return (
        train_labels,
        test_labels,
        PoseDataset(train_labels, data, train=False, scene_names=scene_names, **size),
        PoseDataset(test_labels, data, train=False, scene_names=scene_names, **size),
    )


def run_retrieval(data, config, scene_names) -> dict:
    """Both retrieval variants' reports (no training)."""

    _, _, train_set, test_set = _datasets(data, config, scene_names)
    retrieval = ImageRetrieval(k=RETRIEVAL_K).fit(train_set)
    predicted = retrieval.predict(test_set)
    true_pose, true_scene = test_set.poses, test_set.scene_ids
    return {
        "retrieval_nearest": _metrics(predicted["nearest"], true_pose, predicted["scene"], true_scene, scene_names),
        "retrieval_interpolated": _metrics(
            predicted["interpolated"], true_pose, predicted["scene"], true_scene, scene_names
        ),
    }


def run_posenet(data, config, scene_names, seed: int, log=None) -> dict:
    """One PoseNet-style APR per scene, each trained for ``config.epochs`` epochs of its scene."""

    train_labels, test_labels, _, _ = _datasets(data, config, scene_names)
    # The Transformers' budget: epochs × full batches of all scenes, capped by max_steps; every
    # scene's APR gets the same share of it (epochs × its own full batches, scaled alike).
    multi_scene_steps = config.epochs * (len(train_labels) // config.batch_size)
    scale = min(1.0, config.max_steps / multi_scene_steps) if config.max_steps else 1.0
    poses, true_poses, scenes = [], [], []
    for index, name in enumerate(scene_names):
        scene_train = train_labels.select(scenes=[name])
        scene_test = test_labels.select(scenes=[name])
        train_set = PoseDataset(
            scene_train,
            data,
            train=True,
            scene_names=[name],
            resize=config.resize,
            crop=config.crop,
            color_jitter=tuple(config.color_jitter),
        )
        test_set = PoseDataset(
            scene_test, data, train=False, scene_names=[name], resize=config.resize, crop=config.crop
        )
        steps_per_epoch = len(train_set) // config.batch_size
        steps = max(1, round(config.epochs * steps_per_epoch * scale))
        torch.manual_seed(seed)
        model = PoseNetAPR(
            config.model.backbone, pretrained=config.model.pretrained_backbone, hidden=config.model.head_hidden
        )
        train_apr(model, train_set, config, steps, seed=seed, lr_step=config.lr_step * steps_per_epoch)
        if log:
            log(f"  PoseNet {name}: {steps} steps")
        poses.append(predict_dataset(model, test_set)["pose"])
        true_poses.append(test_set.poses)
        scenes.append(np.full(len(test_set), index))
    scene = np.concatenate(scenes)
    return {"posenet": _metrics(np.concatenate(poses), np.concatenate(true_poses), scene, scene, scene_names)}


def run_transformer(preset, seed: int, quick: bool, clusters: int, scene_names) -> tuple[dict, bool]:
    """Train (or reuse from the cache) and evaluate one MS-Transformer / c2f run; (report, cached)."""

    config = study_config(preset, seed, quick, clusters)
    messages = []
    checkpoint_path = ensure_trained(
        preset, seed=seed, overrides=study_overrides(quick, clusters), data_seed=0, log=messages.append
    )
    cached = not any(message.startswith(("training", "resuming")) for message in messages)
    data = ensure_rendered(config.synthetic, seed=0)
    predictor = Predictor.from_checkpoint(checkpoint_path)
    if predictor.scene_names != list(scene_names):
        raise RuntimeError(f"{checkpoint_path}: scenes {predictor.scene_names} differ from the study's {scene_names}")
    report = evaluate_model(
        predictor.model, data, data / "test.csv", scene_names, resize=config.resize, crop=config.crop, progress=False
    )
    for name in ("predictions", "labels", "position_error_m", "orientation_error_deg"):
        report.pop(name)
    report["steps"] = int(predictor.checkpoint["resume"]["step"])
    report["train_s"] = training_seconds(checkpoint_path.parent, config.batch_size)
    return report, cached


def training_seconds(run_dir, batch_size: int) -> float:
    """Training time of a run, from its metrics log (each logged window's images / images per s):
    what a cached run took when it trained, data loading included, checkpoints not."""

    seconds, previous_step = 0.0, 0
    for record in read_metrics(run_dir):
        seconds += (record["step"] - previous_step) * batch_size / max(record["images_per_s"], 1e-9)
        previous_step = record["step"]
    return seconds


def scene_extents(labels) -> dict:
    """Per scene: the diagonal (m) of the box around its cameras' positions in ``labels``."""
    extents = {}
    for index, name in enumerate(labels.scene_names):
        positions = labels.position[labels.scene_ids() == index]
        extents[name] = float(np.linalg.norm(positions.max(axis=0) - positions.min(axis=0)))
    return extents


def _transformer_job(method, preset, seed, quick, clusters, scene_names):
    def job():
        report, cached = run_transformer(preset, seed, quick, clusters, scene_names)
        return {method: report}, cached

    return job


def accuracy_study(preset: str = "bench", seeds=(0,), quick: bool = False, methods=METHODS, log=print) -> dict:
    """Every method of ``methods`` for every seed; see the module docstring. JSON-serialisable."""

    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; known: {list(METHODS)}")
    preset = "tiny" if quick else preset
    start = time.perf_counter()
    config = study_config(preset, 0, quick, 0)
    data = ensure_rendered(config.synthetic, seed=0, progress=bool(log))
    train_labels = read_labels(data / "train.csv")
    scene_names = train_labels.scene_names
    runs = {method: [] for method in methods}
    retrieval = {}
    for seed in seeds:
        seed_config = study_config(preset, seed, quick, 0)
        jobs = []
        if {"retrieval_nearest", "retrieval_interpolated"} & set(methods):
            # No training and no randomness: computed once, the same rows for every seed.
            def retrieval_job(seed_config=seed_config):
                cached = bool(retrieval)
                if not cached:
                    retrieval.update(run_retrieval(data, seed_config, scene_names))
                return retrieval, cached

            jobs.append((("retrieval_nearest", "retrieval_interpolated"), retrieval_job))
        if "posenet" in methods:
            posenet_job = lambda cfg=seed_config, s=seed: (run_posenet(data, cfg, scene_names, s, log), False)  # noqa: E731
            jobs.append((("posenet",), posenet_job))
        for method in methods:
            if method == "ms_transformer" or method.startswith("c2f_k"):
                clusters = 0 if method == "ms_transformer" else int(method[len("c2f_k") :])
                jobs.append(((method,), _transformer_job(method, preset, seed, quick, clusters, scene_names)))
        for names, job in jobs:
            names = [name for name in names if name in methods]
            began = time.perf_counter()
            reports, cached = job()
            wall = time.perf_counter() - began
            for name in names:
                row = {
                    "seed": int(seed),
                    "wall_s": wall,
                    "cached": bool(cached),
                    **json.loads(json.dumps(reports[name])),
                }
                if "train_s" not in row:  # retrieval and PoseNet: what computing them took (once)
                    row["train_s"] = runs[name][0]["train_s"] if cached else wall
                runs[name].append(row)
            if log:
                average = reports[names[0]]["average"]
                log(
                    f"seed {seed} {', '.join(METHOD_LABELS[n] for n in names)}: {wall:.0f} s"
                    f"{' (cached run)' if cached else ''}; average {average['median_position_m']:.3f} m / "
                    f"{average['median_orientation_deg']:.2f}°"
                )
    return {
        "preset": preset,
        "quick": bool(quick),
        "seeds": [int(s) for s in seeds],
        "scene_names": scene_names,
        "scene_extent_m": scene_extents(train_labels),
        "methods": list(methods),
        "labels": {m: METHOD_LABELS[m] for m in methods},
        "runs": runs,
        "summary": {m: summarise(runs[m], scene_names) for m in methods},
        "wall_s": time.perf_counter() - start,
        "machine": machine_info({}),
    }


def _spread(values) -> dict:
    values = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(values.mean()),
        "std": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
        "min": float(values.min()),
        "max": float(values.max()),
    }


def summarise(method_runs: list[dict], scene_names) -> dict:
    """Mean / std / min / max over seeds of every statistic, per scene, averaged and overall."""
    summary = {"scenes": {}, "seeds": len(method_runs)}
    for name in scene_names:
        summary["scenes"][name] = {
            key: _spread([run["scenes"][name][key] for run in method_runs]) for key in STATISTICS
        }
    for part in ("average", "overall"):
        summary[part] = {key: _spread([run[part][key] for run in method_runs]) for key in STATISTICS}
    summary["wall_s"] = _spread([run["wall_s"] for run in method_runs])
    summary["train_s"] = _spread([run["train_s"] for run in method_runs])
    return summary


def _cell(statistics: dict, spread: bool) -> str:
    position, orientation = statistics["median_position_m"], statistics["median_orientation_deg"]
    if spread:
        return f"{position['std']:.2f}/{orientation['std']:.1f}"
    return f"{position['mean']:.2f}/{orientation['mean']:.1f}"


def format_accuracy(study: dict) -> str:
    """The paper-style table (median m / ° per scene, average over scenes), the spread over
    seeds when there are several, and recall over all test images."""
    scenes, summary = study["scene_names"], study["summary"]
    width = max(len(label) for label in study["labels"].values()) + 2
    column = max(13, max(len(name) for name in scenes) + 2)
    header = (
        f"{'method':<{width}}"
        + "".join(f"{name:>{column}}" for name in scenes)
        + f"{'average':>{column}}"
        + f"{'scene acc':>10}{'train s':>9}"
    )
    seeds = len(study["seeds"])
    lines = [
        f"median position m / orientation ° on held-out sequences ({study['preset']} scenes, "
        f"{'mean over ' + str(seeds) + ' seeds' if seeds > 1 else 'seed ' + str(study['seeds'][0])}"
        f"{', quick run: not for conclusions' if study['quick'] else ''})",
        header,
    ]
    tables = [False, True] if seeds > 1 else [False]
    for spread in tables:
        if spread:
            lines += ["", "spread over seeds (sample standard deviation, m / °)", header]
        for method in study["methods"]:
            values = summary[method]
            line = f"{study['labels'][method]:<{width}}" + "".join(
                f"{_cell(values['scenes'][name], spread):>{column}}" for name in scenes
            )
            line += f"{_cell(values['average'], spread):>{column}}"
            accuracy = values["average"]["scene_accuracy"]["std" if spread else "mean"]
            line += f"{accuracy:>10.3f}{values['train_s']['mean']:>9.0f}"
            lines.append(line)
    lines += ["", "recall over all test images (share within both thresholds)"]
    names = [recall_name(m, d) for m, d in RECALL_THRESHOLDS]
    titles = [f"{f'{m * 100:g}cm' if m < 1 else f'{m:g}m'}/{d:g}°" for m, d in RECALL_THRESHOLDS]
    lines.append(f"{'method':<{width}}" + "".join(f"{title:>11}" for title in titles))
    for method in study["methods"]:
        overall = summary[method]["overall"]
        lines.append(f"{study['labels'][method]:<{width}}" + "".join(f"{overall[n]['mean']:>11.3f}" for n in names))
    lines.append(
        "* told the scene of each test image (one model per scene), so its scene accuracy is 1 by construction"
    )
    lines.append(
        "train s: training time on this machine (Transformers: from each run's log, also when the run "
        "came from the cache; PoseNet: training and evaluation of all scenes; retrieval: describing and "
        "searching)"
    )
    cached = sum(
        run["cached"]
        for method in study["methods"]
        for run in study["runs"][method]
        if method == "ms_transformer" or method.startswith("c2f_")
    )
    lines.append(
        f"study wall time {study['wall_s'] / 60:.1f} min on {study['machine']['threads']} thread(s)"
        + (
            f"; {cached} Transformer run(s) came from the cache (their training time is under "
            "'train s', not in the wall time)"
            if cached
            else ""
        )
    )
    return "\n".join(lines)


def run_accuracy(out=None, quick: bool = False, repeats: int = 1, preset: str = "bench", log=print) -> dict:
    """``bench accuracy``: the study for seeds 0 … repeats-1, printed and saved as JSON to ``out``."""
    if repeats < 1:
        raise C2FError(f"--repeats must be at least 1, got {repeats}")
    study = accuracy_study(preset, seeds=tuple(range(repeats)), quick=quick, log=log)
    if out is not None:
        path = Path(out)
        write_json(path, study)
    return study
