"""Starting a run from trained weights (``init_from``): ours or the authors' checkpoints.

The paper's c2f rows start from a trained MS-Transformer. :func:`read_init_checkpoint` reads
such a file in our parameter names and scene order, :func:`initialise_from` copies what fits
into a fresh model, and :func:`starting_point_note` says what a run starts from when it matters.
"""

from __future__ import annotations

from torch import nn

from c2f.checkpoint import load_file, upgrade
from c2f.config import TrainConfig
from c2f.errors import C2FError
from c2f.official import OFFICIAL_HEADS, official_state_dict

SCENE_QUERIES = ("position_scene_queries.weight", "orientation_scene_queries.weight")


def read_init_checkpoint(path: str, scene_names: list[str]) -> tuple[dict, int]:
    """``(state dict in our names and in the order of ``scene_names``, attention heads it was
    trained with)`` of an ``init_from`` file: one of our checkpoints, or the authors'
    MS-Transformer / c2f weights (8 heads; their scene order, the sorted names, is assumed)."""
    raw = load_file(path, "init_from checkpoint")
    if not (isinstance(raw, dict) and "model" in raw and ("model_config" in raw or "config" in raw)):
        return official_state_dict(raw, source=path)[1], OFFICIAL_HEADS  # the authors' layout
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


def initialise_from(model: nn.Module, state: dict, source: str) -> list[str]:
    """Copy every tensor of ``state`` whose name and shape fit (never centroids); the names left fresh."""
    own = model.state_dict()
    fitting = {
        k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape) and "centroids" not in k
    }
    if not fitting:
        raise C2FError(f"{source}: no tensor of this checkpoint fits the model")
    model.load_state_dict(fitting, strict=False)
    return sorted(set(own) - set(fitting))


def starting_point_note(config: TrainConfig, preset_heads: int, init_heads: int | None) -> list[str]:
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
