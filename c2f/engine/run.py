"""A training run: what it holds from one step to the next (:class:`Run`), and how it starts
fresh or resumes from ``RUN/last.pt`` (:func:`start_run`), in one process or under torchrun.

Starting is where the multi-process rules live: ``batch_size`` is the global batch and must
divide among the processes; only rank 0 reads the run folder and broadcasts the checkpoint;
every process builds the same model from the run's seed and then seeds its own dropout with
``seed + rank``; a run resumed under another number of processes continues with the same
global batch and sample order.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from c2f.checkpoint import read_checkpoint
from c2f.clustering import Centroids, cluster_targets, fit_centroids
from c2f.config import RUNTIME_FIELDS, TrainConfig
from c2f.data.dataset import PoseDataset
from c2f.data.labels import describe_dropped, read_labels
from c2f.data.sampling import EpochSampler, SeededItems
from c2f.engine.devices import bf16_supported, keep_freed_memory
from c2f.engine.initialise import initialise_from, read_init_checkpoint, starting_point_note
from c2f.engine.optim import freeze, make_optimizer, make_scheduler
from c2f.engine.processes import (
    broadcast_from_rank0,
    distributed,
    init_distributed,
    seed_everything,
    seed_process,
    set_rng_state,
)
from c2f.errors import C2FError
from c2f.files import write_json
from c2f.loss import C2FLoss
from c2f.model import C2FMSTransformer, model_from_checkpoint
from c2f.pool import usable_cores


class TrainingModule(nn.Module):
    """Model and loss in one module, so that DDP averages the gradients of ``s_x``, ``s_q`` too.

    ``autocast``: the dtype the model runs in under autocast (None: fp32); the loss is always
    computed in fp32 on the model's outputs cast back. The model's convolutions and the images
    are kept channels-last, the layout oneDNN's (and cuDNN's) convolutions run in natively: the
    tiny step's forward and backward took a quarter less time on a 2-core CPU (README, "Speed").
    Checkpoints store the weights contiguous as usual (:func:`c2f.checkpoint.make_checkpoint`).
    """

    def __init__(self, model: nn.Module, criterion: nn.Module, autocast: torch.dtype | None = None):
        super().__init__()
        self.model, self.criterion, self.autocast = model, criterion, autocast
        self.model.to(memory_format=torch.channels_last)

    def forward(self, batch: dict) -> tuple[dict, dict]:
        clusters = {key: batch[key] for key in ("position_cluster", "orientation_cluster") if key in batch}
        images = batch["image"].contiguous(memory_format=torch.channels_last)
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


def start_run(config: TrainConfig, data_root, labels_path, out_dir, resume: bool, log=print) -> Run:
    """A fresh run, or the run in ``out_dir`` continued from its ``last.pt`` (``resume``).

    Only rank 0 looks at ``out_dir``: it reads the checkpoint and broadcasts it to the others.
    """
    rank, world_size, local_rank = distributed()
    _check_global_batch(config, world_size)  # before any process waits for the others
    device = init_distributed(world_size, local_rank, config.dist_timeout_s)
    if device.type == "cpu":
        keep_freed_memory()
    log = log if rank == 0 and log is not None else (lambda *_: None)
    out_dir = Path(out_dir)
    # what the run starts from, read once on rank 0 and broadcast once: its checkpoint or init_from
    checkpoint, init = _read_on_rank0(rank, device, _starting_point, config, labels_path, out_dir / "last.pt", resume)
    if checkpoint is not None:
        config = _resumed_config(config, checkpoint, out_dir / "last.pt", log)
        _check_global_batch(config, world_size)
    seed_everything(config.seed, config.deterministic)
    train_labels = _training_rows(config, labels_path, log)
    if checkpoint is None:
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
    dataset, sampler, loader = _training_data(config, train_labels, centroids, data_root, rank, world_size, device)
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
        f"{sampler.batch_size} per process, {run.steps_per_epoch} steps per epoch, {loader.num_workers} loader "
        f"worker(s) per process, precision {config.precision}"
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


def _training_data(config: TrainConfig, train_labels, centroids, data_root, rank, world_size, device):
    """(dataset, sampler, loader) of a run's training rows: one loader for the whole run."""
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
        cache_mb=config.image_cache_mb,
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
    return dataset, sampler, loader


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
    cores = usable_cores()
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


def _starting_point(config: TrainConfig, labels_path, last: Path, resume: bool):
    """``(checkpoint to resume or None, init_from weights or None)``: the files a run starts from."""
    checkpoint = _checkpoint_to_resume(last, resume)
    if checkpoint is not None or not config.init_from:
        return checkpoint, None
    scene_names = _training_rows(config, labels_path, log=lambda *_: None).scene_names
    return None, read_init_checkpoint(config.init_from, scene_names)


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
    for line in starting_point_note(config, model_config.heads, init_heads):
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
        fresh = initialise_from(model, init_state, config.init_from)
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
