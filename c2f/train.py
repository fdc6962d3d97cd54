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
* **Many processes.** Under ``torchrun`` each process takes its slice of every global batch
  (``batch_size`` is per process), DDP averages the gradients, and only rank 0 logs and writes.

Deviations from the authors' training code: centroids are fitted on the training labels and
stored in the checkpoint (not in ``.sav`` pickles); orientation targets lie on their centroid's
hemisphere (:func:`c2f.clustering.orientation_targets`); the metrics log is JSON lines. As
theirs, the learnable s_x / s_q train with the model, frozen parts run in eval mode, and
``init_from`` keeps the head count its weights were trained with (8 for the authors' files).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from tqdm import tqdm  # the text bar: a notebook keeps its final state (a widget bar is saved at 0 %)

from c2f.checkpoint import load_file, make_checkpoint, read_checkpoint, save_atomic, upgrade
from c2f.clustering import Centroids, cluster_targets, fit_centroids
from c2f.config import TrainConfig, apply_overrides, load_preset
from c2f.data.dataset import PoseDataset
from c2f.data.labels import describe_dropped, read_labels
from c2f.data.sampling import EpochSampler, SeededItems
from c2f.data.synthetic import ensure_rendered
from c2f.errors import C2FError
from c2f.evaluate import evaluate_model
from c2f.files import write_json
from c2f.loss import C2FLoss
from c2f.model import C2FMSTransformer, model_from_checkpoint
from c2f.official import OFFICIAL_HEADS, load_official
from c2f.optim import freeze, frozen_modules_to_eval, make_optimizer, make_scheduler
from c2f.processes import distributed, init_distributed, rng_state, seed_everything, set_rng_state

RUNTIME_ONLY = ("progress", "num_workers", "log_every", "checkpoint_every")

__all__ = ["TrainConfig", "apply_overrides", "ensure_trained", "load_preset", "read_metrics", "train"]


class TrainingModule(nn.Module):
    """Model and loss in one module, so that DDP averages the gradients of ``s_x``, ``s_q`` too."""

    def __init__(self, model: nn.Module, criterion: nn.Module):
        super().__init__()
        self.model, self.criterion = model, criterion

    def forward(self, batch: dict) -> tuple[dict, dict]:
        clusters = {key: batch[key] for key in ("position_cluster", "orientation_cluster") if key in batch}
        outputs = self.model(batch["image"], scene=batch["scene"], **clusters)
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
    scene_names: list
    out_dir: Path
    rank: int
    world_size: int
    device: torch.device
    epoch: int = 0
    step: int = 0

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
    step, if any), e.g. for live plots in a notebook.
    """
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
    if run.world_size > 1:
        torch.distributed.barrier()
    return run.out_dir / "last.pt"


def train_one_epoch(run: Run, progress=None, on_step=None) -> None:
    """The optimizer steps of one epoch (from where a resumed run left it), with the metrics log,
    the end-of-epoch schedule step and the checkpoints."""
    config = run.config
    run.sampler.set_epoch(run.epoch, start_step=run.step - run.epoch * run.steps_per_epoch)
    # a private generator: creating the iterator must not consume the global RNG, whose state
    # the checkpoint restores for dropout
    loader = torch.utils.data.DataLoader(
        SeededItems(run.dataset),
        batch_size=config.batch_size,
        sampler=run.sampler,
        num_workers=config.num_workers,
        drop_last=True,
        generator=torch.Generator().manual_seed(config.seed),
    )
    run.module.train()
    frozen_modules_to_eval(run.module)
    window_start, window_images = time.perf_counter(), 0
    for batch in loader:
        batch = {k: v.to(run.device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
        _, terms = run.trained(batch)
        if not torch.isfinite(terms["total"]):
            raise C2FError(
                f"training diverged at step {run.step}: loss is {terms['total'].item()} "
                f"({ {k: float(v.detach()) for k, v in terms.items()} }); lower lr"
            )
        run.optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        run.optimizer.step()
        run.step += 1
        window_images += config.batch_size * run.world_size
        if progress is not None:
            progress.update(1)
            progress.set_postfix(loss=f"{terms['total'].item():.3f}", epoch=run.epoch, refresh=False)
        if run.is_main and (run.step % max(1, config.log_every) == 0 or run.step == run.total_steps):
            seconds = max(time.perf_counter() - window_start, 1e-9)
            log_metrics(
                run.out_dir,
                {
                    "step": run.step,
                    "epoch": run.epoch,
                    **{k: float(v.detach()) for k, v in terms.items()},
                    "lr": run.optimizer.param_groups[0]["lr"],
                    "images_per_s": window_images / seconds,
                },
            )
            window_start, window_images = time.perf_counter(), 0
        end_of_epoch = run.step % run.steps_per_epoch == 0
        if end_of_epoch:
            run.scheduler.step()
        if (
            end_of_epoch
            or run.step == run.total_steps
            or (config.checkpoint_every and run.step % config.checkpoint_every == 0)
        ):
            save_run(run, run.epoch + 1 if end_of_epoch else run.epoch)
        if on_step is not None:
            on_step(run.step, terms)
        if run.step >= run.total_steps:
            break


def validate(run: Run, data_root, labels_path) -> dict:
    """Per-scene median errors on the rows of ``labels_path`` that are not training rows, in the
    run's scenes (rank 0), appended to the metrics log."""
    if not run.is_main:
        return {}
    labels = read_labels(labels_path, outliers="drop" if run.config.drop_outliers else "error")
    held_out = labels.subset([split != "train" for split in labels.split])
    if len(held_out) == 0:
        raise C2FError(f"{labels_path}: no 'val' or 'test' rows to validate on")
    held_out = held_out.select(scenes=[name for name in run.scene_names if name in set(held_out.scene)])
    run.module.eval()
    report = evaluate_model(
        run.module.model,
        data_root,
        held_out,
        run.scene_names,
        resize=run.config.resize,
        crop=run.config.crop,
        progress=False,
    )
    log_metrics(
        run.out_dir,
        {
            "step": run.step,
            "epoch": run.epoch - 1,
            "validation": report["average"],
            "scene_accuracy": report["scene_accuracy"],
        },
    )
    return report


