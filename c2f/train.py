"""Training: the paper's recipe, resumable checkpoints, and DistributedDataParallel under torchrun.

:func:`train` reads top-down: start (or resume) a run, then epochs of :func:`train_one_epoch`,
each followed by an optional :func:`validate`. What makes a run trustworthy:

* **Ground-truth selection.** As in the paper, training selects the true scene and the true
  clusters, so the heads learn residuals from the right centroid from the first step.
* **Checkpoints you cannot lose.** ``RUN/last.pt`` is replaced atomically (:mod:`c2f.checkpoint`)
  and holds everything needed to continue.
* **Exact resume.** Sample order and augmentation are functions of (seed, epoch, position) only
  (:mod:`c2f.data.sampling`); with the saved RNG state (dropout) a resumed run with
  ``deterministic`` on ends with the weights of an uninterrupted one.
* **Many processes.** Under ``torchrun`` ``batch_size`` stays the global batch: each process
  takes its ``batch_size / world size`` rows of every step, DDP averages the gradients, so a
  preset means the same optimiser steps on 1 or 8 GPUs. Rank 0 reads and writes the run folder
  (the checkpoint reaches the others by broadcast, so ``--out`` need not be shared between
  machines); logged losses are averaged over processes; validation is sharded; an error on one
  process stops every process (:func:`c2f.processes.raise_if_any_failed`) instead of leaving
  them waiting.
* **Fed GPUs.** Loader workers (:func:`default_workers`), pinned memory, one loader for the
  run, no host synchronisation per step for the finiteness check; ``precision`` bf16 trains
  under autocast (TF32 beside it on CUDA).

Deviations from the authors' training code: centroids are fitted on the training labels and
stored in the checkpoint (not in ``.sav`` pickles); orientation targets lie on their centroid's
hemisphere (:func:`c2f.clustering.orientation_targets`); the metrics log is JSON lines. As
theirs, the learnable s_x / s_q train with the model, frozen parts run in eval mode, and
``init_from`` keeps the head count its weights were trained with (8 for the authors' files).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from filelock import FileLock
from torch import nn
from tqdm import tqdm  # the text bar: a notebook keeps its final state (a widget bar is saved at 0 %)

from c2f.checkpoint import load_file, make_checkpoint, read_checkpoint, save_atomic, upgrade
from c2f.clustering import Centroids, cluster_targets, fit_centroids
from c2f.code_version import code_key
from c2f.config import RUNTIME_FIELDS, TrainConfig, apply_overrides, load_preset
from c2f.data.dataset import PoseDataset
from c2f.data.labels import describe_dropped, read_labels
from c2f.data.sampling import EpochSampler, SeededItems
from c2f.data.synthetic import ensure_rendered
from c2f.errors import C2FError
from c2f.evaluate import pose_metrics, predict_dataset
from c2f.files import write_json
from c2f.inference import bf16_supported
from c2f.loss import C2FLoss
from c2f.model import C2FMSTransformer, model_from_checkpoint
from c2f.official import OFFICIAL_HEADS, load_official
from c2f.optim import freeze, frozen_modules_to_eval, make_optimizer, make_scheduler
from c2f.processes import (
    all_gather_objects,
    all_reduce_mean,
    broadcast_from_rank0,
    distributed,
    finish_distributed,
    init_distributed,
    raise_if_any_failed,
    rng_state,
    seed_everything,
    seed_process,
    set_rng_state,
)

# the terms of the loss, in the order they are all-reduced and logged
LOGGED_TERMS = (
    "total",
    "pose",
    "position",
    "orientation",
    "scene_nll",
    "position_cluster_nll",
    "orientation_cluster_nll",
    "s_x",
    "s_q",
)

__all__ = ["TrainConfig", "apply_overrides", "ensure_trained", "load_preset", "read_metrics", "train"]


class TrainingModule(nn.Module):
    """Model and loss in one module, so that DDP averages the gradients of ``s_x``, ``s_q`` too.

    ``autocast``: the dtype the model runs in under autocast (None: fp32); the loss is always
    computed in fp32 on the model's outputs cast back.
    """

    def __init__(self, model: nn.Module, criterion: nn.Module, autocast: torch.dtype | None = None):
        super().__init__()
        self.model, self.criterion, self.autocast = model, criterion, autocast

    def forward(self, batch: dict) -> tuple[dict, dict]:
        clusters = {key: batch[key] for key in ("position_cluster", "orientation_cluster") if key in batch}
        images = batch["image"]
        region = torch.autocast(images.device.type, self.autocast) if self.autocast else contextlib.nullcontext()
        with region:
            outputs = self.model(images, scene=batch["scene"], **clusters)
        outputs = {k: v.float() if torch.is_tensor(v) and v.is_floating_point() else v for k, v in outputs.items()}
        terms = self.criterion(
            outputs,
            batch["pose"],
            batch["scene"],
            clusters.get("position_cluster"),
            clusters.get("orientation_cluster"),
        )
        return outputs, terms


@dataclass
class Run:
    """What a training run holds from one step to the next."""

    config: TrainConfig
    module: TrainingModule  # model + loss
    trained: nn.Module  # the module, wrapped in DDP under torchrun
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.StepLR
    dataset: PoseDataset
    sampler: EpochSampler
    loader: torch.utils.data.DataLoader  # one for the run: its workers persist across epochs
    scene_names: list
    out_dir: Path
    rank: int
    world_size: int
    device: torch.device
    epoch: int = 0
    step: int = 0
    checked_step: int = 0  # the last step whose losses were read on the host (and found finite)
    nonfinite: torch.Tensor | None = None  # steps with a non-finite loss since then, on the device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @functools.cached_property
    def steps_per_epoch(self) -> int:
        return self.sampler.steps_per_epoch()  # draws a whole epoch's order: once per run

    @property
    def total_steps(self) -> int:
        total = self.steps_per_epoch * self.config.epochs
        return min(total, self.config.max_steps) if self.config.max_steps else total


def train(
    config: TrainConfig,
    data_root,
    labels_path,
    out_dir,
    val_labels_path=None,
    resume: bool = False,
    log=print,
    on_step=None,
) -> Path:
    """Train per ``config`` on the 'train' rows of ``labels_path``; returns ``out_dir / 'last.pt'``.

    ``on_step(step, terms)`` is called after every optimizer step (after the checkpoint of that
    step, if any), e.g. for live plots in a notebook. Under torchrun every process calls this.
    """
    try:
        run = start_run(config, data_root, labels_path, out_dir, resume, log)
        progress = None
        if run.is_main and run.config.progress:
            # at most two redraws a second: in a notebook every redraw is a widget message, and a
            # flood of them can overflow the kernel's output queue (nbval then loses the cell's end)
            progress = tqdm(
                total=run.total_steps, initial=run.step, desc="train", unit="step", dynamic_ncols=True, mininterval=0.5
            )
        while run.step < run.total_steps and run.epoch < run.config.epochs:
            train_one_epoch(run, progress, on_step)
            if run.step % run.steps_per_epoch:
                break  # max_steps ended the run inside an epoch
            run.epoch += 1
            if val_labels_path and run.config.validate_every and run.epoch % run.config.validate_every == 0:
                validate(run, data_root, val_labels_path)
        if progress is not None:
            progress.close()
    except BaseException:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()  # no barrier: the other processes may be gone
        raise
    finish_distributed()
    return Path(out_dir) / "last.pt"


def train_one_epoch(run: Run, progress=None, on_step=None) -> None:
    """The optimizer steps of one epoch (from where a resumed run left it), with the metrics log,
    the end-of-epoch schedule step and the checkpoints."""
    config = run.config
    run.sampler.set_epoch(run.epoch, start_step=run.step - run.epoch * run.steps_per_epoch)
    run.module.train()
    frozen_modules_to_eval(run.module)
    batches = iter(run.loader)
    window_start, window_steps = time.perf_counter(), 0
    for _ in range(len(run.loader)):
        batch, error = None, None
        try:
            batch = next(batches)
        except Exception as failure:  # a corrupt image, say: every process must hear of it
            error = failure
        raise_if_any_failed(error, run.device, f"loading the images of step {run.step + 1}")
        batch = {k: v.to(run.device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
        _, terms = run.trained(batch)
        # counted on the device and read at the next log or checkpoint: no host sync per step
        run.nonfinite = run.nonfinite + (~torch.isfinite(terms["total"].detach())).int()
        run.optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        run.optimizer.step()
        run.step += 1
        window_steps += 1
        end_of_epoch = run.step % run.steps_per_epoch == 0
        checkpoint = (
            end_of_epoch
            or run.step == run.total_steps
            or bool(config.checkpoint_every and run.step % config.checkpoint_every == 0)
        )
        if progress is not None:
            progress.update(1)
        if checkpoint or run.step % max(1, config.log_every) == 0:
            record = checked_terms(run, terms)  # every process: an all-reduce
            seconds = max(time.perf_counter() - window_start, 1e-9)
            record["lr"] = run.optimizer.param_groups[0]["lr"]
            record["images_per_s"] = window_steps * config.batch_size / seconds
            if run.is_main and (run.step % max(1, config.log_every) == 0 or run.step == run.total_steps):
                log_metrics(run.out_dir, {"step": run.step, "epoch": run.epoch, **record})
            if progress is not None:
                progress.set_postfix(loss=f"{record['total']:.3f}", epoch=run.epoch, refresh=False)
            window_start, window_steps = time.perf_counter(), 0
        if end_of_epoch:
            run.scheduler.step()
        if checkpoint:
            save_run(run, run.epoch + 1 if end_of_epoch else run.epoch)
        if on_step is not None:
            on_step(run.step, terms)
        if run.step >= run.total_steps:
            break


def checked_terms(run: Run, terms: dict) -> dict:
    """The loss terms of this step averaged over processes, once the steps since the last check
    are known to have had finite losses (else a C2FError on every process, before any checkpoint
    is written: ``last.pt`` keeps the last finite state)."""
    values = torch.stack([terms[name].detach().float() for name in LOGGED_TERMS] + [run.nonfinite.float()])
    values = all_reduce_mean(values).tolist()  # the host reads the device here, once per log step
    if values[-1] > 0:
        raise C2FError(
            f"training diverged between steps {run.checked_step + 1} and {run.step}: the loss was not finite "
            f"(now {dict(zip(LOGGED_TERMS, values, strict=False))}); lower lr, or resume from {run.out_dir / 'last.pt'}"
        )
    run.checked_step = run.step
    return dict(zip(LOGGED_TERMS, values, strict=False))


def validate(run: Run, data_root, labels_path) -> dict:
    """Per-scene median errors on the held-out rows of ``labels_path`` (``validate_split``) in
    the run's scenes, appended to the metrics log. Every process predicts its share of the rows;
    rank 0 gathers them and scores all (the others return ``{}``)."""
    held_out, error, predictions = None, None, None
    try:
        held_out, split = _validation_rows(run, labels_path)
        share = held_out.subset(np.arange(len(held_out)) % run.world_size == run.rank)
        run.module.eval()
        dataset = PoseDataset(
            share, data_root, train=False, scene_names=run.scene_names, resize=run.config.resize, crop=run.config.crop
        )
        predictions = predict_dataset(run.module.model, dataset)
    except Exception as failure:
        error = failure
    raise_if_any_failed(error, run.device, f"validating after epoch {run.epoch}")
    keys = ("pose", "true_pose", "scene", "true_scene")
    gathered = all_gather_objects({key: predictions[key] for key in keys})
    run.module.train()
    frozen_modules_to_eval(run.module)
    if not run.is_main:
        return {}
    merged = {key: np.concatenate([part[key] for part in gathered]) for key in keys}
    report = pose_metrics(merged["pose"], merged["true_pose"], merged["scene"], merged["true_scene"], run.scene_names)
    log_metrics(
        run.out_dir,
        {
            "step": run.step,
            "epoch": run.epoch - 1,
            "validation": report["average"],
            "scene_accuracy": report["scene_accuracy"],
            "split": split,
            "images": len(merged["pose"]),
        },
    )
    return report


def _validation_rows(run: Run, labels_path):
    """(rows, split name) that a validation scores: the ``validate_split`` rows of the run's scenes."""
    labels = read_labels(labels_path, outliers="drop" if run.config.drop_outliers else "error")
    split = run.config.validate_split
    if split == "auto":
        split = "val" if "val" in labels.split else "test"
    rows = labels.select(split=split)
    rows = rows.select(scenes=[name for name in run.scene_names if name in set(rows.scene)])
    if len(rows) == 0:
        raise C2FError(f"{labels_path}: no '{split}' rows in the run's scenes {run.scene_names} to validate on")
    return rows, split


