"""The depthwise convolution with the weight gradient in strips (c2f.depthwise) against PyTorch's."""

import pytest
import torch
from torch.nn import functional as F

from c2f.depthwise import _DepthwiseConv2d, depthwise_conv2d, depthwise_weight_gradient


def _native(x, weight, stride, padding):
    x = x.detach().clone().requires_grad_()
    weight = weight.detach().clone().requires_grad_()
    return F.conv2d(x, weight, None, stride, padding, 1, weight.shape[0]), x, weight


@pytest.mark.parametrize(
    ("kernel", "stride", "padding", "size"),
    [(5, 1, 2, 6), (5, 1, 2, 12), (5, 2, 0, 27), (5, 2, 0, 28), (7, 1, 3, 9), (5, 1, 2, (7, 10)), (4, 1, 0, 8)],
)
def test_strips_give_pytorchs_output_input_gradient_and_weight_gradient_up_to_rounding(kernel, stride, padding, size):
    generator = torch.Generator().manual_seed(kernel * 100 + stride * 10 + padding)
    height, width = size if isinstance(size, tuple) else (size, size)
    x = torch.randn(3, 24, height, width, generator=generator).contiguous(memory_format=torch.channels_last)
    weight = torch.randn(24, 1, kernel, kernel, generator=generator).contiguous(memory_format=torch.channels_last)
    x.requires_grad_()
    weight.requires_grad_()
    output = depthwise_conv2d(x, weight, None, (stride, stride), (padding, padding))
    assert output.grad_fn.name().startswith(_DepthwiseConv2d.__name__)  # the strips ran
    expected, x_native, weight_native = _native(x, weight, (stride, stride), (padding, padding))
    assert torch.equal(output, expected)  # the forward is PyTorch's own
    upstream = torch.randn(expected.shape, generator=generator)
    output.backward(upstream)
    expected.backward(upstream)
    assert torch.equal(x.grad, x_native.grad)  # and so is the input gradient
    # the weight gradient: the same sums in another order (measured: 0 to 3e-6 of the largest)
    scale = weight_native.grad.abs().max().item()
    torch.testing.assert_close(weight.grad, weight_native.grad, rtol=0, atol=1e-5 * scale)


def test_every_tap_of_the_weight_gradient_is_written_once_the_strips_overlap():
    # a 5-wide kernel: strips at columns 0-2 and 2-4; a gradient that is one on a single output
    # pixel reads the input window under it, so every tap is that window's value
    x = torch.arange(1.0, 1 + 9 * 9).reshape(1, 1, 9, 9).contiguous(memory_format=torch.channels_last)
    grad_output = torch.zeros(1, 1, 5, 5)
    grad_output[0, 0, 1, 2] = 1.0
    gradient = depthwise_weight_gradient(grad_output, x, (1, 1, 5, 5), (1, 1), (0, 0))
    torch.testing.assert_close(gradient[0, 0], x[0, 0, 1:6, 2:7], rtol=0, atol=0)


def test_plain_convolution_where_the_strips_do_not_pay_or_no_weight_gradient_is_taken():
    x = torch.randn(2, 8, 6, 6, requires_grad=True)
    narrow = torch.randn(8, 1, 3, 3, requires_grad=True)
    wide = torch.randn(8, 1, 5, 5, requires_grad=True)
    assert "Convolution" in depthwise_conv2d(x, narrow, None, (1, 1), (1, 1)).grad_fn.name()
    assert "Convolution" in depthwise_conv2d(x, wide.detach(), None, (1, 1), (2, 2)).grad_fn.name()
    with torch.no_grad():
        assert depthwise_conv2d(x, wide, None, (1, 1), (2, 2)).grad_fn is None
    with torch.autocast("cpu", dtype=torch.bfloat16):  # bf16 training: PyTorch's own kernels
        assert "Convolution" in depthwise_conv2d(x, wide, None, (1, 1), (2, 2)).grad_fn.name()
    bias = torch.randn(8)
    with_bias = depthwise_conv2d(x, wide, bias, (1, 1), (2, 2))
    torch.testing.assert_close(with_bias, F.conv2d(x, wide, bias, 1, 2, 1, 8), rtol=0, atol=1e-5)
