"""Training: the paper's recipe, resumable checkpoints, and DistributedDataParallel under torchrun.

One :class:`TrainConfig` (a preset file from ``c2f/presets`` plus ``--set`` overrides) drives
:func:`train`. What makes a run trustworthy:

* **Ground-truth selection.** As in the paper, training selects the true scene and the true
  clusters (the nearest centroids of the fitted k-means), so the heads learn residuals from the
  right centroid from the first step.
* **Checkpoints you cannot lose.** ``RUN/last.pt`` is written to a temporary file and moved into
  place with ``os.replace``, so a run killed at any moment leaves either the previous or the new
  checkpoint, never half of one. It holds everything needed to continue: model, optimizer,
  scheduler, the learnable loss weights, epoch, step, RNG states, config, scene names and
  centroids, and loads with ``torch.load(..., weights_only=True)``.
* **Exact resume.** The order of the samples and the augmentation of every sample are functions of
  ``(seed, epoch, position in the epoch)`` only (see :class:`EpochSampler`), not of how many
  batches a process has already drawn. Together with the saved RNG state (dropout) this makes a
  resumed run, with ``deterministic`` on, end with the same weights as an uninterrupted one.
* **Many processes.** Under ``torchrun`` every process takes its slice of each global batch
  (``batch_size`` is per process), gradients are averaged by DDP, and only rank 0 logs and writes.

Deviations from the authors' training code: the learnable ``s_x``/``s_q`` live in the loss module
and are optimised with the model (as theirs), the metrics log is JSON lines, centroids are
fitted on the training labels here and stored in the checkpoint instead of in ``.sav`` pickles,
and orientation targets lie on their centroid's hemisphere (``c2f.clustering.orientation_targets``).
As theirs, frozen parts run in eval mode (fixed BatchNorm statistics, no dropout), and
``init_from`` keeps the head count its weights were trained with (8 for the authors' files).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from c2f.errors import C2FError
from c2f.model import read_checkpoint

PRESET_DIR = Path(__file__).resolve().parent / "presets"
CHECKPOINT_FORMAT = 1


@dataclass
class TrainConfig:
    """Every setting of a training run. ``model`` holds :class:`c2f.model.ModelConfig` fields."""

    model: dict = field(default_factory=dict)
    description: str = ""
    synthetic: str = ""  # name of the synthetic preset this recipe is meant for, if any
    reproduces: str = ""  # the paper's table row this recipe reproduces (when it starts from init_from)
    # data and augmentation
    scenes: list = field(default_factory=list)  # train (and evaluate) only these scenes; empty: every scene
    drop_outliers: bool = False  # drop label rows far outside their scene (c2f.data.labels) instead of failing
    resize: int = 256
    crop: int = 224
    augment: bool = True  # False: train on the test transform (resize, centre crop, no jitter)
    color_jitter: list = field(default_factory=lambda: [0.5, 0.5, 0.5, 0.2])
    equalize_scenes: bool = False
    num_workers: int = 0
    # optimisation (Adam as the authors: beta 0.9/0.999, eps 1e-10, weight decay 1e-4)
    batch_size: int = 8
    epochs: int = 30
    max_steps: int = 0  # stop after this many steps (0: run all epochs)
    lr: float = 1e-4
    weight_decay: float = 1e-4
    adam_betas: list = field(default_factory=lambda: [0.9, 0.999])
    adam_eps: float = 1e-10
    lr_step: int = 10  # StepLR step, in epochs
    lr_gamma: float = 0.1
    # loss
    s_x: float = 0.0
    s_q: float = -3.0
    learnable_loss_weights: bool = True
    # initialisation and freezing (as the authors' configs: fnmatch patterns on parameter names)
    init_from: str = ""  # an MS-Transformer or c2f checkpoint, ours or the authors'
    freeze: list = field(default_factory=list)
    # bookkeeping
    seed: int = 0
    deterministic: bool = False
    log_every: int = 10
    checkpoint_every: int = 0  # also write last.pt every N steps (0: at the end of each epoch only)
    validate_every: int = 0  # epochs between validations on --val labels (0: never)
    progress: bool = True

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def available_presets() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.json"))


def load_preset(name_or_path: str) -> TrainConfig:
    """A preset by name (``tiny``, ``7scenes``, ``cambridge``, ``all``) or a JSON file path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = PRESET_DIR / f"{name_or_path}.json"
        if not path.is_file():
            raise C2FError(f"unknown preset '{name_or_path}': choose one of {', '.join(available_presets())} "
                           "or give a JSON file")
    if not path.is_file():
        raise C2FError(f"{path}: preset file not found")
    try:
        values = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise C2FError(f"{path}: not valid JSON ({error})") from None
    return config_from_dict(values, source=str(path))