# ---------------------------------------------------------------------------------------------- start or resume


def start_run(config: TrainConfig, data_root, labels_path, out_dir, resume: bool, log=print) -> Run:
    """A fresh run, or the run in ``out_dir`` continued from its ``last.pt`` (``resume``).

    Only rank 0 looks at ``out_dir``: it reads the checkpoint and broadcasts it to the others.
    """
    rank, world_size, local_rank = distributed()
    _check_global_batch(config, world_size)  # before any process waits for the others
    device = init_distributed(world_size, local_rank, config.dist_timeout_s)
    log = log if rank == 0 and log is not None else (lambda *_: None)
    out_dir = Path(out_dir)
    checkpoint = _read_on_rank0(rank, device, _checkpoint_to_resume, out_dir / "last.pt", resume)
    if checkpoint is not None:
        config = _resumed_config(config, checkpoint, out_dir / "last.pt", log)
        _check_global_batch(config, world_size)
    seed_everything(config.seed, config.deterministic)
    train_labels = _training_rows(config, labels_path, log)
    if checkpoint is None:
        init = None
        if config.init_from:
            init = _read_on_rank0(rank, device, read_init_checkpoint, config.init_from, train_labels.scene_names)
        model, centroids = _fresh_model(config, train_labels, init, log)
    else:
        model, centroids = _resumed_model(checkpoint, train_labels, out_dir / "last.pt", labels_path)
    seed_process(config.seed, rank, world_size)  # the same model everywhere; now each its own dropout
    frozen = freeze(model, config.freeze)
    if frozen:
        log(f"froze {len(frozen)} parameter tensor(s) matching {config.freeze}")
    criterion = C2FLoss(config.s_x, config.s_q, learnable=config.learnable_loss_weights)
    module = TrainingModule(model, criterion, autocast=_precision(config.precision, device, log)).to(device)
    optimizer = make_optimizer([module], config)
    scheduler = make_scheduler(optimizer, config.lr_step, config.lr_gamma)
    targets = (
        cluster_targets(train_labels, centroids)
        if (centroids.position_clusters or centroids.orientation_clusters)
        else None
    )
    dataset = PoseDataset(
        train_labels,
        data_root,
        train=config.augment,
        scene_names=centroids.scene_names,
        targets=targets,
        resize=config.resize,
        crop=config.crop,
        color_jitter=tuple(config.color_jitter),
    )
    sampler = EpochSampler(
        train_labels.scene_ids(centroids.scene_names),
        config.batch_size,
        config.seed,
        rank,
        world_size,
        config.equalize_scenes,
    )
    workers = default_workers(device) if config.num_workers < 0 else config.num_workers
    loader = torch.utils.data.DataLoader(
        SeededItems(dataset),
        batch_size=sampler.batch_size,
        sampler=sampler,
        num_workers=workers,
        pin_memory=device.type == "cuda",
        persistent_workers=workers > 0,
        drop_last=True,
        # a private generator: starting an epoch must not consume the global RNG, whose state
        # the checkpoint restores for dropout
        generator=torch.Generator().manual_seed(config.seed),
    )
    run = Run(
        config,
        module,
        module,
        optimizer,
        scheduler,
        dataset,
        sampler,
        loader,
        centroids.scene_names,
        out_dir,
        rank,
        world_size,
        device,
        nonfinite=torch.zeros((), dtype=torch.int32, device=device),
    )
    if run.steps_per_epoch == 0:
        raise C2FError(
            f"{labels_path}: {len(train_labels)} training rows make no full batch of {config.batch_size}; "
            "lower batch_size"
        )
    log(
        f"{world_size} process(es) on {device.type}: global batch {config.batch_size} = {world_size} × "
        f"{sampler.batch_size} per process, {run.steps_per_epoch} steps per epoch, {workers} loader worker(s) "
        f"per process, precision {config.precision}"
    )
    if checkpoint is not None:
        _restore(run, checkpoint["resume"], log)
        run.checked_step = run.step
    if world_size > 1:
        run.trained = nn.parallel.DistributedDataParallel(
            module, device_ids=[local_rank] if device.type == "cuda" else None
        )
    if run.is_main:
        _prepare_out_dir(run, resumed=checkpoint is not None)
    return run


