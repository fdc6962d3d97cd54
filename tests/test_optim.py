"""The optimiser: make_optimizer's multi-tensor Adam takes the for-loop Adam's steps bit for bit."""

import torch

from c2f.config import load_preset
from c2f.engine.optim import make_optimizer


def test_the_multi_tensor_adam_takes_the_for_loop_adams_steps_exactly():
    config = load_preset("tiny")
    generator = torch.Generator().manual_seed(0)
    shapes = [(64, 32), (32,), (3, 3, 8, 1), (1,)]
    start = [torch.randn(shape, generator=generator) for shape in shapes]
    grads = [[torch.randn(shape, generator=generator) for shape in shapes] for _ in range(4)]
    ours = [torch.nn.Parameter(tensor.clone()) for tensor in start]
    loop = [torch.nn.Parameter(tensor.clone()) for tensor in start]
    module = torch.nn.Module()
    for index, parameter in enumerate(ours):
        module.register_parameter(f"p{index}", parameter)
    optimizer = make_optimizer([module], config)
    reference = torch.optim.Adam(
        loop, lr=config.lr, betas=tuple(config.adam_betas), eps=config.adam_eps, weight_decay=config.weight_decay,
        foreach=False,
    )  # fmt: skip
    assert optimizer.defaults["foreach"] is True
    for step_grads in grads:
        for mine, theirs, grad in zip(ours, loop, step_grads, strict=True):
            mine.grad, theirs.grad = grad.clone(), grad.clone()
        optimizer.step()
        reference.step()
    for mine, theirs in zip(ours, loop, strict=True):
        assert torch.equal(mine, theirs)
    assert not torch.equal(ours[0], start[0])  # it moved