def config_from_dict(values: dict, source: str = "config") -> TrainConfig:
    from c2f.model import ModelConfig

    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise C2FError(f"{source}: unknown training setting(s) {', '.join(unknown)}")
    config = TrainConfig(**values)
    model_fields = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(config.model) - model_fields)
    if unknown:
        raise C2FError(f"{source}: unknown model setting(s) {', '.join(unknown)}")
    return config


def _parse_value(text: str, current):
    """Read ``text`` as JSON when it parses (numbers, true/false, lists), else as a string."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    return value


def apply_overrides(config: TrainConfig, assignments: list[str]) -> TrainConfig:
    """Apply ``FIELD=VALUE`` overrides; ``model.FIELD`` (or a bare model field name) sets a model setting."""
    from c2f.model import ModelConfig

    model_defaults = {f.name: f.default for f in dataclasses.fields(ModelConfig)}
    train_fields = {f.name for f in dataclasses.fields(TrainConfig)} - {"model"}
    values = config.to_dict()
    for assignment in assignments or []:
        name, sep, text = assignment.partition("=")
        name = name.strip()
        if not sep or not name:
            raise C2FError(f"--set '{assignment}': expected FIELD=VALUE")
        if name.startswith("model."):
            name = name[len("model."):]
            target = "model"
        elif name in train_fields:
            target = "train"
        elif name in model_defaults:
            target = "model"
        else:
            raise C2FError(f"--set '{assignment}': unknown setting '{name}'; training settings: "
                           f"{', '.join(sorted(train_fields))}; model settings: {', '.join(sorted(model_defaults))}")
        if target == "model":
            if name not in model_defaults:
                raise C2FError(f"--set '{assignment}': unknown model setting '{name}'")
            values["model"][name] = _parse_value(text, values["model"].get(name, model_defaults[name]))
        else:
            values[name] = _parse_value(text, values[name])
    return config_from_dict(values, source="--set")


# ----------------------------------------------------------------------------------------------
# distributed helpers


def _distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment; (0, 1, 0) otherwise."""
    return (int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)),
            int(os.environ.get("LOCAL_RANK", 0)))


def _init_distributed(world_size: int, local_rank: int) -> torch.device:
    if torch.cuda.is_available():
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
        backend = "nccl"
    else:
        device = torch.device("cpu")
        backend = "gloo"
    if world_size > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend=backend)
    return device


# ----------------------------------------------------------------------------------------------
# the sample order


class EpochSampler(torch.utils.data.Sampler):
    """Yields ``(row, augmentation seed)`` for one process, from ``(seed, epoch)`` alone.

    The epoch's order is a permutation drawn from a generator seeded with ``(seed, epoch)`` (or,
    with scene equalisation, a draw with replacement that gives every scene as many samples as
    the largest one). Global batches of ``batch_size × world_size`` are consecutive slices of it,
    and process ``rank`` takes its own ``batch_size`` rows of each, so one process with batch 8
    sees exactly what two processes with batch 4 see together. Incomplete final batches are
    dropped (as ``drop_last``) so every step has the same size on every process. Skipping the
    first ``start_step`` batches resumes mid-epoch.
    """

    def __init__(self, scene_ids: np.ndarray, batch_size: int, seed: int, rank: int = 0,
                 world_size: int = 1, equalize_scenes: bool = False):
        self.scene_ids = np.asarray(scene_ids)
        self.batch_size, self.seed = batch_size, seed
        self.rank, self.world_size = rank, world_size
        self.equalize_scenes = equalize_scenes
        self.epoch, self.start_step = 0, 0

    def epoch_rows(self, epoch: int) -> np.ndarray:
        generator = torch.Generator().manual_seed(self.seed * 100_003 + epoch)
        if not self.equalize_scenes:
            return torch.randperm(len(self.scene_ids), generator=generator).numpy()
        from c2f.data.dataset import equalized_indices

        return np.asarray(equalized_indices(self.scene_ids, generator))

    def steps_per_epoch(self) -> int:
        return len(self.epoch_rows(0)) // (self.batch_size * self.world_size)

    def set_epoch(self, epoch: int, start_step: int = 0) -> None:
        self.epoch, self.start_step = epoch, start_step

    def __iter__(self):
        rows = self.epoch_rows(self.epoch)
        global_batch = self.batch_size * self.world_size
        for step in range(self.start_step, len(rows) // global_batch):
            for position in range(step * global_batch + self.rank * self.batch_size,
                                  step * global_batch + (self.rank + 1) * self.batch_size):
                # one seed per (run seed, epoch, position): the same sample gets the same
                # augmentation however the run was split into processes or restarts
                yield int(rows[position]), (self.seed * 1_000_003 + self.epoch) * 10_000_019 + position

    def __len__(self) -> int:
        return (self.steps_per_epoch() - self.start_step) * self.batch_size


class SeededItems(torch.utils.data.Dataset):
    """Wraps a Dataset so that item ``(row, seed)`` is drawn with torch's RNG seeded by ``seed``."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, key):
        row, seed = key
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed % (2**63))
            return self.dataset[row]


# ----------------------------------------------------------------------------------------------
# checkpoints


def save_atomic(obj, path: Path) -> None:
    """``torch.save`` to a temporary file beside ``path``, flush it to disk, then rename over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(temporary, "wb") as handle:
        torch.save(obj, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path)


def _rng_state() -> dict:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state()[1].tolist(),
             "python": list(random.getstate()[1])}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# ----------------------------------------------------------------------------------------------
