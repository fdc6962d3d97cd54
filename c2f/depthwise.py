"""A depthwise convolution whose weight gradient is taken in strips three taps wide, on the CPU.

oneDNN's CPU kernel for the weight gradient of a depthwise convolution is fast for kernels up to
three taps wide and 2.5-3x slower for EfficientNet's 5x5 kernels (measured on 2 AVX2 cores:
16 x 672 x 6 x 6 maps, 2.2 ms against 0.8 ms; README, "Training on a CPU"). The gradient of tap
(i, j) only ever reads the input shifted by (i, j), so the 5x5 gradient is the gradient of a 5x3
kernel on the input's columns 0.., next to that of a 5x3 kernel on its columns 2..: two calls of
the fast kernel, their overlapping column written twice with the same sums.

Forward and input gradient are PyTorch's own. The weight gradient is the same sum in another
order: within 1e-5 of its largest value (``tests/test_depthwise.py``; measured up to 3e-6),
bit-identical on the smallest maps.
"""

import torch
from torch.nn import functional as F

#: the widest kernel oneDNN's fast depthwise weight-gradient kernel takes
FAST_KERNEL_WIDTH = 3


def depthwise_conv2d(x, weight, bias, stride, padding):
    """``F.conv2d(x, weight, bias, stride, padding, groups=channels)``, with the fast weight
    gradient where it pays: a CPU convolution wider than three taps whose weight trains, in
    float32 (under bf16 autocast PyTorch's own)."""
    groups = weight.shape[0]
    plain = x.device.type != "cpu" or weight.shape[-1] <= FAST_KERNEL_WIDTH or torch.is_autocast_enabled("cpu")
    if plain or not (torch.is_grad_enabled() and weight.requires_grad):
        return F.conv2d(x, weight, bias, stride, padding, 1, groups)
    output = _DepthwiseConv2d.apply(x, weight, tuple(stride), tuple(padding))
    return output if bias is None else output + bias.reshape(1, -1, 1, 1)


class _DepthwiseConv2d(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, stride, padding):
        ctx.save_for_backward(x, weight)
        ctx.stride, ctx.padding = stride, padding
        return F.conv2d(x, weight, None, stride, padding, 1, weight.shape[0])

    @staticmethod
    def backward(ctx, grad_output):
        x, weight = ctx.saved_tensors
        grad_input = grad_weight = None
        if ctx.needs_input_grad[0]:
            grad_input = torch.ops.aten.convolution_backward(
                grad_output,
                x,
                weight,
                None,
                ctx.stride,
                ctx.padding,
                (1, 1),
                False,
                (0, 0),
                weight.shape[0],
                (True, False, False),
            )[0]
        if ctx.needs_input_grad[1]:
            grad_weight = depthwise_weight_gradient(grad_output, x, weight.shape, ctx.stride, ctx.padding)
        return grad_input, grad_weight, None, None


def depthwise_weight_gradient(grad_output, x, weight_shape, stride, padding):
    """The gradient of a depthwise convolution's ``weight_shape`` (C, 1, kh, kw) weight, from
    the gradient of its output and its input ``x``: strips of ``FAST_KERNEL_WIDTH`` columns."""
    channels, _, height, width = weight_shape
    top, left = padding
    padded = F.pad(x, (left, left, top, top)) if top or left else x
    grad_weight = grad_output.new_empty(weight_shape)
    strip = grad_output.new_empty(channels, 1, height, FAST_KERNEL_WIDTH).contiguous(memory_format=torch.channels_last)
    span = (grad_output.shape[-1] - 1) * stride[1] + FAST_KERNEL_WIDTH  # input columns a strip reads
    starts = sorted({*range(0, width - FAST_KERNEL_WIDTH, FAST_KERNEL_WIDTH), width - FAST_KERNEL_WIDTH})
    for start in starts:
        columns = padded[:, :, :, start : start + span]
        grad_weight[..., start : start + FAST_KERNEL_WIDTH] = torch.ops.aten.convolution_backward(
            grad_output, columns, strip, None, stride, (0, 0), (1, 1), False, (0, 0), channels, (False, True, False)
        )[1]
    return grad_weight
