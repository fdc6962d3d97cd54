"""The accuracy study: the paper's main experiment, its cluster ablation and two baselines.

``python -m c2f bench accuracy`` trains and evaluates, on one synthetic multi-scene data set
(the ``bench`` preset: rooms of 7-Scenes scale and outdoor scenes of Cambridge scale, whole
sequences held out), with the same seeds and the same recipe (``c2f/presets/bench.json``):

- image retrieval, the pose of the nearest training image and the k = 3 interpolation
  (:class:`c2f.study.baselines.ImageRetrieval`; no training);
- a PoseNet-style APR per scene (:class:`c2f.study.baselines.PoseNetAPR`), each trained on its scene
  for the same epochs, so all of them together see as many images as one multi-scene model;
  it is *told* the scene (scene accuracy 1 by construction);
- MS-Transformer (Kx = Kq = 0), and c2f-MS-Transformer trained from scratch ("w/o init", the
  paper's Table II / III row) at Table X's settings Kx/Kq = 1/2, 2/2, 4/4, 8/8;
- **the paper's main experiment, as the authors' commands ran it**: c2f (Kx = Kq = ``MAIN_CLUSTERS``)
  initialised from the study's own trained MS-Transformer (same seed, same data; every tensor
  that fits, the cluster classifiers fresh, as their ``strict=False`` load leaves them) and
  trained with the from-scratch rows' whole schedule (``FINE_TUNE``: the preset's epochs and
  learning-rate steps) and the same trainable parameters; and, so that it is not compared at a
  hidden larger budget, the same MS-Transformer trained the same schedule again without
  clusters (``ms_transformer_longer``): the two start from the same weights, train equally
  long and differ only in the clusters;
- an extra, labelled row: the same initialised c2f fine-tuned for half the schedule
  (``SHORT_FINE_TUNE``, the study's main row before), which shows the orientation-cluster
  collapse that the authors' protocol hides.

Every c2f row is evaluated under both protocols (:data:`c2f.evaluate.PROTOCOLS`): ``ours``
(image only) and ``authors`` (the authors' test code: the true scene's centroids and the true
pose's cluster), which is how the paper's c2f rows were measured. Each run keeps its per-image
errors, so that :mod:`c2f.study.claims` can pair methods image by image.

Seeds: the rows that the paper's main claims compare (``ALL_SEEDS``) run on every seed; the
ablation rows 1/2, 2/2, 8/8, the short fine-tune, the per-scene APRs and retrieval run on the
first seed only. Each
row records its training cost, its own and with the run it started from. Transformer runs are
cached (``c2f.study.cache.ensure_trained``); finished rows can be kept in a folder (``rows_dir``).

``quick=True``: every row on the ``tiny`` scenes, a few steps: for tests, not conclusions.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import torch

from c2f.config import apply_overrides, load_preset
from c2f.data.dataset import PoseDataset
from c2f.data.labels import read_labels
from c2f.data.synthetic import RENDERER_VERSION, ensure_rendered
from c2f.errors import C2FError
from c2f.evaluate import RECALL_THRESHOLDS, evaluate_model, pose_metrics, predict_dataset, recall_name
from c2f.files import write_json
from c2f.predictor import Predictor
from c2f.study.baselines import ImageRetrieval, PoseNetAPR, train_apr
from c2f.study.bench import machine_info
from c2f.study.cache import cached_run, ensure_trained
from c2f.study.claims import claims_table, scaling_check
from c2f.study.code_version import code_record
from c2f.train import read_metrics

#: The committed full study (seeds 0, 1, 2), which notebook 07 and the README read.
COMMITTED_RESULTS = Path(__file__).resolve().parents[2] / "data" / "results" / "accuracy_bench.json"
#: Table X's settings (Kx, Kq) and the study's row of each (4/4 is the main setting).
CLUSTER_SETTINGS = {"c2f_k1q2": (1, 2), "c2f_k2": (2, 2), "c2f_k4": (4, 4), "c2f_k8": (8, 8)}
MAIN_CLUSTERS = 4  # the bench preset's K, the paper's choice for Cambridge (Table X's bold row)
RETRIEVAL_K = 3
#: The rows that start from the study's trained MS-Transformer of the same seed.
STARTS_FROM_MS_TRANSFORMER = ("ms_transformer_longer", "c2f_init", "c2f_init_short")
METHODS = (
    "retrieval_nearest",
    "retrieval_interpolated",
    "posenet",
    "ms_transformer",
    "ms_transformer_longer",
    *CLUSTER_SETTINGS,
    "c2f_init",
    "c2f_init_short",
)
#: The rows every seed runs: the ones the paper's main claims compare.
ALL_SEEDS = ("ms_transformer", "ms_transformer_longer", f"c2f_k{MAIN_CLUSTERS}", "c2f_init")
METHOD_LABELS = {
    "retrieval_nearest": "retrieval, nearest image",
    "retrieval_interpolated": f"retrieval, {RETRIEVAL_K}-NN interpolated",
    "posenet": "PoseNet-style APR per scene*",
    "ms_transformer": "MS-Transformer (K=0)",
    "ms_transformer_longer": "MS-Transformer, trained again (init's budget)",
    **{
        method: f"c2f K={kx} w/o init" if kx == kq else f"c2f Kx={kx} Kq={kq} w/o init"
        for method, (kx, kq) in CLUSTER_SETTINGS.items()
    },
    "c2f_init": f"c2f K={MAIN_CLUSTERS} init from MS-T",
    "c2f_init_short": f"c2f K={MAIN_CLUSTERS} init, half schedule",
}
#: The extra training of the rows that start from the trained MS-Transformer, full study: the
#: from-scratch rows' own schedule (the preset's epochs and learning-rate steps), as the authors'
#: commands fine-tune with their main configs (``../shared/reference/README.md``); quick study:
#: the quick rows' own steps. The short variant: half the epochs, the step at the same share.
FINE_TUNE = ()
QUICK_FINE_TUNE = ()
SHORT_FINE_TUNE = ("epochs=5", "lr_step=4")
QUICK_SHORT_FINE_TUNE = ("max_steps=3",)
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


def method_clusters(method: str) -> tuple[int, int]:
    """(Kx, Kq) of a Transformer row ((0, 0): MS-Transformer)."""
    if method.startswith("ms_transformer"):
        return (0, 0)
    if method.startswith("c2f_init"):
        return (MAIN_CLUSTERS, MAIN_CLUSTERS)
    return CLUSTER_SETTINGS[method]


def fine_tune(method: str, quick: bool) -> tuple[str, ...]:
    """The schedule overrides of a row that starts from the MS-Transformer."""
    if method == "c2f_init_short":
        return QUICK_SHORT_FINE_TUNE if quick else SHORT_FINE_TUNE
    return QUICK_FINE_TUNE if quick else FINE_TUNE


def study_overrides(quick: bool, clusters, init_from=None, method: str | None = None) -> list[str]:
    """The ``--set`` overrides of one Transformer run of the study (all but the seed); ``clusters``:
    (Kx, Kq), or one K for both; with ``init_from``, the extra training of ``method`` (a row of
    ``STARTS_FROM_MS_TRANSFORMER``; None: the full schedule) from that checkpoint."""
    kx, kq = (clusters, clusters) if isinstance(clusters, int) else clusters
    overrides = (list(QUICK_OVERRIDES) if quick else []) + [
        f"model.position_clusters={kx}",
        f"model.orientation_clusters={kq}",
    ]
    if init_from is not None:
        overrides += [*fine_tune(method or "c2f_init", quick), f"init_from={init_from}"]
    return overrides


def study_config(preset: str, seed: int, quick: bool, clusters, init_from=None, method: str | None = None):
    """The training config of one Transformer run of the study."""

    overrides = study_overrides(quick, clusters, init_from, method)
    return apply_overrides(load_preset(preset), [f"seed={seed}", *overrides])


def _metrics(pose, true_pose, scene, true_scene, scene_names) -> dict:
    report = pose_metrics(pose, true_pose, scene, true_scene, scene_names)
    return {key: value for key, value in report.items() if key not in ("position_error_m", "orientation_error_deg")}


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
    poses, true_poses = [], []
    for name in scene_names:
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
    # back into the test file's order (each scene's rows keep theirs), so per-image errors pair
    # with the Transformers' image by image
    scene = test_labels.scene_ids(scene_names)
    rows = np.concatenate([np.nonzero(scene == index)[0] for index in range(len(scene_names))])
    pose, true_pose = np.empty((len(rows), 7)), np.empty((len(rows), 7))
    pose[rows], true_pose[rows] = np.concatenate(poses), np.concatenate(true_poses)
    report = pose_metrics(pose, true_pose, scene, scene, scene_names)
    errors = {
        "position_m": [round(float(v), 4) for v in report["position_error_m"]],
        "orientation_deg": [round(float(v), 3) for v in report["orientation_error_deg"]],
        "scene_correct": [1] * len(rows),  # told the scene
    }
    return {"posenet": {**_metrics(pose, true_pose, scene, scene, scene_names), "errors": errors}}


class NotTrained(Exception):
    """A run that the study may not train (``train=False``) is not finished in the cache."""


def run_transformer(
    preset, seed: int, quick: bool, method: str, scene_names, base=None, train: bool = True
) -> tuple[dict, bool, Path]:
    """Train (or reuse from the cache) and evaluate one Transformer row; (report, cached, checkpoint).

    ``base``: the (report, checkpoint) of the MS-Transformer that the rows of
    ``STARTS_FROM_MS_TRANSFORMER`` start from. c2f rows are evaluated under both protocols (``report["authors"]``).
    ``train=False``: raise :class:`NotTrained` instead of training a run the cache lacks.
    """
    clusters = method_clusters(method)
    init_from = None if base is None else base[1]
    config = study_config(preset, seed, quick, clusters, init_from, method)
    overrides = study_overrides(quick, clusters, init_from, method)
    if not train and not cached_run(preset, seed, overrides, data_seed=0)[3]:
        raise NotTrained(f"{METHOD_LABELS[method]}, seed {seed}")
    messages = []
    checkpoint_path = ensure_trained(
        preset,
        seed=seed,
        overrides=overrides,
        data_seed=0,
        log=messages.append,
    )
    cached = not any(message.startswith(("training", "resuming")) for message in messages)
    data = ensure_rendered(config.synthetic, seed=0)
    predictor = Predictor.from_checkpoint(checkpoint_path)
    if predictor.scene_names != list(scene_names):
        raise RuntimeError(f"{checkpoint_path}: scenes {predictor.scene_names} differ from the study's {scene_names}")
    reports = {}
    for protocol in ("ours", "authors") if any(clusters) else ("ours",):
        full = evaluate_model(
            predictor.model,
            data,
            data / "test.csv",
            scene_names,
            resize=config.resize,
            crop=config.crop,
            progress=False,
            protocol=protocol,
        )
        if not np.array_equal(full["predictions"]["true_scene"], full["labels"].scene_ids(scene_names)):
            raise RuntimeError(
                "the evaluation's images are not in the test file's order: per-image errors would not pair"
            )
        reports[protocol] = {
            **{key: full[key] for key in ("scenes", "average", "overall")},
            "errors": per_image_errors(full),
        }
    report = {**reports["ours"], "evaluated_under": list(reports)}
    if "authors" in reports:
        report["authors"] = reports["authors"]
    report["steps"] = int(predictor.checkpoint["resume"]["step"])
    report["train_s"] = training_seconds(checkpoint_path.parent, config.batch_size)
    report["initialised_from"] = None if base is None else "ms_transformer"
    report["total_steps"] = report["steps"] + (0 if base is None else base[0]["total_steps"])
    report["total_train_s"] = report["train_s"] + (0.0 if base is None else base[0]["total_train_s"])
    return report, cached, checkpoint_path


def per_image_errors(report: dict) -> dict:
    """The per-image errors of an evaluation report (test-file order), rounded for the JSON:
    0.1 mm, 0.001°, and whether the scene was classified correctly."""
    predictions = report["predictions"]
    return {
        "position_m": [round(float(v), 4) for v in report["position_error_m"]],
        "orientation_deg": [round(float(v), 3) for v in report["orientation_error_deg"]],
        "scene_correct": [int(v) for v in predictions["scene"] == predictions["true_scene"]],
    }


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


def _study_jobs(methods, preset, seed, first_seed, quick, data, scene_names, retrieval, log, train=True):
    """(row names, job) of one seed, in order: retrieval, PoseNet, MS-Transformer, the rows that
    start from it, the ablation; a job returns (reports by row, cached)."""
    config = study_config(preset, seed, quick, (0, 0))
    wanted = [m for m in methods if seed == first_seed or m in ALL_SEEDS]
    jobs = []
    if {"retrieval_nearest", "retrieval_interpolated"} & set(wanted):
        # No training and no randomness: computed once.
        def retrieval_job():
            cached = bool(retrieval)
            if not cached:
                retrieval.update(run_retrieval(data, config, scene_names))
            return retrieval, cached

        jobs.append((("retrieval_nearest", "retrieval_interpolated"), retrieval_job))
    if "posenet" in wanted:
        jobs.append((("posenet",), lambda: (run_posenet(data, config, scene_names, seed, log), False)))
    base = {}  # the MS-Transformer's (report, checkpoint), which the init rows start from

    def transformer_job(method):
        def job():
            starts_from_base = method in STARTS_FROM_MS_TRANSFORMER
            if method == "ms_transformer" or (starts_from_base and not base):
                try:
                    report, cached, checkpoint = run_transformer(
                        preset, seed, quick, "ms_transformer", scene_names, train=train
                    )
                except NotTrained as reason:
                    if method == "ms_transformer":
                        raise
                    raise NotTrained(f"{METHOD_LABELS[method]}, seed {seed} (it starts from {reason})") from None
                base["ms_transformer"] = (report, checkpoint)
                if method == "ms_transformer":
                    return {method: report}, cached
            start = base["ms_transformer"] if starts_from_base else None
            report, cached, _ = run_transformer(preset, seed, quick, method, scene_names, base=start, train=train)
            return {method: report}, cached

        return job

    transformers = [m for m in METHODS if m in wanted and m.startswith(("ms_transformer", "c2f_"))]
    jobs += [((method,), transformer_job(method)) for method in transformers]
    return jobs


def _run_jobs(jobs, methods, runs: dict, seed: int, saved_as, log) -> list[str]:
    """Run one seed's jobs into ``runs`` (rows saved before are read back, new ones saved, where
    ``saved_as(name)`` gives a rows folder); the runs that were not trained."""
    missing = []
    for names, job in jobs:
        names = [name for name in names if name in methods]
        places = [saved_as(name) for name in names]
        saved = [read_saved_row(rows_dir, name, seed, key) for name, (rows_dir, key) in zip(names, places, strict=True)]
        if places[0][0] is not None and all(row is not None for row in saved):
            for name, row in zip(names, saved, strict=True):
                runs[name].append(row)
            if log:
                log(f"seed {seed} {', '.join(METHOD_LABELS[n] for n in names)}: saved row(s) read back")
            continue
        began = time.perf_counter()
        try:
            reports, cached = job()
        except NotTrained as reason:
            missing.append(str(reason))
            if log:
                log(f"not in the cache and not trained: {reason}")
            continue
        wall = time.perf_counter() - began
        for name, (rows_dir, key) in zip(names, places, strict=True):
            row = {"seed": int(seed), "wall_s": wall, "cached": bool(cached), **json.loads(json.dumps(reports[name]))}
            if "train_s" not in row:  # retrieval and PoseNet: what computing them took (once)
                row["train_s"] = runs[name][0]["train_s"] if cached else wall
                row["total_train_s"] = row["train_s"]
            runs[name].append(row)
            if rows_dir is not None:
                save_row(rows_dir, name, seed, key, row)
        if log:
            average = reports[names[0]]["average"]
            log(
                f"seed {seed} {', '.join(METHOD_LABELS[n] for n in names)}: {wall:.0f} s"
                f"{' (cached run)' if cached else ''}; average {average['median_position_m']:.3f} m / "
                f"{average['median_orientation_deg']:.2f}°"
            )
    return missing


def accuracy_study(
    preset: str = "bench", seeds=(0,), quick: bool = False, methods=METHODS, log=print, rows_dir=None, train=True
) -> dict:
    """Every method of ``methods`` (the rows outside ``ALL_SEEDS`` on the first seed only); see
    the module docstring. JSON-serialisable, and the claims table included.

    ``rows_dir``: each finished row is saved there (a JSON file a row and seed, with a fingerprint
    of its settings), and a row saved with the same settings is read back instead of recomputed,
    so a study too long for one sitting continues where it stopped. ``train=False``: rows whose
    runs the cache lacks are left out (the result is ``partial``: no summary, no claims).
    """

    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; known: {list(METHODS)}")
    preset = "tiny" if quick else preset
    start = time.perf_counter()
    config = study_config(preset, 0, quick, (0, 0))
    data = ensure_rendered(config.synthetic, seed=0, progress=bool(log))
    train_labels = read_labels(data / "train.csv")
    test_labels = read_labels(data / "test.csv")
    scene_names = train_labels.scene_names
    runs = {method: [] for method in methods}
    retrieval, missing = {}, []
    for seed in seeds:
        jobs = _study_jobs(methods, preset, seed, seeds[0], quick, data, scene_names, retrieval, log, train)
        missing += _run_jobs(
            jobs,
            methods,
            runs,
            seed,
            lambda name, seed=seed: (rows_dir, row_fingerprint(preset, seed, quick, name)),
            log,
        )
    study = {
        "preset": preset,
        "renderer_version": RENDERER_VERSION,
        "code": code_record(),
        "quick": bool(quick),
        "seeds": [int(s) for s in seeds],
        "scene_names": scene_names,
        "scene_extent_m": scene_extents(train_labels),
        "test_scene_ids": [int(v) for v in test_labels.scene_ids(scene_names)],
        "methods": list(methods),
        "labels": {m: METHOD_LABELS[m] for m in methods},
        "fine_tune": {m: list(fine_tune(m, quick)) for m in STARTS_FROM_MS_TRANSFORMER if m in methods},
        "main_clusters": MAIN_CLUSTERS,
        "runs": runs,
        "machine": machine_info({}),
    }
    if missing:
        return {**study, "partial": True, "missing": missing, "wall_s": time.perf_counter() - start}
    study["summary"] = {m: summarise(runs[m], scene_names) for m in methods}
    study["scaling"] = scaling_check(config, quick=quick)
    study["claims"] = claims_table(study)
    study["wall_s"] = time.perf_counter() - start
    return study


def row_fingerprint(preset: str, seed: int, quick: bool, method: str) -> str:
    """A hash of the settings and renderer version a row is computed with (init rows: the
    MS-Transformer they start from named by seed, not by its cache path, which differs by machine)."""
    clusters = method_clusters(method) if method.startswith(("ms_transformer", "c2f_")) else (0, 0)
    init = f"ms_transformer-seed{seed}" if method in STARTS_FROM_MS_TRANSFORMER else None
    settings = {"method": method, "config": study_config(preset, seed, quick, clusters, init, method).settings_key()}
    settings["renderer_version"] = RENDERER_VERSION  # new data, new rows
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def read_saved_row(rows_dir, method: str, seed: int, fingerprint: str) -> dict | None:
    """The row saved in ``rows_dir`` for ``method`` and ``seed`` with these settings, else None."""
    path = None if rows_dir is None else Path(rows_dir) / f"{method}-seed{seed}.json"
    if path is None or not path.is_file():
        return None
    saved = json.loads(path.read_text())
    return saved["row"] if saved.get("fingerprint") == fingerprint else None


def save_row(rows_dir, method: str, seed: int, fingerprint: str, row: dict) -> None:
    write_json(Path(rows_dir) / f"{method}-seed{seed}.json", {"fingerprint": fingerprint, "row": row}, indent=None)


def _spread(values) -> dict:
    values = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(values.mean()),
        "std": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
        "min": float(values.min()),
        "max": float(values.max()),
    }


def summarise(method_runs: list[dict], scene_names, protocol: str = "ours") -> dict:
    """Mean / std / min / max over seeds of every statistic, per scene, averaged and overall;
    for c2f rows also under the authors' protocol (``summary["authors"]``)."""
    reports = [run if protocol == "ours" else run[protocol] for run in method_runs]
    summary = {"scenes": {}, "seeds": len(method_runs)}
    for name in scene_names:
        summary["scenes"][name] = {
            key: _spread([report["scenes"][name][key] for report in reports]) for key in STATISTICS
        }
    for part in ("average", "overall"):
        summary[part] = {key: _spread([report[part][key] for report in reports]) for key in STATISTICS}
    if protocol == "ours":
        for key in ("wall_s", "train_s", "total_train_s", "steps", "total_steps"):
            if all(key in run for run in method_runs):
                summary[key] = _spread([run[key] for run in method_runs])
        if all("authors" in run for run in method_runs):
            summary["authors"] = summarise(method_runs, scene_names, protocol="authors")
    return summary


def run_accuracy(
    out=None, quick: bool = False, repeats: int = 1, preset: str = "bench", log=print, rows_dir=None, train=True
) -> dict:
    """``bench accuracy``: the study for seeds 0 … repeats-1, printed and saved as JSON to ``out``
    (a partial study, ``train=False`` with runs missing, is not saved there: its rows are in
    ``rows_dir``)."""
    if repeats < 1:
        raise C2FError(f"--repeats must be at least 1, got {repeats}")
    study = accuracy_study(preset, seeds=tuple(range(repeats)), quick=quick, log=log, rows_dir=rows_dir, train=train)
    if out is not None and not study.get("partial"):
        write_json(Path(out), study)
    return study
