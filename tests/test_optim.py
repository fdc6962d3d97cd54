"""The optimiser: make_optimizer's fused Adam takes the for-loop Adam's steps, up to float rounding."""

import torch

from c2f.config import load_preset
from c2f.engine.optim import make_optimizer


def test_the_fused_adam_takes_the_for_loop_adams_steps_up_to_rounding():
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
    assert optimizer.defaults["fused"] is True
    for step_grads in grads:
        for mine, theirs, grad in zip(ours, loop, step_grads, strict=True):
            mine.grad, theirs.grad = grad.clone(), grad.clone()
        optimizer.step()
        reference.step()
    for mine, theirs in zip(ours, loop, strict=True):
        # four steps of lr 2e-3 from values of order 1: a few float32 ulps apart at most
        torch.testing.assert_close(
            mine, theirs, rtol=0, atol=4 * torch.finfo(torch.float32).eps * theirs.abs().max().item()
        )
    assert not torch.equal(ours[0], start[0])  # it moved
