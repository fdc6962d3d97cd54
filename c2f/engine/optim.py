"""Freezing and the optimiser, one way for training, the baselines and the benchmarks.

``freeze`` lists fnmatch patterns of the parameter names that stop training (our setting; the
authors' ``freeze: true`` with ``freeze_exclude_phrase`` works the other way round: a list of
substrings, and every parameter whose name holds none of them is frozen). As in the authors'
code, a part whose parameters are all frozen runs in eval mode, so its BatchNorm statistics stay
fixed and its dropout is off. Adam with the paper's β and ε and the authors' weight decay (the
paper names none), and a step schedule that multiplies the learning rate by ``lr_gamma`` every ``lr_step`` epochs
(or steps, for the per-scene baselines).
"""

from __future__ import annotations

import fnmatch

import torch
from torch import nn

from c2f.errors import C2FError


def freeze(model: nn.Module, patterns) -> list[str]:
    """``requires_grad = False`` on the parameters matching ``patterns``; their names. A pattern
    that matches no parameter is an error (a typo would otherwise train everything)."""
    patterns = list(patterns)
    names = [name for name, _ in model.named_parameters()]
    for pattern in patterns:
        if not any(fnmatch.fnmatch(name, pattern) for name in names):
            raise C2FError(
                f"freeze pattern '{pattern}' matches no parameter of {type(model).__name__} "
                f"(names look like '{names[0]}')"
            )
    frozen = []
    for name, parameter in model.named_parameters():
        if any(fnmatch.fnmatch(name, pattern) for pattern in patterns):
            parameter.requires_grad_(False)
            frozen.append(name)
    return frozen


def frozen_modules_to_eval(model: nn.Module) -> list[str]:
    """Put every module whose parameters are all frozen into eval mode; their names.

    Call it after every ``model.train()``: a frozen part keeps its BatchNorm statistics and runs
    without dropout.
    """
    names = []
    for name, module in model.named_modules():
        parameters = list(module.parameters())
        if parameters and not any(p.requires_grad for p in parameters) and module.training:
            module.eval()  # recursive: its children follow
            names.append(name)
    return names


def make_optimizer(modules, config) -> torch.optim.Adam:
    """Adam over the trainable parameters of ``modules`` (the model and the loss, whose s_x and
    s_q learn too) with ``config``'s lr, betas, eps and weight decay.

    ``fused``: one kernel for the whole update of all tensors instead of a Python loop over the
    tensors (torch's default on the CPU) or one multi-tensor kernel per operation (``foreach``,
    its default on CUDA). On the tiny model's ~260 tensors the CPU step took 15.7 ms as a loop,
    8.3 ms foreach (bit for bit the loop's numbers) and 3.3 ms fused (one thread), which rounds
    differently: within a few float32 ulps of the loop's steps (tested)."""
    parameters = [p for module in modules for p in module.parameters() if p.requires_grad]
    return torch.optim.Adam(
        parameters,
        lr=config.lr,
        betas=tuple(config.adam_betas),
        eps=config.adam_eps,
        weight_decay=config.weight_decay,
        fused=True,
    )


def make_scheduler(optimizer, step: int, gamma: float) -> torch.optim.lr_scheduler.StepLR:
    """×``gamma`` every ``step`` calls of ``scheduler.step()``."""
    return torch.optim.lr_scheduler.StepLR(optimizer, step_size=max(1, int(step)), gamma=gamma)
