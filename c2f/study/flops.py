"""FLOP counts of a forward pass and of a training step, with torch's counter put right for
grouped convolutions (a multiply-add is 2 FLOPs).

``torch.utils.flop_counter`` counts the weight gradient of a grouped convolution as if the
convolution were dense: its formula for ``aten.convolution_backward`` ignores ``groups``, so a
depthwise convolution of C channels is counted C times (its weight gradient is a convolution of
the input with the output gradient whose channels it pairs all with all). EfficientNet's
depthwise convolutions make that most of a training step's count: on the tiny preset's step
(batch 16, 96 px) torch's counter says 51 GFLOP, 49 of them convolution backward, against a
forward pass of 1.8 GFLOP. Counted right (:func:`count_flops`), each gradient a convolution's
backward computes, of its input and of its weights, costs what its forward pass costs, and the
step is 4.4 GFLOP (the frozen stem and first blocks compute no gradients; ``python -m c2f bench
train`` prints both counts).
"""

from __future__ import annotations

import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode, conv_flop_count

aten = torch.ops.aten


def _conv_backward_flop(
    grad_out_shape,
    x_shape,
    w_shape,
    _bias,
    _stride,
    _padding,
    _dilation,
    transposed,
    _output_padding,
    _groups,
    output_mask,
    out_shape,
    **kwargs,
) -> int:
    """Each gradient that ``aten.convolution_backward`` computes (``output_mask``: input, weight)
    costs the forward convolution's FLOPs, grouped or not."""
    forward = conv_flop_count(x_shape, w_shape, grad_out_shape, transposed=transposed)
    return forward * (int(bool(output_mask[0])) + int(bool(output_mask[1])))


def count_flops(run, corrected: bool = True) -> int:
    """FLOPs of ``run()`` (a callable; backward passes in it count too). ``corrected``: grouped
    convolutions' backward as the module docstring says; False: torch's own count.

    The attention runs on PyTorch's math kernel while counting: FlopCounterMode has no formula for
    the CPU fused attention kernel and would silently leave its products out; the math kernel
    computes the same thing and is counted."""
    counter = FlopCounterMode(
        display=False, custom_mapping={aten.convolution_backward: _conv_backward_flop} if corrected else None
    )
    with sdpa_kernel(SDPBackend.MATH), counter:
        run()
    return int(counter.get_total_flops())


def forward_flops(model, images) -> int:
    """FLOPs of one forward pass, counted by torch's FlopCounterMode (a multiply-add is 2 FLOPs)."""
    requires_grad = [p.requires_grad for p in model.parameters()]
    model.requires_grad_(False)
    # autograd stays on: the counter's module tracker fails under no_grad / inference_mode
    try:
        return count_flops(lambda: model(images))
    finally:
        for parameter, flag in zip(model.parameters(), requires_grad, strict=True):
            parameter.requires_grad_(flag)