# ---------------------------------------------------------------------------------------------- start or resume


def start_run(config: TrainConfig, data_root, labels_path, out_dir, resume: bool, log=print) -> Run:
    """A fresh run, or the run in ``out_dir`` continued from its ``last.pt`` (``resume``)."""
    rank, world_size, local_rank = distributed()
    device = init_distributed(world_size, local_rank)
    log = log if rank == 0 and log is not None else (lambda *_: None)
    out_dir = Path(out_dir)
    checkpoint = _checkpoint_to_resume(out_dir / "last.pt", resume)
    if checkpoint is not None:
        config = _resumed_config(config, checkpoint, out_dir / "last.pt", log)
    seed_everything(config.seed, config.deterministic)
    train_labels = _training_rows(config, labels_path, log)
    if checkpoint is None:
        model, centroids = _fresh_model(config, train_labels, log)
    else:
        model, centroids = _resumed_model(checkpoint, train_labels, out_dir / "last.pt", labels_path)
    frozen = freeze(model, config.freeze)
    if frozen:
        log(f"froze {len(frozen)} parameter tensor(s) matching {config.freeze}")
    module = TrainingModule(model, C2FLoss(config.s_x, config.s_q, learnable=config.learnable_loss_weights))
    module = module.to(device)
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
    run = Run(
        config,
        module,
        module,
        optimizer,
        scheduler,
        dataset,
        sampler,
        centroids.scene_names,
        out_dir,
        rank,
        world_size,
        device,
    )
    if run.steps_per_epoch == 0:
        raise C2FError(
            f"{labels_path}: {len(train_labels)} training rows make no full batch of "
            f"{config.batch_size} × {world_size} process(es); lower batch_size"
        )
    if checkpoint is not None:
        _restore(run, checkpoint["resume"])
    if world_size > 1:
        run.trained = nn.parallel.DistributedDataParallel(
            module, device_ids=[local_rank] if device.type == "cuda" else None
        )
    if run.is_main:
        _prepare_out_dir(run, resumed=checkpoint is not None)
    return run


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
    # settings that change neither the samples nor the numbers may differ on resume
    saved = dataclasses.replace(saved, **{name: getattr(config, name) for name in RUNTIME_ONLY})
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


def _fresh_model(config: TrainConfig, train_labels, log) -> tuple[C2FMSTransformer, Centroids]:
    """Centroids fitted on the training rows, the model built (from ``init_from``, if given)."""
    scene_names = train_labels.scene_names
    model_config = config.model
    centroids = fit_centroids(
        train_labels, model_config.position_clusters, model_config.orientation_clusters, scene_names
    )
    init_state = init_heads = None
    if config.init_from:
        init_state, init_heads = read_init_checkpoint(config.init_from, scene_names)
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


def _restore(run: Run, state: dict) -> None:
    saved_world = int(state.get("world_size", len(state["rng"]) if isinstance(state["rng"], list) else 1))
    if saved_world != run.world_size:
        # the sample order, the steps per epoch and the per-rank RNG states all depend on it
        raise C2FError(
            f"{run.out_dir / 'last.pt'}: the run was trained with {saved_world} process(es), resumed with "
            f"{run.world_size}: resume it with the same number of processes"
        )
    run.module.criterion.load_state_dict(state["loss"])
    run.optimizer.load_state_dict(state["optimizer"])
    run.scheduler.load_state_dict(state["scheduler"])
    run.epoch, run.step = int(state["epoch"]), int(state["step"])
    rng = state["rng"]
    set_rng_state(rng[run.rank] if isinstance(rng, list) else rng)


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
    """Write ``last.pt`` (rank 0; every rank's RNG state is gathered into it)."""
    rng = rng_state()
    if run.world_size > 1:
        gathered = [None] * run.world_size
        torch.distributed.all_gather_object(gathered, rng)
        rng = gathered
    if not run.is_main:
        return
    resume = {
        "optimizer": run.optimizer.state_dict(),
        "scheduler": run.scheduler.state_dict(),
        "loss": run.module.criterion.state_dict(),
        "epoch": epoch_for_resume,
        "step": run.step,
        "rng": rng,
        "world_size": run.world_size,
    }
    save_atomic(
        make_checkpoint(run.module.model, run.scene_names, train_config=run.config.to_dict(), resume=resume),
        run.out_dir / "last.pt",
    )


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
    key = config.settings_key()[:10]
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
    keyed by preset, seed and a hash of the settings (:func:`cached_run`); an unfinished run is
    resumed. ``data_seed``: the seed of the rendered data (None: ``seed``), so repeated runs with
    other training seeds can share one data set.
    """
    log = log or (lambda *_: None)
    config, data, run, finished = cached_run(preset, seed, overrides, cache_root, data_seed)
    if finished:
        return run / "last.pt"
    if (run / "last.pt").is_file():
        log(f"resuming the unfinished cached run {run.name}")
        return train(config, data, data / "train.csv", run, resume=True, log=log)
    log(f"training {preset} (seed {seed}) into the cache: {run.name}")
    return train(config, data, data / "train.csv", run, log=log)
