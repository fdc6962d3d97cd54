"""Fast inference: ``prepare_for_inference`` rearranges a trained model to run faster, same results.

It returns a :class:`PreparedModel`: an eval-mode copy of the model with

- BatchNorm folded into the convolution before it (eval-mode BatchNorm is a fixed per-channel
  affine map: ``bn(conv(x)) = conv'(x)`` with ``w' = w·γ/σ``, ``b' = (b - μ)·γ/σ + β``);
- the backbone and the input projections in channels-last memory, the layout oneDNN's
  convolutions run in natively, which also makes the (B, h·w, d) token view of the maps free;
- with ``dtype=torch.bfloat16``: the input projections, positional tables and Transformers
  stored in bf16 once (no per-call weight casts) and run under bf16 autocast, which keeps
  LayerNorm, softmax and the residual stream in fp32. The scene and cluster classifiers, the
  heads and the centroid sums stay fp32: they are cheap, and the arg-max decisions and the
  metre-scale ``centroid + residual`` are where reduced precision would show in the pose.

The copy holds that dtype policy; the model class has no switches. ``torch.compile`` and an
unfused attention were tried and are not used (README, "Speed"). The prepared model is for
inference only: folded BatchNorm has no running statistics to update, so ``train()`` raises.
"""

from __future__ import annotations

import contextlib
import copy

import torch
from torch import nn

from c2f.backbone import fold_backbone_batch_norms
from c2f.model import C2FMSTransformer

# Parts of C2FMSTransformer stored in the reduced dtype; everything else stays fp32. (The scene
# queries stay fp32: the decoders' residual stream starts as zeros shaped like them, and the
# encoders' takes their dtype; they are S×d numbers, nothing to gain.)
REDUCED_PRECISION_PARTS = (
    "positional_encoding",
    "position_input_proj",
    "orientation_input_proj",
    "position_transformer",
    "orientation_transformer",
)
SUPPORTED_DTYPES = (torch.float32, torch.bfloat16)


class PreparedModel(nn.Module):
    """A prepared copy of a :class:`~c2f.model.C2FMSTransformer` and the dtypes it runs in.

    ``forward`` takes the model's arguments and returns its outputs dict, composing the model's
    stages: channels-last images -> backbone (under autocast to ``backbone_dtype`` when set) ->
    :meth:`~c2f.model.C2FMSTransformer.embed` (under autocast to ``dtype`` when it is not fp32)
    -> embeddings cast to the heads' dtype -> :meth:`~c2f.model.C2FMSTransformer.select_and_regress`.
    Build it with :func:`prepare_for_inference`, not directly.
    """

    def __init__(self, model: C2FMSTransformer, dtype, channels_last: bool, backbone_dtype):
        super().__init__()
        self.model = model
        self.dtype = dtype
        self.channels_last = channels_last
        self.backbone_dtype = backbone_dtype
        self.eval()

    def train(self, mode: bool = True):
        if mode:
            raise RuntimeError(
                "this model was prepared for inference (BatchNorm folded into the convolutions): "
                "train the original model instead"
            )
        return super().train(False)

    def forward(
        self,
        images,
        scene=None,
        position_cluster=None,
        orientation_cluster=None,
        return_attention=False,
        centroid_scene=None,
    ):
        model, device = self.model, images.device
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        with _autocast(device, self.backbone_dtype):
            endpoints = model.backbone(images)
        with _autocast(device, None if self.dtype == torch.float32 else self.dtype):
            embeddings = model.embed(endpoints, return_attention)
        head_dtype = model.scene_classifier.weight.dtype
        embeddings.update(
            position=embeddings["position"].to(head_dtype), orientation=embeddings["orientation"].to(head_dtype)
        )
        return model.select_and_regress(embeddings, scene, position_cluster, orientation_cluster, centroid_scene)


def _autocast(device, dtype):
    """Autocast to ``dtype``; when None, nothing (not a disabled autocast, which would switch off
    a caller's own autocast)."""
    return contextlib.nullcontext() if dtype is None else torch.autocast(device.type, dtype=dtype)


def prepare_for_inference(
    model: C2FMSTransformer, dtype=torch.float32, channels_last: bool = True, backbone_dtype=None
) -> PreparedModel:
    """A :class:`PreparedModel` copy of ``model`` (see the module docstring); ``model`` is not touched.

    ``dtype``: torch.float32 (the same results up to rounding) or torch.bfloat16 (faster where
    the device has bf16 matrix units, see :func:`bf16_supported`; the pose moves by what
    ``c2f.study.bench.pose_difference`` reports). ``backbone_dtype``: None (fp32) or torch.bfloat16,
    only together with ``dtype`` bf16. On a CPU a bf16 backbone is no faster (its depthwise
    convolutions are memory-bound) and moves the pose more, so it is off by default; on GPUs it
    pays.
    """
    if backbone_dtype == torch.float32:
        backbone_dtype = None
    for name, value in (("dtype", dtype), ("backbone_dtype", backbone_dtype or torch.float32)):
        if value not in SUPPORTED_DTYPES:
            raise ValueError(f"{name} must be one of {SUPPORTED_DTYPES}, got {value}")
    if backbone_dtype is not None and dtype == torch.float32:
        raise ValueError(
            "a reduced-precision backbone needs dtype=torch.bfloat16 too: fp32 Transformers would "
            "receive bf16 feature maps"
        )
    if isinstance(model, PreparedModel):
        raise ValueError("this model is already prepared for inference; prepare the original model")
    prepared = copy.deepcopy(model).eval()
    fold_backbone_batch_norms(prepared.backbone)
    if channels_last:
        for name in ("backbone", "position_input_proj", "orientation_input_proj"):
            getattr(prepared, name).to(memory_format=torch.channels_last)
    if dtype != torch.float32:
        for name in REDUCED_PRECISION_PARTS:
            getattr(prepared, name).to(dtype)
        for module in prepared.modules():
            if isinstance(module, nn.LayerNorm):
                module.float()  # normalises the fp32 residual stream (CPU layer_norm wants matching dtypes)
    if backbone_dtype is not None:
        prepared.backbone.to(backbone_dtype)
    prepared.requires_grad_(False)
    return PreparedModel(prepared, dtype, channels_last, backbone_dtype)
