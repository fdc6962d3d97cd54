"""Deployment runtimes: one trained model compiled for PyTorch, ONNX Runtime or OpenVINO.

:func:`compile_model` returns a :class:`CompiledModel`: a callable that takes a float32
(B, 3, H, W) tensor or array and returns the model's outputs as CPU tensors: ``pose`` (B, 7,
the quaternion not normalised, as the model), ``scene`` (B,), ``scene_log_probs`` and, for a
branch with clusters, ``position_cluster`` / ``orientation_cluster`` and their log-probabilities.

========== ============================== ============================== ===============================
runtime    fp32                           bf16                           int8
========== ============================== ============================== ===============================
torch      ``prepare_for_inference``      ``prepare_for_inference(bf16)`` not offered
onnxruntime our ONNX export               not offered                    not offered
openvino   our ONNX export, f32 hint      bf16 hint (native bf16 only)   NNCF post-training quantisation
========== ============================== ============================== ===============================

Why the combinations that are not offered are not: PyTorch's eager int8 path
(``torch.ao.quantization``) is deprecated in favour of torchao, which has no CPU kernels for this
model's attention; ONNX Runtime's CPU provider has no bf16 kernels for most of this graph's
operators, and its own int8 tools would be a second quantiser beside NNCF; OpenVINO on a CPU
without native bf16 (AVX512-BF16 or AMX) silently runs f32 under a bf16 hint, so asking for it
there is an error rather than a mislabelled timing.

OpenVINO reads *our ONNX export* (:func:`c2f.deploy.export.export_onnx`) rather than converting the
PyTorch model itself (``openvino.convert_model``): one graph serves both runtimes, the arg-max
scene and cluster selection is already inside it, and its outputs are checked against PyTorch in
one place. Its precision is always set explicitly: on CPUs with native bf16 OpenVINO would
otherwise run bf16 when fp32 was asked for.

int8 (OpenVINO): NNCF's post-training quantisation with the transformer-aware model type and
the mixed preset (symmetric weights, asymmetric activations), calibrated on ``calibration``
images (drawn from the *training* images). What is quantised is the Transformers: the encoders,
decoders and input projections, where most of the FLOPs are. What stays float
(``INT8_FLOAT_SCOPES``):

- the scene and cluster classifiers, the regression heads and the centroid look-up and sums
  after them: a sliver of the compute, and where 8-bit rounding would move the pose by metres
  (a flipped arg-max) or centimetres (a rounded residual);
- the EfficientNet backbone: measured on the trained tiny model, quantising it too moved the
  median position 5× more (18.6 cm against 3.4 cm) for no speed on a CPU without int8 dot-product
  instructions (VNNI/AMX): its depthwise convolutions are memory-bound.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np
import torch

from c2f.deploy import PRECISIONS, RUNTIMES
from c2f.deploy.export import export_onnx
from c2f.deploy.inference import prepare_for_inference
from c2f.engine.devices import bf16_supported
from c2f.errors import C2FError, require

# Why a runtime does not offer a precision (checked before anything is built).
NOT_OFFERED = {
    ("torch", "int8"): "PyTorch's eager int8 (torch.ao.quantization) is deprecated and has no CPU kernels "
    "for this model's attention; use --runtime openvino --precision int8 (NNCF)",
    ("onnxruntime", "bf16"): "ONNX Runtime's CPU provider has no bf16 kernels for most of this graph; "
    "use --runtime openvino --precision bf16 or --runtime torch --precision bf16",
    ("onnxruntime", "int8"): "int8 is offered through OpenVINO (NNCF post-training quantisation); "
    "use --runtime openvino --precision int8",
}
# Name patterns (regular expressions over the exported graph's node names) of the parts that stay
# float under int8 (module docstring): the backbone, the classifiers, the heads, and every
# operation of the model's own forward outside its submodules (``/model/<op>``: the arg-max
# selection, the centroid look-up and the centroid + residual sums; the token reshapes there have
# nothing to quantise).
INT8_FLOAT_SCOPES = (
    r".*backbone.*",
    r".*scene_classifier.*",
    r".*cluster_classifier.*",
    r".*position_head.*",
    r".*orientation_head.*",
    r"/model/[^/]+$",
)
CALIBRATION_IMAGES = 64
LOG_PROBS = ("scene_log_probs", "position_cluster_log_probs", "orientation_cluster_log_probs")


class CompiledModel:
    """A model compiled for one runtime and precision (build it with :func:`compile_model`).

    Call it on a float32 (B, 3, H, W) tensor or array (H = W = ``image_size``); it returns a dict
    of CPU tensors (module docstring). It is a runner, not a model: the model's settings and
    centroids stay with the model it was compiled from (:class:`c2f.predictor.Predictor` keeps
    both). ``device``: where it computes (the CPU, except the torch runtime of a model on a GPU).
    The exported graphs take the image alone; only the torch runtime also takes the model's
    ground-truth arguments (the authors' protocol).
    """

    def __init__(self, run, runtime: str, precision: str, image_size: int, threads, graph=None, device="cpu"):
        self._run = run
        self._temporary = None  # the temporary folder holding ``graph``, kept as long as this lives
        self.runtime, self.precision, self.image_size, self.threads = runtime, precision, image_size, threads
        self.device = torch.device(device)
        self.graph = graph  # the ONNX file the runtime read (None for torch)

    def __repr__(self) -> str:
        return f"CompiledModel(runtime={self.runtime!r}, precision={self.precision!r}, image_size={self.image_size})"

    def __call__(self, images, **ground_truth) -> dict:
        given = {name: value for name, value in ground_truth.items() if value is not None}
        if given and self.runtime != "torch":
            raise C2FError(
                f"the {self.runtime} runtime takes the image alone, not {', '.join(sorted(given))}: the "
                "authors' protocol (true scene and clusters given to the model) needs --runtime torch"
            )
        if isinstance(images, np.ndarray):
            images = torch.from_numpy(images)
        images = images.detach().to(self.device, torch.float32).contiguous()
        # an exported graph is traced at one side; the torch runtime takes any (as the model)
        side_fixed = self.runtime != "torch"
        if (
            images.ndim != 4
            or images.shape[1] != 3
            or (side_fixed and tuple(images.shape[2:]) != (self.image_size,) * 2)
        ):
            raise C2FError(
                f"expected images of shape (B, 3, {self.image_size}, {self.image_size}) for this compiled "
                f"model, got {tuple(images.shape)} (compile again with image_size= for another side)"
            )
        outputs = self._run(images, **given) if given else self._run(images)
        outputs = {
            name: value.cpu() if torch.is_tensor(value) else torch.as_tensor(np.asarray(value))
            for name, value in outputs.items()
        }
        for branch in ("position", "orientation"):
            log_probs = outputs.get(f"{branch}_cluster_log_probs")
            if log_probs is not None and f"{branch}_cluster" not in outputs:
                outputs[f"{branch}_cluster"] = log_probs.argmax(dim=1)
        return outputs


def check_combination(runtime: str, precision: str) -> None:
    """A clear error for an unknown runtime or precision, or one that the runtime does not offer."""
    if runtime not in RUNTIMES:
        raise C2FError(f"unknown runtime '{runtime}': choose one of {', '.join(RUNTIMES)}")
    if precision not in PRECISIONS:
        raise C2FError(f"unknown precision '{precision}': choose one of {', '.join(PRECISIONS)}")
    if (runtime, precision) in NOT_OFFERED:
        raise C2FError(f"{runtime} does not offer {precision}: {NOT_OFFERED[runtime, precision]}")
    if (runtime, precision) == ("openvino", "bf16") and not bf16_supported("cpu"):
        raise C2FError(
            "openvino does not offer bf16 on this CPU: it has no native bf16 (AVX512-BF16 or AMX), and "
            "OpenVINO would silently run f32; use --precision fp32 or int8"
        )


def compile_model(
    model,
    runtime: str = "torch",
    precision: str = "fp32",
    threads: int | None = None,
    image_size: int = 224,
    calibration=None,
    work_dir=None,
) -> CompiledModel:
    """``model`` (a :class:`~c2f.model.C2FMSTransformer`, not prepared) for ``runtime`` in ``precision``.

    ``threads``: the runtime's intra-op threads (None: the runtime's default). ``image_size``:
    the square side the ONNX graph is traced at (its positional tables are sliced to the
    feature grid; torch accepts any side). ``calibration``: int8 only, float32 (N, 3, H, W)
    training images (``CALIBRATION_IMAGES`` are plenty; see :func:`calibration_images`).
    ``work_dir``: where the ONNX file goes (default: a temporary folder kept as long as the
    compiled model lives).
    """
    check_combination(runtime, precision)
    if precision == "int8" and calibration is None:
        raise C2FError("int8 needs calibration images (training images, e.g. c2f.deploy.runtime.calibration_images)")
    model = model.eval()
    if runtime == "torch":
        return _compile_torch(model, precision, threads, image_size)
    temporary = None
    if work_dir is None:
        temporary = tempfile.TemporaryDirectory(prefix="c2f-runtime-")
        work_dir = temporary.name
    onnx_path = export_onnx(model, Path(work_dir) / "model.onnx", image_size=image_size)
    if runtime == "onnxruntime":
        compiled = _compile_onnxruntime(onnx_path, model, threads, image_size)
    else:
        compiled = _compile_openvino(onnx_path, model, precision, threads, image_size, calibration)
    compiled._temporary = temporary  # the folder lives as long as the compiled model
    return compiled


def _compile_torch(model, precision, threads, image_size) -> CompiledModel:
    prepared = prepare_for_inference(model, torch.bfloat16 if precision == "bf16" else torch.float32)

    def run(images, **ground_truth):
        previous = torch.get_num_threads()
        if threads:
            torch.set_num_threads(threads)
        try:
            with torch.inference_mode():
                outputs = prepared(images, **ground_truth)
        finally:
            torch.set_num_threads(previous)
        keep = ("pose", "scene", "position_cluster", "orientation_cluster", *LOG_PROBS)
        return {
            name: outputs[name].float() if outputs[name].is_floating_point() else outputs[name]
            for name in keep
            if name in outputs and outputs[name].numel()
        }

    return CompiledModel(run, "torch", precision, image_size, threads, device=next(model.parameters()).device)


def _compile_onnxruntime(onnx_path, model, threads, image_size) -> CompiledModel:
    onnxruntime = require("onnxruntime", "the onnxruntime runtime")
    options = onnxruntime.SessionOptions()
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
    session = onnxruntime.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
    names = [output.name for output in session.get_outputs()]
    input_name = session.get_inputs()[0].name

    def run(images):
        return dict(zip(names, session.run(names, {input_name: images.numpy()}), strict=True))

    return CompiledModel(run, "onnxruntime", "fp32", image_size, threads, graph=onnx_path)


def _compile_openvino(onnx_path, model, precision, threads, image_size, calibration) -> CompiledModel:
    openvino = require("openvino", "the openvino runtime")
    core = openvino.Core()
    graph = core.read_model(str(onnx_path))
    if precision == "int8":
        graph = quantize_int8(graph, calibration)
    settings = {
        "PERFORMANCE_HINT": "LATENCY",
        # int8 runs its quantised operations in int8 and the rest (the float heads) in f32
        "INFERENCE_PRECISION_HINT": "bf16" if precision == "bf16" else "f32",
    }
    if threads:
        settings["INFERENCE_NUM_THREADS"] = int(threads)
    compiled = core.compile_model(graph, "CPU", settings)
    names = [output.get_any_name() for output in compiled.outputs]
    request = compiled.create_infer_request()

    def run(images):
        results = request.infer({0: images.numpy()})
        return {name: np.array(results[output]) for name, output in zip(names, compiled.outputs, strict=True)}

    return CompiledModel(run, "openvino", precision, image_size, threads, graph=onnx_path)


def quantize_int8(graph, calibration):
    """NNCF post-training int8 of an OpenVINO model's Transformers (module docstring)."""
    nncf = require("nncf", "int8 quantisation")
    images = np.ascontiguousarray(np.asarray(calibration, dtype=np.float32))
    if images.ndim != 4 or len(images) == 0:
        raise C2FError(f"calibration images must be a non-empty (N, 3, H, W) array, got shape {images.shape}")
    dataset = nncf.Dataset([images[i : i + 1] for i in range(len(images))])
    nncf.set_log_level(logging.WARNING)  # it logs every operation it leaves float
    return nncf.quantize(
        graph,
        dataset,
        preset=nncf.QuantizationPreset.MIXED,
        model_type=nncf.ModelType.TRANSFORMER,
        subset_size=len(images),
        ignored_scope=nncf.IgnoredScope(patterns=list(INT8_FLOAT_SCOPES), validate=False),
    )


