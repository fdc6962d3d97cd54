"""ONNX export of the inference model, and the checks that the exported graph still computes it.

What is exported is the eval-mode forward pass with no ground truth given: the image goes in,
the arg-max scene and clusters are selected inside the graph, and out come

- ``pose`` (B, 7): [x, y, z, qw, qx, qy, qz], the quaternion *not* normalised (as the model);
- ``scene`` (B,) int64: the selected (arg-max) scene id;
- ``scene_log_probs`` (B, S);
- ``position_cluster_log_probs`` (B, Kx) and ``orientation_cluster_log_probs`` (B, Kq), only
  for a branch that has clusters (an empty B×0 output helps no one and some runtimes dislike it).

The batch dimension is dynamic: nothing in the forward pass depends on the batch size except
through shapes the tracer records symbolically. The image side is fixed at export time, because
the positional encoding is sliced to the feature-map grid while tracing (a different side would
need a different slice; export again for another size).

The exporter is torch's TorchScript-based one (``dynamo=False``): it needs only ``onnx``, and it
handles this model at opset 17 (LayerNorm and ``scaled_dot_product_attention`` have direct
lowerings there). ``onnxruntime`` is needed only to run or check the exported file.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from c2f.errors import C2FError, require

INPUT_NAME = "images"


class _InferenceOutputs(nn.Module):
    """Wraps the model so that the traced graph returns a fixed tuple instead of a dict."""

    def __init__(self, model):
        super().__init__()
        self.model = model
        self.names = ["pose", "scene", "scene_log_probs"]
        if model.config.position_clusters:
            self.names.append("position_cluster_log_probs")
        if model.config.orientation_clusters:
            self.names.append("orientation_cluster_log_probs")

    def forward(self, images):
        outputs = self.model(images)
        return tuple(outputs[name] for name in self.names)


def export_onnx(model: nn.Module, onnx_path, image_size: int = 224, opset: int = 17) -> Path:
    """Write the eval-mode inference graph of ``model`` to ``onnx_path``; returns the path.

    ``image_size``: the square image side the graph is traced at (a checkpoint's is its test
    crop, :attr:`c2f.predictor.Predictor.transform`). The model's own training/eval mode is
    restored afterwards.
    """
    onnx = require("onnx", "ONNX export")
    onnx_path = Path(onnx_path)
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = _InferenceOutputs(model)
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    example = torch.zeros(2, 3, image_size, image_size, device=device)
    dynamic_axes = {INPUT_NAME: {0: "batch"}, **{name: {0: "batch"} for name in wrapper.names}}
    try:
        # The tracer warns about every Python-side shape computation (same-padding sizes, the
        # positional-table bound): those are exactly the values fixed by the image side, above.
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            # Chosen on purpose (see the module docstring), and the indices of the advanced
            # indexing it mentions are arg-max ids, never negative.
            warnings.filterwarnings("ignore", "You are using the legacy TorchScript", DeprecationWarning)
            warnings.filterwarnings("ignore", "The feature will be removed", DeprecationWarning)
            warnings.filterwarnings("ignore", "Exporting aten::index operator", UserWarning)
            torch.onnx.export(
                wrapper,
                (example,),
                str(onnx_path),
                input_names=[INPUT_NAME],
                output_names=wrapper.names,
                dynamic_axes=dynamic_axes,
                opset_version=opset,
                dynamo=False,
            )
    finally:
        model.train(was_training)
    onnx.checker.check_model(str(onnx_path))
    return onnx_path


def onnx_predict(onnx_path, images) -> dict:
    """Run an exported graph with onnxruntime on the CPU: (B, 3, H, W) float32 -> dict of arrays."""
    onnxruntime = require("onnxruntime", "running an ONNX model")
    onnx_path = Path(onnx_path)
    if not onnx_path.is_file():
        raise C2FError(f"{onnx_path}: ONNX file not found")
    try:
        session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    except Exception as error:
        raise C2FError(
            f"{onnx_path}: not a loadable ONNX model ({type(error).__name__}: "
            f"{str(error).splitlines()[0] if str(error) else ''})"
        ) from None
    if isinstance(images, torch.Tensor):
        images = images.detach().cpu().numpy()
    images = np.ascontiguousarray(images, dtype=np.float32)
    names = [output.name for output in session.get_outputs()]
    return dict(zip(names, session.run(names, {INPUT_NAME: images}), strict=True))


def check_onnx(model, onnx_path, images) -> float:
    """Largest absolute difference between PyTorch's and onnxruntime's ``pose`` for ``images``."""
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            expected = model(images)["pose"].float().cpu().numpy()
    finally:
        model.train(was_training)
    exported = onnx_predict(onnx_path, images)["pose"]
    return float(np.max(np.abs(expected - exported)))
