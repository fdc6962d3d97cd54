"""Settings: the model's (:class:`ModelConfig`) and a training run's (:class:`TrainConfig`).

The defaults are the paper's (Sec. III-E, IV-A) where it gives a value: EfficientNet-B0, d = 256,
6+6 layers, 4 heads, feed-forward 256, dropout 0.1, 1024-wide heads; Adam (β 0.9 / 0.999,
ε 1e-10), lr 1e-4, batch 8. The rest are the authors' code, not the paper's text: weight decay
1e-4 (the paper names none), 224-pixel crops of 256-pixel images, and the step schedule's
γ = 0.1 every ``lr_step`` epochs, where the paper says the learning rate is halved ("reduce the
learning rate by half every 10 epochs", Sec. IV-A; ``--set lr_gamma=0.5``). A preset (``c2f/presets/NAME.json``)
stores only what differs from these defaults, so a reader sees at once what a recipe changes;
``--set FIELD=VALUE`` (:func:`apply_overrides`) changes any setting, ``model.FIELD`` (or a bare
model field name) a model setting. Unknown names are errors that say which names exist.

Deviations from the authors' configuration files: one typed config instead of a dict per data
set, and ``heads`` is a real setting (their ``nheads`` is never read, so their models ran 8).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from c2f.errors import C2FError, at

PRESET_DIR = Path(__file__).resolve().parent / "presets"
# Fields that describe a recipe in words and change nothing in what it trains.
PROSE_FIELDS = ("description", "reproduces")
# Fields that change how a run goes (speed, logs, files) and not its numbers: they may differ on resume.
RUNTIME_FIELDS = ("progress", "num_workers", "log_every", "checkpoint_every", "dist_timeout_s", "image_cache_mb")
# Training arithmetic: fp32; tf32 (CUDA's TF32 matrix units for fp32 work); bf16 (autocast, TF32 beside it).
TRAIN_PRECISIONS = ("fp32", "tf32", "bf16")
# Which held-out rows of --val labels a validation scores: "auto" is 'val' where the file has any, else 'test'.
VALIDATE_SPLITS = ("auto", "val", "test")


@dataclass
class ModelConfig:
    """Every setting that shapes a :class:`c2f.model.C2FMSTransformer` (and nothing about training).

    ``num_scenes`` 0 means "not known yet": training sets it from the labels. ``attention_dropout``
    None is the same as ``dropout``. ``pretrained_backbone``: False, True (Lite0's packaged ImageNet
    weights), or a weights path. The authors' 7-Scenes runs used Kx = 1, Kq = 2; Cambridge
    Kx = Kq = 4.
    """

    num_scenes: int = 0
    position_clusters: int = 0
    orientation_clusters: int = 0
    d_model: int = 256
    position_encoder_layers: int = 6
    position_decoder_layers: int = 6
    orientation_encoder_layers: int = 6
    orientation_decoder_layers: int = 6
    heads: int = 4
    feedforward: int = 256
    dropout: float = 0.1
    attention_dropout: float | None = None
    head_hidden: int = 1024
    backbone: str = "efficientnet-b0"
    pretrained_backbone: bool | str = False

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise a C2FError naming the field when a value cannot build a model."""
        source = "model config"
        positive = ("d_model", "heads", "feedforward", "head_hidden")
        non_negative = (
            "num_scenes",
            "position_clusters",
            "orientation_clusters",
            "position_encoder_layers",
            "position_decoder_layers",
            "orientation_encoder_layers",
            "orientation_decoder_layers",
        )
        for name in positive + non_negative:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise at(source, f"must be an integer, got {value!r}", field=name)
            if value < (1 if name in positive else 0):
                raise at(source, f"must be {'positive' if name in positive else '>= 0'}, got {value}", field=name)
        if self.d_model % 2:
            raise at(source, f"must be even (half for rows, half for columns), got {self.d_model}", field="d_model")
        if self.d_model % self.heads:
            raise at(source, f"d_model {self.d_model} is not divisible by {self.heads} heads", field="heads")
        for name in ("dropout", "attention_dropout"):
            value = getattr(self, name)
            if name == "attention_dropout" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value < 1.0:
                raise at(source, f"must be a number in [0, 1), got {value!r}", field=name)
        if not isinstance(self.pretrained_backbone, (bool, str)):
            raise at(
                source, f"must be true, false or a path, got {self.pretrained_backbone!r}", field="pretrained_backbone"
            )

    @classmethod
    def from_dict(cls, values, source=None) -> ModelConfig:
        """Build from a plain dict (a preset's ``model``, a checkpoint's ``model_config``); unknown
        keys are errors. ``source`` (e.g. the file the dict came from) starts every error message."""
        return _from_dict(cls, values, source or "model config", prefix=source)

    def to_dict(self) -> dict:
        """A plain dict of ints, floats, strings and bools (JSON- and ``weights_only``-safe)."""
        return asdict(self)