def calibration_images(dataset, count: int = CALIBRATION_IMAGES) -> torch.Tensor:
    """``count`` images spread evenly over a :class:`~c2f.data.dataset.PoseDataset` of training
    rows (built with ``train=False``: calibration sees the test-time transform)."""
    if len(dataset) == 0:
        raise C2FError("no calibration images: the training rows are empty")
    picks = np.unique(np.linspace(0, len(dataset) - 1, min(count, len(dataset))).round().astype(int))
    return torch.stack([dataset[int(i)]["image"] for i in picks])


def export_openvino(onnx_path, out_dir, calibration=None) -> Path:
    """Write the OpenVINO IR (``model.xml`` + ``model.bin``) of an exported ONNX graph to
    ``out_dir``; with ``calibration`` images, the NNCF int8 model (heads float). Weights are kept
    fp32 (no fp16 compression); bf16 is a compile-time hint of OpenVINO, not a property of the IR.
    Returns the ``.xml`` path."""
    openvino = require("openvino", "OpenVINO export")
    graph = openvino.Core().read_model(str(onnx_path))
    if calibration is not None:
        graph = quantize_int8(graph, calibration)
    out = Path(out_dir) / "model.xml"
    out.parent.mkdir(parents=True, exist_ok=True)
    openvino.save_model(graph, str(out), compress_to_fp16=False)
    return out
