"""The 1x1 convolution as a matrix product over the pixels (c2f.pointwise) against F.conv2d."""

import pytest
import torch
from torch.nn import functional as F

from c2f.backbone import SamePaddingConv2d
from c2f.pointwise import pointwise_conv2d


def _maps(batch, channels, out_channels, size, seed):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, channels, size, size, generator=generator).contiguous(memory_format=torch.channels_last)
    weight = torch.randn(out_channels, channels, 1, 1, generator=generator) / channels**0.5
    bias = torch.randn(out_channels, generator=generator)
    grad = torch.randn(batch, out_channels, size, size, generator=generator)
    return x, weight, bias, grad.contiguous(memory_format=torch.channels_last)


@pytest.mark.parametrize(("channels", "out_channels", "size"), [(112, 672, 6), (240, 40, 12), (3, 5, 1), (8, 8, 7)])
@pytest.mark.parametrize("with_bias", [False, True])
def test_the_pixel_product_gives_the_convolutions_output_and_gradients_up_to_rounding(
    channels, out_channels, size, with_bias
):
    x, weight, bias, grad = _maps(4, channels, out_channels, size, seed=channels + size)
    bias = bias if with_bias else None
    leaves = [t.clone().requires_grad_() for t in (x, weight)] + ([bias.clone().requires_grad_()] if with_bias else [])
    native = [t.clone().requires_grad_() for t in (x, weight)] + ([bias.clone().requires_grad_()] if with_bias else [])
    output = pointwise_conv2d(*leaves[:2], leaves[2] if with_bias else None)
    assert output.grad_fn.name() == "PermuteBackward0"  # the product ran, not the convolution
    expected = F.conv2d(*native[:2], native[2] if with_bias else None)
    assert output.shape == expected.shape
    assert output.is_contiguous(memory_format=torch.channels_last)  # what the next BatchNorm reads
    torch.testing.assert_close(output, expected, rtol=1e-5, atol=1e-5)
    output.backward(grad)
    expected.backward(grad)
    for ours, theirs in zip(leaves, native, strict=True):
        scale = theirs.grad.abs().max()
        torch.testing.assert_close(ours.grad / scale, theirs.grad / scale, rtol=0, atol=1e-5)


def test_frozen_weights_no_grad_autocast_and_other_layouts_keep_the_convolution():
    x, weight, bias, _ = _maps(2, 16, 24, 5, seed=1)
    trained = weight.clone().requires_grad_()
    assert pointwise_conv2d(x, weight, bias).grad_fn is None  # frozen: F.conv2d, nothing to record
    with torch.no_grad():
        assert torch.equal(pointwise_conv2d(x, trained, bias), F.conv2d(x, trained, bias))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert pointwise_conv2d(x, trained, bias).grad_fn.name().startswith("Convolution")
    contiguous = x.contiguous()  # NCHW: the pixel view would need a copy
    assert pointwise_conv2d(contiguous, trained, bias).grad_fn.name().startswith("Convolution")


def test_same_padding_convolutions_of_one_by_one_take_the_product_and_wider_ones_do_not():
    x, _, _, _ = _maps(2, 16, 24, 6, seed=2)
    pointwise = SamePaddingConv2d(16, 24, 1)
    strided = SamePaddingConv2d(16, 24, 1, stride=2)
    wide = SamePaddingConv2d(16, 24, 3)
    assert pointwise(x).grad_fn.name() == "PermuteBackward0"
    torch.testing.assert_close(pointwise(x), F.conv2d(x, pointwise.weight), rtol=1e-5, atol=1e-5)
    assert strided(x).grad_fn.name().startswith("Convolution")
    assert wide(x).grad_fn.name().startswith("Convolution")