@dataclass
class TrainConfig:
    """Every setting of a training run; ``model`` is the :class:`ModelConfig`."""

    model: ModelConfig = field(default_factory=ModelConfig)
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
    num_workers: int = -1  # data-loading processes per training process; -1: c2f.train.default_workers
    # decoded, resized training images kept in memory (per loader process), in MB: the same
    # samples, decoded once instead of every epoch (0: decode every time)
    image_cache_mb: float = 2000
    # optimisation (Adam as the paper: beta 0.9/0.999, eps 1e-10; weight decay 1e-4 and gamma 0.1 as the authors' code)
    batch_size: int = 8  # the global batch: divided among the processes of a torchrun job
    precision: str = "fp32"  # TRAIN_PRECISIONS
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
    # initialisation and freezing. freeze: fnmatch patterns of the parameters that stay FIXED (ours);
    # the authors' freeze_exclude_phrase lists instead substrings of the names that stay trainable
    init_from: str = ""  # an MS-Transformer or c2f checkpoint, ours or the authors'
    freeze: list = field(default_factory=list)
    # bookkeeping
    seed: int = 0
    deterministic: bool = False
    log_every: int = 10
    checkpoint_every: int = 0  # also write last.pt every N steps (0: at the end of each epoch only)
    validate_every: int = 0  # epochs between validations on --val labels (0: never)
    validate_split: str = "auto"  # VALIDATE_SPLITS
    progress: bool = True
    dist_timeout_s: int = 1800  # torchrun: how long a process waits for the others in one collective

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise a C2FError naming the setting when a value cannot drive a run."""
        source = "training config"
        at_least = {
            "batch_size": 1,
            "epochs": 1,
            "lr_step": 1,
            "log_every": 1,
            "resize": 1,
            "crop": 1,
            "max_steps": 0,
            "num_workers": -1,
            "checkpoint_every": 0,
            "validate_every": 0,
            "dist_timeout_s": 1,
        }
        for name, low in at_least.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise at(source, f"must be an integer >= {low}, got {value!r}", field=name)
        for name in ("lr", "weight_decay", "adam_eps", "lr_gamma", "image_cache_mb"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
                raise at(source, f"must be a number >= 0, got {value!r}", field=name)
        if self.crop > self.resize:
            raise at(source, f"crop {self.crop} is larger than resize {self.resize}", field="crop")
        for name in ("scenes", "freeze"):
            value = getattr(self, name)
            if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
                raise at(source, f'must be a list of names, e.g. ["a", "b"], got {value!r}', field=name)
        for name, count, high in (("adam_betas", 2, 1.0), ("color_jitter", 4, math.inf)):
            value = getattr(self, name)
            numbers = isinstance(value, list) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
            )
            if not numbers or len(value) != count or not all(0 <= v < high for v in value):
                raise at(source, f"must be a list of {count} numbers in [0, {high:g}), got {value!r}", field=name)
        for name in ("init_from", "description", "synthetic", "reproduces"):
            if not isinstance(getattr(self, name), str):
                raise at(source, f"must be a string, got {getattr(self, name)!r}", field=name)
        for name, choices in (("precision", TRAIN_PRECISIONS), ("validate_split", VALIDATE_SPLITS)):
            if getattr(self, name) not in choices:
                raise at(source, f"must be one of {', '.join(choices)}, got {getattr(self, name)!r}", field=name)

    def to_dict(self) -> dict:
        return asdict(self)

    def settings_key(self) -> str:
        """A hash of what changes a training run's numbers (every field but ``PROSE_FIELDS`` and
        ``RUNTIME_FIELDS``): the cache of trained runs and the study's saved rows are keyed by it,
        so that mending a preset's description or loading with more workers retrains nothing."""
        ignored = PROSE_FIELDS + RUNTIME_FIELDS
        settings = {name: value for name, value in self.to_dict().items() if name not in ignored}
        return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()

    @classmethod
    def from_dict(cls, values, source: str = "config") -> TrainConfig:
        """Build from a plain dict (a preset file, a checkpoint's ``train_config``); the ``model``
        entry may be partial (the rest are ModelConfig defaults). Unknown names are errors."""
        values = dict(values) if isinstance(values, dict) else values
        if isinstance(values, dict) and isinstance(values.get("model", {}), dict):
            values["model"] = ModelConfig.from_dict(values.get("model", {}), source=f"{source}, model")
        return _from_dict(cls, values, source, prefix=source)


def _from_dict(cls, values, source: str, prefix: str | None):
    if not isinstance(values, dict):
        raise at(source, f"expected a mapping of settings, got {type(values).__name__}")
    known = {item.name for item in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise at(source, f"unknown setting(s) {unknown}; known: {sorted(known)}", field=unknown[0])
    try:
        return cls(**values)
    except C2FError as error:
        if prefix is None:
            raise
        raise C2FError(f"{prefix}: {error}") from None


def available_presets() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.json"))


def load_preset(name_or_path: str) -> TrainConfig:
    """A preset by name (``tiny``, ``7scenes``, ``cambridge``, ``all``, ``bench``) or a JSON file path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = PRESET_DIR / f"{name_or_path}.json"
        if not path.is_file():
            raise C2FError(
                f"unknown preset '{name_or_path}': choose one of {', '.join(available_presets())} or give a JSON file"
            )
    if not path.is_file():
        raise C2FError(f"{path}: preset file not found")
    try:
        values = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise C2FError(f"{path}: not valid JSON ({error})") from None
    return TrainConfig.from_dict(values, source=str(path))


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
    model_fields = {item.name for item in fields(ModelConfig)}
    train_fields = {item.name for item in fields(TrainConfig)} - {"model"}
    values = config.to_dict()
    for assignment in assignments or []:
        name, sep, text = assignment.partition("=")
        name = name.strip()
        if not sep or not name:
            raise C2FError(f"--set '{assignment}': expected FIELD=VALUE")
        target = values
        if name.startswith("model."):
            name, target = name[len("model.") :], values["model"]
            if name not in model_fields:
                raise C2FError(f"--set '{assignment}': unknown model setting '{name}'")
        elif name in model_fields and name not in train_fields:
            target = values["model"]
        elif name not in train_fields:
            raise C2FError(
                f"--set '{assignment}': unknown setting '{name}'; training settings: "
                f"{', '.join(sorted(train_fields))}; model settings: {', '.join(sorted(model_fields))}"
            )
        target[name] = _parse_value(text, target[name])
    return TrainConfig.from_dict(values, source="--set")
