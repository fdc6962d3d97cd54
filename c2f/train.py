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
  process stops every process (:func:`c2f.engine.processes.raise_if_any_failed`) instead of leaving
  them waiting.
* **Fed GPUs.** Loader workers (:func:`c2f.engine.run.default_workers`), pinned memory, one loader for the
  run, no host synchronisation per step for the finiteness check; ``precision`` bf16 trains
  under autocast (TF32 beside it on CUDA).

Deviations from the authors' training code: centroids are fitted on the training labels and
stored in the checkpoint (not in ``.sav`` pickles); orientation targets lie on their centroid's
hemisphere (:func:`c2f.clustering.orientation_targets`); the metrics log is JSON lines. As
theirs, the learnable s_x / s_q train with the model, frozen parts run in eval mode, and
``init_from`` keeps the head count its weights were trained with (8 for the authors' files).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm  # the text bar: a notebook keeps its final state (a widget bar is saved at 0 %)

from c2f.checkpoint import make_checkpoint, save_atomic
from c2f.config import TrainConfig, apply_overrides, load_preset
from c2f.data.dataset import PoseDataset
from c2f.data.labels import read_labels
from c2f.engine.optim import frozen_modules_to_eval
from c2f.engine.processes import (
    all_gather_objects,
    all_reduce_mean,
    finish_distributed,
    raise_if_any_failed,
    restored_global_flags,
    rng_state,
)
from c2f.engine.run import Run, start_run
from c2f.errors import C2FError
from c2f.evaluate import pose_metrics, predict_dataset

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

__all__ = ["TrainConfig", "apply_overrides", "load_preset", "read_metrics", "train"]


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
    with restored_global_flags():  # deterministic and TF32 switches are the run's, not the caller's
        try:
            run = start_run(config, data_root, labels_path, out_dir, resume, log)
            _train_epochs(run, data_root, val_labels_path, on_step)
        except BaseException:
            if torch.distributed.is_initialized():
                torch.distributed.destroy_process_group()  # no barrier: the other processes may be gone
            raise
        finish_distributed()
    return Path(out_dir) / "last.pt"


def _train_epochs(run: Run, data_root, val_labels_path, on_step) -> None:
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