def _check_global_batch(config: TrainConfig, world_size: int) -> None:
    if config.batch_size % world_size:
        raise C2FError(
            f"batch_size {config.batch_size} is the global batch and does not divide among {world_size} "
            f"processes: choose a multiple of {world_size}"
        )


def _read_on_rank0(rank: int, device: torch.device, read, *args):
    """``read(*args)`` on rank 0, broadcast to every process (its C2FError raised on every one),
    so that files such as ``--out``'s checkpoint need exist only on rank 0's machine."""
    value = None
    if rank == 0:
        try:
            value = read(*args)
        except C2FError as error:
            value = error
    return broadcast_from_rank0(value, device)


def default_workers(device: torch.device) -> int:
    """Loader workers per process when ``num_workers`` is -1: none on a CPU (the model's threads
    need the cores), else the cores this process may use, less one for itself, at most 8."""
    if device.type != "cuda":
        return 0
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    processes = int(os.environ.get("LOCAL_WORLD_SIZE", 1))
    return max(0, min(8, cores // processes - 1))


def _precision(precision: str, device: torch.device, log) -> torch.dtype | None:
    """Set up ``precision`` (c2f.config.TRAIN_PRECISIONS) on ``device``; the autocast dtype, or None."""
    if device.type == "cuda":
        tf32 = precision in ("tf32", "bf16")
        torch.backends.cuda.matmul.allow_tf32 = tf32
        torch.backends.cudnn.allow_tf32 = tf32
    if precision != "bf16":
        return None
    if not bf16_supported(device):
        log(f"note: this {device.type} has no native bf16 arithmetic: bf16 training is emulated and slower than fp32")
    return torch.bfloat16


def _checkpoint_to_resume(last: Path, resume: bool) -> dict | None:
    if resume:
        if not last.is_file():
            raise C2FError(f"{last}: nothing to resume (no checkpoint in {last.parent})")
        checkpoint = read_checkpoint(last)
        if "resume" not in checkpoint or "train_config" not in checkpoint:
            raise C2FError(f"{last}: not a training checkpoint (no resume state)")
        return checkpoint
    if last.exists():
        raise C2FError(f"{last} exists: pass --resume to continue that run, or choose another --out")
    return None


def _resumed_config(config: TrainConfig, checkpoint: dict, source: Path, log) -> TrainConfig:
    """The checkpoint's settings; say which of the given ones differ and are ignored."""
    saved = TrainConfig.from_dict(checkpoint["train_config"], source=str(source))
    state = checkpoint["resume"]
    if "global_batch" not in state:
        # written when batch_size was per process: the same samples per step are this global batch
        saved = dataclasses.replace(saved, batch_size=saved.batch_size * int(state.get("world_size", 1)))
    # settings that change neither the samples nor the numbers may differ on resume
    saved = dataclasses.replace(saved, **{name: getattr(config, name) for name in RUNTIME_FIELDS})
    changed = [k for k, v in config.to_dict().items() if saved.to_dict().get(k) != v]
    if changed:
        log(f"resuming with the checkpoint's settings; ignoring changed setting(s): {', '.join(changed)}")
    return saved


def _training_rows(config: TrainConfig, labels_path, log):
    labels = read_labels(labels_path, outliers="drop" if config.drop_outliers else "error")
    if labels.dropped_outliers:
        log(describe_dropped(labels))
    if not any(split == "train" for split in labels.split):
        raise C2FError(f"{labels_path}: no rows with split 'train'")
    return labels.select(split="train", scenes=config.scenes or None)


def _fresh_model(config: TrainConfig, train_labels, init, log) -> tuple[C2FMSTransformer, Centroids]:
    """Centroids fitted on the training rows, the model built (from ``init``, the
    :func:`read_init_checkpoint` of ``init_from``, if given)."""
    scene_names = train_labels.scene_names
    model_config = config.model
    centroids = fit_centroids(
        train_labels, model_config.position_clusters, model_config.orientation_clusters, scene_names
    )
    init_state, init_heads = init if init is not None else (None, None)
    for line in _starting_point_note(config, model_config.heads, init_heads):
        log(line)
    # the head count is not in the weights' shapes: take the one the init_from weights were trained with
    model_config = dataclasses.replace(
        model_config, num_scenes=len(scene_names), heads=init_heads if init_heads is not None else model_config.heads
    )
    model = C2FMSTransformer(model_config)
    model.set_centroids(
        torch.as_tensor(centroids.position, dtype=torch.float32),
        torch.as_tensor(centroids.orientation, dtype=torch.float32),
    )
    if init_state is not None:
        fresh = _initialise_from(model, init_state, config.init_from)
        log(f"initialised from {config.init_from}; {len(fresh)} tensor(s) keep their fresh values")
    return model, centroids


def _resumed_model(checkpoint: dict, train_labels, source: Path, labels_path) -> tuple[C2FMSTransformer, Centroids]:
    model = model_from_checkpoint(checkpoint, str(source))  # centroids are in its state dict
    scene_names = list(checkpoint["scene_names"])
    missing = sorted(set(train_labels.scene_names) - set(scene_names))
    if missing:
        raise C2FError(f"{labels_path}: scene(s) {', '.join(missing)} are not in the checkpoint's scenes {scene_names}")
    centroids = Centroids(scene_names, model.position_centroids.numpy(), model.orientation_centroids.numpy())
    return model, centroids


SCENE_QUERIES = ("position_scene_queries.weight", "orientation_scene_queries.weight")


def read_init_checkpoint(path: str, scene_names: list[str]) -> tuple[dict, int]:
    """``(state dict in our names and in the order of ``scene_names``, attention heads it was
    trained with)`` of an ``init_from`` file: one of our checkpoints, or the authors'
    MS-Transformer / c2f weights (8 heads; their scene order, the sorted names, is assumed)."""
    raw = load_file(path, "init_from checkpoint")
    if not (isinstance(raw, dict) and "model" in raw and ("model_config" in raw or "config" in raw)):
        return load_official(raw, source=path).state_dict(), OFFICIAL_HEADS  # the authors' layout
    ours = upgrade(raw, path)
    state = dict(ours["model"])
    if list(ours["scene_names"]) != list(scene_names):
        # one query per scene: take each scene's own by name; a scene the file lacks stays fresh
        index = {name: i for i, name in enumerate(ours["scene_names"])}
        for key in SCENE_QUERIES:
            state.pop(key)
            if all(name in index for name in scene_names):
                state[key] = ours["model"][key][[index[name] for name in scene_names]]
    return state, int(ours["model_config"].get("heads", 4))


def _initialise_from(model: nn.Module, state: dict, source: str) -> list[str]:
    """Copy every tensor of ``state`` whose name and shape fit (never centroids); the names left fresh."""
    own = model.state_dict()
    fitting = {
        k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape) and "centroids" not in k
    }
    if not fitting:
        raise C2FError(f"{source}: no tensor of this checkpoint fits the model")
    model.load_state_dict(fitting, strict=False)
    return sorted(set(own) - set(fitting))


def _starting_point_note(config: TrainConfig, preset_heads: int, init_heads: int | None) -> list[str]:
    """What a run starts from, when it matters: the lines to log before training."""
    lines = []
    if init_heads is not None and preset_heads != init_heads:
        lines.append(
            f"init_from {config.init_from} was trained with {init_heads} attention heads: the model is "
            f"built with {init_heads} (not {preset_heads}), so that its attention weights mean what they did"
        )
    if config.reproduces and not config.init_from:
        start = (
            "an ImageNet backbone without MS-Transformer: the paper's 'w/o init' row"
            if config.model.pretrained_backbone
            else "random weights (no pretrained backbone, no init_from): no row of the paper"
        )
        lines.append(
            f"warning: this recipe reproduces {config.reproduces} when started from a trained "
            f"MS-Transformer (--set init_from=PATH); this run starts from {start}"
        )
    return lines


def _restore(run: Run, state: dict, log) -> None:
    """Optimizer, schedule, loss weights, position and RNG state of the checkpoint's run.

    The sample order depends on the global batch alone, so a run continues exactly under another
    number of processes; only the dropout draws cannot (each process had its own), and restart.
    """
    saved_world = int(state.get("world_size", 1))
    run.module.criterion.load_state_dict(state["loss"])
    run.optimizer.load_state_dict(state["optimizer"])
    run.scheduler.load_state_dict(state["scheduler"])
    run.epoch, run.step = int(state["epoch"]), int(state["step"])
    rng = state["rng"]
    if saved_world == run.world_size:
        set_rng_state(rng[run.rank] if isinstance(rng, list) else rng, run.device)
    else:
        torch.manual_seed(run.config.seed * 1_000_003 + run.step * 1_009 + run.rank)
        log(
            f"resuming a run of {saved_world} process(es) with {run.world_size}: the same global batch "
            f"({run.config.batch_size}) and sample order from step {run.step}; dropout draws restart"
        )


def _prepare_out_dir(run: Run, resumed: bool) -> None:
    run.out_dir.mkdir(parents=True, exist_ok=True)
    metrics = run.out_dir / "metrics.jsonl"
    if resumed and metrics.exists():
        # drop log lines written after the checkpoint we resume from, so no step is logged twice
        kept = [
            line
            for line in metrics.read_text().splitlines()
            if line.strip() and json.loads(line).get("step", 0) <= run.step
        ]
        metrics.write_text("".join(line + "\n" for line in kept))
    elif not resumed:
        metrics.write_text("")
    write_json(run.out_dir / "config.json", {**run.config.to_dict(), "scene_names": run.scene_names})


# ---------------------------------------------------------------------------------------------- checkpoints, logs


def save_run(run: Run, epoch_for_resume: int) -> None:
    """Write ``last.pt`` (rank 0; every process's RNG state is gathered into it). Every process
    calls this and learns if writing failed."""
    rng = all_gather_objects(rng_state(run.device))
    error = None
    if run.is_main:
        resume = {
            "optimizer": run.optimizer.state_dict(),
            "scheduler": run.scheduler.state_dict(),
            "loss": run.module.criterion.state_dict(),
            "epoch": epoch_for_resume,
            "step": run.step,
            "rng": rng if run.world_size > 1 else rng[0],
            "world_size": run.world_size,
            "global_batch": run.config.batch_size,
        }
        try:
            save_atomic(
                make_checkpoint(run.module.model, run.scene_names, train_config=run.config.to_dict(), resume=resume),
                run.out_dir / "last.pt",
            )
        except Exception as failure:  # a full disk, say
            error = failure
    raise_if_any_failed(error, run.device, f"writing the checkpoint of step {run.step}")


def log_metrics(run_dir: Path, record: dict) -> None:
    """Append one JSON line to ``RUN/metrics.jsonl``."""
    with open(Path(run_dir) / "metrics.jsonl", "a") as handle:
        handle.write(json.dumps(record) + "\n")


def read_metrics(run_dir) -> list[dict]:
    """The JSON-lines metrics log of a run."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        raise C2FError(f"{path}: no metrics log")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# ---------------------------------------------------------------------------------------------- the cache


def cached_run(preset: str, seed: int = 0, overrides: list[str] | tuple = (), cache_root=None, data_seed=None):
    """(config, rendered data folder, run folder, finished) of the cached run that
    :func:`ensure_trained` would train or reuse; ``finished``: its ``last.pt`` has every step."""
    config = apply_overrides(load_preset(preset), [f"seed={seed}", *overrides])
    if not config.synthetic:
        raise C2FError(f"preset '{preset}' names no synthetic data set; train it with `python -m c2f train`")
    data_seed = seed if data_seed is None else int(data_seed)
    data = ensure_rendered(config.synthetic, seed=data_seed, cache_root=cache_root)
    # the settings and the code that trains: a change to either trains again
    key = hashlib.sha256(f"{config.settings_key()}:{code_key(__name__)}".encode()).hexdigest()[:10]
    data_part = "" if data_seed == seed else f"-data{data_seed}"
    run = data.parent / "runs" / f"{preset}{data_part}-seed{seed}-{key}"
    finished = False
    if (run / "last.pt").is_file():
        state = read_checkpoint(run / "last.pt")["resume"]
        finished = state["epoch"] >= config.epochs or bool(config.max_steps and state["step"] >= config.max_steps)
    return config, data, run, finished


def ensure_trained(
    preset: str = "tiny",
    seed: int = 0,
    overrides: list[str] | tuple = (),
    cache_root=None,
    log=print,
    data_seed: int | None = None,
) -> Path:
    """A finished run of ``preset`` on its synthetic data, trained once and then reused.

    Notebooks call this so each one stands on its own: the first to need a model trains it (a
    few minutes for ``tiny``), the others load it. Runs are cached beside the rendered data,
    keyed by preset, seed, a hash of the settings and a hash of the code that trains
    (:func:`cached_run`, :func:`c2f.code_version.code_key`); an unfinished run is resumed. A file
    lock makes processes that ask for the same run at once (``pytest -n``, two notebooks) train
    it once: the others wait and load it. ``data_seed``: the seed of the rendered data (None:
    ``seed``), so repeated runs with other training seeds can share one data set.
    """
    log = log or (lambda *_: None)
    config, data, run, finished = cached_run(preset, seed, overrides, cache_root, data_seed)
    if finished:
        return run / "last.pt"
    run.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(run) + ".lock"):
        config, data, run, finished = cached_run(preset, seed, overrides, cache_root, data_seed)
        if finished:  # another process trained it while this one waited
            return run / "last.pt"
        if (run / "last.pt").is_file():
            log(f"resuming the unfinished cached run {run.name}")
            return train(config, data, data / "train.csv", run, resume=True, log=log)
        log(f"training {preset} (seed {seed}) into the cache: {run.name}")
        return train(config, data, data / "train.csv", run, log=log)