# the run


class TrainingModule(nn.Module):
    """Model and loss in one module, so that DDP averages the gradients of ``s_x``, ``s_q`` too."""

    def __init__(self, model: nn.Module, criterion: nn.Module):
        super().__init__()
        self.model, self.criterion = model, criterion

    def forward(self, batch: dict) -> tuple[dict, dict]:
        kwargs = {"scene": batch["scene"]}
        if "position_cluster" in batch:
            kwargs["position_cluster"] = batch["position_cluster"]
            kwargs["orientation_cluster"] = batch["orientation_cluster"]
        outputs = self.model(batch["image"], **kwargs)
        terms = self.criterion(outputs, batch["pose"], batch["scene"], batch.get("position_cluster"),
                               batch.get("orientation_cluster"))
        return outputs, terms


def _seed_everything(seed: int, deterministic: bool) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    if deterministic:
        torch.use_deterministic_algorithms(True, warn_only=False)
        torch.backends.cudnn.benchmark = False
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")


def _freeze(model: nn.Module, patterns: list[str]) -> list[str]:
    """``requires_grad = False`` on the parameters matching ``patterns`` (fnmatch); their names."""
    frozen = []
    for name, parameter in model.named_parameters():
        if any(fnmatch.fnmatch(name, pattern) for pattern in patterns):
            parameter.requires_grad_(False)
            frozen.append(name)
    if patterns and not frozen:
        raise C2FError(f"freeze patterns {patterns} match no parameter name (names look like "
                       f"'{next(iter(dict(model.named_parameters())))}')")
    return frozen


def frozen_modules_to_eval(model: nn.Module) -> list[str]:
    """Put every module whose parameters are all frozen into eval mode; their names.

    As the authors' freeze option: a frozen part keeps its BatchNorm statistics and runs without
    dropout. Call it after every ``model.train()``.
    """
    names = []
    for name, module in model.named_modules():
        parameters = list(module.parameters())
        if parameters and not any(p.requires_grad for p in parameters) and module.training:
            module.eval()  # recursive: its children follow
            names.append(name)
    return names


def read_init_checkpoint(path: str) -> tuple[dict, int]:
    """``(state dict in our names, attention heads it was trained with)`` of an ``init_from``
    file: one of our checkpoints, or the authors' MS-Transformer / c2f weights (8 heads)."""
    from c2f.official import OFFICIAL_HEADS, load_official

    checkpoint_path = Path(path)
    if not checkpoint_path.is_file():
        raise C2FError(f"{checkpoint_path}: init_from checkpoint not found")
    try:
        raw = torch.load(checkpoint_path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise C2FError(f"{checkpoint_path}: not a readable checkpoint ({type(error).__name__})") from None
    if isinstance(raw, dict) and "model" in raw and ("model_config" in raw or "config" in raw):
        model_config = raw.get("model_config", raw.get("config"))
        return raw["model"], int(model_config.get("heads", 4))
    return load_official(raw).state_dict(), OFFICIAL_HEADS  # the authors' layout


def _initialise_from(model: nn.Module, state: dict, source: str) -> list[str]:
    """Copy every tensor of ``state`` whose name and shape fit (never centroids); the names left fresh."""
    own = model.state_dict()
    fitting = {k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape)
               and "centroids" not in k}
    if not fitting:
        raise C2FError(f"{source}: no tensor of this checkpoint fits the model")
    model.load_state_dict(fitting, strict=False)
    return sorted(set(own) - set(fitting))


