"""A 1x1 convolution as one matrix product over the pixels, for training on the CPU.

On a channels-last map (N, C, H, W) the C values of each pixel lie next to each other, so a 1x1
convolution is ``(N·H·W, C) @ (C, C_out)``: ``F.linear`` on the (N, H, W, C) view of the same
memory, no copy, and its output viewed back is channels-last again. Forward and backward through
these matrix products beat oneDNN's 1x1 convolution on Lite0's trained blocks (maps of 6×6 and
12×12, a batch of 16; README, "Training on a CPU"), mostly by a smaller cost a call. The sums are
the same in another order: within float rounding of ``F.conv2d`` (``tests/test_pointwise.py``).

Frozen layers, inference, bf16 autocast and other devices keep ``F.conv2d``: without a weight
gradient the products gain nothing (forward alone: 0.9-1.4x the convolution's time).
"""

import torch
from torch.nn import functional as F


def pointwise_conv2d(x, weight, bias=None):
    """``F.conv2d(x, weight, bias)`` for a (C_out, C, 1, 1) weight; as ``F.linear`` on the pixels
    of a channels-last CPU map when the weight trains (module docstring)."""
    fast = (
        x.device.type == "cpu"
        and torch.is_grad_enabled()
        and weight.requires_grad
        and x.dim() == 4
        and x.is_contiguous(memory_format=torch.channels_last)
        and not torch.is_autocast_enabled("cpu")
    )
    if not fast:
        return F.conv2d(x, weight, bias)
    pixels = x.permute(0, 2, 3, 1)  # (N, H, W, C): the channels-last memory as it lies
    return F.linear(pixels, weight.flatten(1), bias).permute(0, 3, 1, 2)
