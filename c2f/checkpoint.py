"""Checkpoints: one format, one reader (the only ``torch.load`` in c2f), one atomic writer.

A checkpoint is a dict of tensors, numbers, strings, lists and dicts, so it loads with
``torch.load(..., weights_only=True)`` and never unpickles code:

    format        FORMAT
    model         the model's state dict, centroids included (position_centroids S×Kx×3,
                  orientation_centroids S×Kq×4)
    clustering    the recipe of those centroids, "ours" or "authors" (c2f.clustering; absent: ours)
    model_config  the ModelConfig as a dict
    scene_names   scene index i is scene_names[i]
    train_config  the TrainConfig as a dict (training checkpoints only)
    resume        optimizer, scheduler, loss (s_x, s_q), epoch, step, rng (training checkpoints only)

Files of earlier versions (format 1 training checkpoints; model-only files without a format) are
upgraded when read; anything else is a clear error. The authors' ``.pth`` files are another
layout: :func:`c2f.official.load_official` reads them.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from c2f.errors import C2FError, at

FORMAT = 2
RESUME_KEYS = ("optimizer", "scheduler", "loss", "epoch", "step", "rng")


def load_file(path, what: str = "checkpoint", map_location="cpu"):
    """``torch.load(path, weights_only=True)``; a missing or unreadable file is a C2FError naming it."""
    path = Path(path)
    if not path.is_file():
        raise C2FError(f"{path}: {what} not found")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # a truncated zip, a pickle that is not weights-only, garbage
        first_line = str(error).splitlines()[0] if str(error) else ""
        raise C2FError(
            f"{path}: not a readable {what} (truncated, corrupt or not a torch file: "
            f"{type(error).__name__}: {first_line})"
        ) from None


def state_dict_in(loaded, source) -> dict:
    """The state dict in what a weights file held: the dict itself, or the one it holds under
    ``model`` or ``state_dict`` (our checkpoints, the usual training wrappers). Anything else is
    a C2FError naming ``source`` (and the key that is not a tensor)."""
    if isinstance(loaded, dict):
        for wrapper in ("model", "state_dict"):
            if isinstance(loaded.get(wrapper), dict):
                loaded = loaded[wrapper]
                break
    if not isinstance(loaded, dict) or not loaded:
        raise C2FError(f"{source}: expected a state dict (or a dict holding one under 'model' or 'state_dict')")
    for key, value in loaded.items():
        if not torch.is_tensor(value):
            raise at(source, f"expected a tensor, got {type(value).__name__} (not a state dict?)", field=key)
    return loaded


def save_atomic(obj, path) -> Path:
    """``torch.save`` to a temporary file beside ``path``, flush it to disk, then rename over ``path``:
    a run killed at any moment leaves the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(temporary, "wb") as handle:
        torch.save(obj, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path)
    return path


def make_checkpoint(
    model, scene_names=None, train_config: dict | None = None, resume: dict | None = None, **extra
) -> dict:
    """The checkpoint dict of ``model`` (a :class:`c2f.model.C2FMSTransformer`).

    ``scene_names`` defaults to ``scene_0``, ``scene_1``, ... placeholders; ``extra`` keys (e.g.
    where a converted file came from) are kept as they are.
    """
    num_scenes = model.config.num_scenes
    if scene_names is None:
        scene_names = [f"scene_{index}" for index in range(num_scenes)]
    scene_names = [str(name) for name in scene_names]
    if len(scene_names) != num_scenes:
        raise C2FError(f"scene_names: {len(scene_names)} names for a model of {num_scenes} scenes")
    model_config = model.config.to_dict()
    model_config["pretrained_backbone"] = False  # the weights are in the checkpoint
    checkpoint = {
        "format": FORMAT,
        # contiguous: a model trained channels-last saves the layout every reader expects
        "model": {key: value.detach().cpu().contiguous() for key, value in model.state_dict().items()},
        "model_config": model_config,
        "scene_names": scene_names,
        "clustering": getattr(model, "clustering", "ours"),
        **extra,
    }
    if train_config is not None:
        checkpoint["train_config"] = train_config
    if resume is not None:
        checkpoint["resume"] = resume
    return checkpoint


def read_checkpoint(path, map_location="cpu") -> dict:
    """Read one of our checkpoints, upgraded to the current format; a bad file is a C2FError."""
    checkpoint = load_file(path, "checkpoint", map_location)
    if not isinstance(checkpoint, dict):
        raise C2FError(f"{path}: expected a checkpoint dict, got {type(checkpoint).__name__}")
    return upgrade(checkpoint, path)


def upgrade(checkpoint: dict, source) -> dict:
    """A checkpoint dict of any of our versions, in the current format."""
    version = checkpoint.get("format", 0)
    if version not in (0, 1, FORMAT):
        raise at(
            source, f"checkpoint format {version} is newer than this c2f reads ({FORMAT}): update c2f", field="format"
        )
    if "model" not in checkpoint:
        raise at(source, "missing from the checkpoint (is this an authors' file? use load_official)", field="model")
    if version == FORMAT:
        for key in ("model_config", "scene_names"):
            if key not in checkpoint:
                raise at(source, "missing from the checkpoint", field=key)
        return checkpoint
    # format 1 (training) kept the TrainConfig under "config" and the resume state at the top
    # level; model-only files (format 0) kept the model settings under "model_config" or "config"
    legacy = dict(checkpoint)
    model_config = legacy.pop("model_config", None)
    config = legacy.pop("config", None)
    training = version == 1 or (model_config is not None and config is not None and config != model_config)
    if model_config is None:
        model_config = config
    if model_config is None:
        raise at(
            source, "missing from the checkpoint (is this an authors' file? use load_official)", field="model_config"
        )
    for key in ("position_centroids", "orientation_centroids", "format"):
        legacy.pop(key, None)  # the centroids are in the state dict too
    if "scene_names" not in legacy:
        raise at(source, "missing from the checkpoint", field="scene_names")
    upgraded = {
        "format": FORMAT,
        "model": legacy.pop("model"),
        "model_config": model_config,
        "scene_names": list(legacy.pop("scene_names")),
    }
    if training:
        upgraded["train_config"] = config
        if all(key in legacy for key in RESUME_KEYS):
            upgraded["resume"] = {key: legacy.pop(key) for key in RESUME_KEYS}
    upgraded.update(legacy)
    return upgraded