def _starting_point_note(config: TrainConfig, preset_heads: int | None, init_heads: int | None) -> list[str]:
    """What a run starts from, when it matters: the lines to log before training."""
    lines = []
    if init_heads is not None and preset_heads != init_heads:
        lines.append(f"init_from {config.init_from} was trained with {init_heads} attention heads: the model is "
                     f"built with {init_heads} (not {preset_heads}), so that its attention weights mean what they did")
    if config.reproduces and not config.init_from:
        pretrained = config.model.get("pretrained_backbone", False)
        start = ("an ImageNet backbone without MS-Transformer: the paper's 'w/o init' row" if pretrained
                 else "random weights (no pretrained backbone, no init_from): no row of the paper")
        lines.append(f"warning: this recipe reproduces {config.reproduces} when started from a trained "
                     f"MS-Transformer (--set init_from=PATH); this run starts from {start}")
    return lines


def train(config: TrainConfig, data_root, labels_path, out_dir, val_labels_path=None,
          resume: bool = False, log=print, on_step=None) -> Path:
    """Train per ``config`` on the 'train' rows of ``labels_path``; returns ``out_dir / 'last.pt'``.

    ``on_step(step, terms)`` is called after every optimizer step (after the checkpoint of that
    step, if any), e.g. for live plots in a notebook.
    """
    from c2f.clustering import Centroids, fit_centroids
    from c2f.data.dataset import PoseDataset
    from c2f.data.labels import describe_dropped, read_labels
    from c2f.loss import C2FLoss
    from c2f.model import C2FMSTransformer, ModelConfig, model_from_checkpoint

    rank, world_size, local_rank = _distributed()
    device = _init_distributed(world_size, local_rank)
    is_main = rank == 0
    out_dir = Path(out_dir)
    last_path = out_dir / "last.pt"
    checkpoint = None
    if resume:
        if not last_path.is_file():
            raise C2FError(f"{last_path}: nothing to resume (no checkpoint in {out_dir})")
        checkpoint = read_checkpoint(last_path)
        saved = config_from_dict(checkpoint["config"], source=str(last_path))
        if config.to_dict() != saved.to_dict():
            changed = [k for k, v in config.to_dict().items() if saved.to_dict().get(k) != v]
            log(f"resuming with the checkpoint's settings; ignoring changed setting(s): {', '.join(changed)}")
        config = saved
    elif last_path.exists():
        raise C2FError(f"{last_path} exists: pass --resume to continue that run, or choose another --out")

    _seed_everything(config.seed, config.deterministic)
    labels = read_labels(labels_path, outliers="drop" if config.drop_outliers else "error")
    if labels.dropped_outliers and is_main:
        log(describe_dropped(labels))
    if not any(split == "train" for split in labels.split):
        raise C2FError(f"{labels_path}: no rows with split 'train'")
    train_labels = labels.select(split="train", scenes=config.scenes or None)

    model_values = dict(config.model)
    init_state = init_heads = preset_heads = None
    if config.init_from and checkpoint is None:
        init_state, init_heads = read_init_checkpoint(config.init_from)
        preset_heads = int(model_values.get("heads", ModelConfig.heads))
        model_values["heads"] = init_heads  # the head count is not in the weights' shapes: never guess it
    if checkpoint is None and is_main:
        for line in _starting_point_note(config, preset_heads, init_heads):
            log(line)
    if checkpoint is not None:
        scene_names = list(checkpoint["scene_names"])
        centroids = Centroids(scene_names, checkpoint["position_centroids"].numpy(),
                              checkpoint["orientation_centroids"].numpy())
        missing = sorted(set(train_labels.scene_names) - set(scene_names))
        if missing:
            raise C2FError(f"{labels_path}: scene(s) {', '.join(missing)} are not in the checkpoint's scenes {scene_names}")
    else:
        scene_names = train_labels.scene_names
        centroids = fit_centroids(train_labels, int(model_values.get("position_clusters", 0)),
                                  int(model_values.get("orientation_clusters", 0)), scene_names)
    model_values["num_scenes"] = len(scene_names)
    if checkpoint is not None:
        model = model_from_checkpoint(checkpoint, str(last_path))  # centroids are in its state dict
        model_config = model.config
    else:
        model_config = ModelConfig.from_dict(model_values)
        model = C2FMSTransformer(model_config)
        model.set_centroids(torch.as_tensor(centroids.position, dtype=torch.float32),
                            torch.as_tensor(centroids.orientation, dtype=torch.float32))
    if init_state is not None:
        not_initialised = _initialise_from(model, init_state, config.init_from)
        if is_main:
            log(f"initialised from {config.init_from}; {len(not_initialised)} tensor(s) keep their fresh values")
    frozen = _freeze(model, config.freeze)
    if is_main and frozen:
        log(f"froze {len(frozen)} parameter tensor(s) matching {config.freeze}")

    criterion = C2FLoss(config.s_x, config.s_q, learnable=config.learnable_loss_weights)
    module = TrainingModule(model, criterion).to(device)
    parameters = [p for p in module.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(parameters, lr=config.lr, betas=tuple(config.adam_betas),
                                 eps=config.adam_eps, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=max(1, config.lr_step), gamma=config.lr_gamma)

    dataset = PoseDataset(train_labels, data_root, train=config.augment, scene_names=scene_names,
                          centroids=centroids if (model_config.position_clusters or model_config.orientation_clusters) else None,
                          resize=config.resize, crop=config.crop, color_jitter=tuple(config.color_jitter))
    sampler = EpochSampler(train_labels.scene_ids(scene_names), config.batch_size, config.seed, rank,
                           world_size, config.equalize_scenes)
    steps_per_epoch = sampler.steps_per_epoch()
    if steps_per_epoch == 0:
        raise C2FError(f"{labels_path}: {len(train_labels)} training rows make no full batch of "
                       f"{config.batch_size} × {world_size} process(es); lower batch_size")

    start_epoch, step = 0, 0
    if checkpoint is not None:
        module.criterion.load_state_dict(checkpoint["loss"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        start_epoch, step = int(checkpoint["epoch"]), int(checkpoint["step"])
        _set_rng_state(checkpoint["rng"][rank] if isinstance(checkpoint["rng"], list) else checkpoint["rng"])

    trained = module
    if world_size > 1:
        trained = nn.parallel.DistributedDataParallel(module, device_ids=[local_rank] if device.type == "cuda" else None)

    metrics_path = out_dir / "metrics.jsonl"
    if is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        if checkpoint is not None and metrics_path.exists():
            # drop log lines written after the checkpoint we resume from, so no step is logged twice
            kept = [line for line in metrics_path.read_text().splitlines()
                    if line.strip() and json.loads(line).get("step", 0) <= step]
            metrics_path.write_text("".join(line + "\n" for line in kept))
        elif checkpoint is None:
            metrics_path.write_text("")
        (out_dir / "config.json").write_text(json.dumps({**config.to_dict(), "scene_names": scene_names}, indent=1) + "\n")

    total_steps = steps_per_epoch * config.epochs
    if config.max_steps:
        total_steps = min(total_steps, config.max_steps)

    def save(epoch_for_resume: int) -> None:
        rng = _rng_state()
        if world_size > 1:
            gathered = [None] * world_size
            torch.distributed.all_gather_object(gathered, rng)
            rng = gathered
        if not is_main:
            return
        save_atomic({
            "format": CHECKPOINT_FORMAT,
            "model": module.model.state_dict(), "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(), "loss": module.criterion.state_dict(),
            "epoch": epoch_for_resume, "step": step, "rng": rng,
            "config": config.to_dict(), "model_config": model_config.to_dict(), "scene_names": scene_names,
            "position_centroids": torch.as_tensor(centroids.position, dtype=torch.float32),
            "orientation_centroids": torch.as_tensor(centroids.orientation, dtype=torch.float32),
        }, last_path)

    progress = None
    if is_main and config.progress:
        from tqdm.auto import tqdm

        # at most two redraws a second: in a notebook every redraw is a widget message, and a
        # flood of them can overflow the kernel's output queue (nbval then loses the cell's end)
        progress = tqdm(total=total_steps, initial=step, desc="train", unit="step", dynamic_ncols=True,
                        mininterval=0.5)

    module.train()
    frozen_modules_to_eval(module)
    window_start, window_images = time.perf_counter(), 0
    epoch = start_epoch
    while step < total_steps and epoch < config.epochs:
        step_in_epoch = step - epoch * steps_per_epoch
        sampler.set_epoch(epoch, start_step=step_in_epoch)
        loader = torch.utils.data.DataLoader(SeededItems(dataset), batch_size=config.batch_size, sampler=sampler,
                                             num_workers=config.num_workers, drop_last=True,
                                             # a private generator: creating the iterator (at an epoch
                                             # start or at a resume) must not consume the global RNG,
                                             # whose state the checkpoint restores for dropout
                                             generator=torch.Generator().manual_seed(config.seed))
        for batch in loader:
            batch = {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
            _, terms = trained(batch)
            if not torch.isfinite(terms["total"]):
                raise C2FError(f"training diverged at step {step}: loss is {terms['total'].item()} "
                               f"({ {k: float(v.detach()) for k, v in terms.items()} }); lower lr")
            optimizer.zero_grad(set_to_none=True)
            terms["total"].backward()
            optimizer.step()
            step += 1
            window_images += config.batch_size * world_size
            if progress is not None:
                progress.update(1)
                progress.set_postfix(loss=f"{terms['total'].item():.3f}", epoch=epoch, refresh=False)
            if is_main and (step % max(1, config.log_every) == 0 or step == total_steps):
                elapsed = time.perf_counter() - window_start
                record = {"step": step, "epoch": epoch, **{k: float(v.detach()) for k, v in terms.items()},
                          "lr": optimizer.param_groups[0]["lr"], "images_per_s": window_images / max(elapsed, 1e-9)}
                with open(metrics_path, "a") as handle:
                    handle.write(json.dumps(record) + "\n")
                window_start, window_images = time.perf_counter(), 0
            end_of_epoch = step % steps_per_epoch == 0
            if end_of_epoch:
                scheduler.step()
            if end_of_epoch or step == total_steps or (config.checkpoint_every and step % config.checkpoint_every == 0):
                save(epoch + 1 if end_of_epoch else epoch)
            if on_step is not None:
                on_step(step, terms)
            if step >= total_steps:
                break
        if step % steps_per_epoch == 0:
            epoch += 1
            if (config.validate_every and val_labels_path and epoch % config.validate_every == 0 and is_main):
                from c2f.evaluate import evaluate_model

                module.eval()
                report = evaluate_model(module.model, data_root, val_labels_path, scene_names,
                                        resize=config.resize, crop=config.crop, progress=False)
                module.train()
                frozen_modules_to_eval(module)
                with open(metrics_path, "a") as handle:
                    handle.write(json.dumps({"step": step, "epoch": epoch - 1, "validation": report["average"],
                                             "scene_accuracy": report["scene_accuracy"]}) + "\n")
    if progress is not None:
        progress.close()
    if world_size > 1:
        torch.distributed.barrier()
    return last_path


def read_metrics(run_dir) -> list[dict]:
    """The JSON-lines metrics log of a run."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        raise C2FError(f"{path}: no metrics log")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def ensure_trained(preset: str = "tiny", seed: int = 0, overrides: list[str] | tuple = (), cache_root=None,
                   log=print, data_seed: int | None = None) -> Path:
    """A finished run of ``preset`` on its synthetic data, trained once and then reused.

    Notebooks call this so each one stands on its own: the first to need a model trains it (a
    few minutes for ``tiny``), the others load it. Runs are cached beside the rendered data,
    keyed by preset, seed and a hash of the overrides; an unfinished run is resumed.
    ``data_seed``: the seed of the rendered data (None: ``seed``), so repeated runs with other
    training seeds can share one data set.
    """
    import hashlib

    from c2f.data.synthetic import ensure_rendered

    log = log or (lambda *_: None)
    config = apply_overrides(load_preset(preset), [f"seed={seed}", *overrides])
    if not config.synthetic:
        raise C2FError(f"preset '{preset}' names no synthetic data set; train it with `python -m c2f train`")
    data_seed = seed if data_seed is None else int(data_seed)
    data = ensure_rendered(config.synthetic, seed=data_seed, cache_root=cache_root)
    key = hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()[:10]
    data_part = "" if data_seed == seed else f"-data{data_seed}"
    run = data.parent / "runs" / f"{preset}{data_part}-seed{seed}-{key}"
    last = run / "last.pt"
    if last.is_file():
        checkpoint = read_checkpoint(last)
        if checkpoint["epoch"] >= config.epochs or (config.max_steps and checkpoint["step"] >= config.max_steps):
            return last
        log(f"resuming the unfinished cached run {run.name}")
        return train(config, data, data / "train.csv", run, resume=True, log=log)
    log(f"training {preset} (seed {seed}) into the cache: {run.name}")
    return train(config, data, data / "train.csv", run, log=log)
