"""A trained model ready to run: one checkpoint read once, and the one way to choose how it runs.

:meth:`Predictor.from_checkpoint` reads one of our checkpoints (any version, through
:func:`c2f.checkpoint.read_checkpoint`), builds the model and chooses its runner:

========== ================================================================= ===================
runtime    what runs                                                         precisions
========== ================================================================= ===================
eager      the model as trained (the default; any device)                    fp32
torch      :func:`c2f.deploy.inference.prepare_for_inference`: BatchNorm     fp32, bf16
           folded, channels-last, bf16 Transformers (any device)
onnxruntime our ONNX export (:mod:`c2f.deploy.runtime`; the CPU)             fp32
openvino   our ONNX export (the CPU)                                         fp32, bf16, int8
========== ================================================================= ===================

The Predictor is the one object between a user and the model. It keeps the model itself
(``model``: its settings, centroids and clustering, never imitated by a runner), the runner
(``runner``: None for eager), the scene names, the test transform (the training run's resize
and crop, else the paper's 256 / 224), the training ``scenes`` setting and the device its inputs
go to. ``evaluate``, ``predict`` and ``export`` all start from one.
"""

from __future__ import annotations

from pathlib import Path

import torch

from c2f.checkpoint import read_checkpoint, upgrade
from c2f.data.dataset import PoseDataset, PoseTransform, read_rgb
from c2f.data.labels import Labels, read_labels
from c2f.deploy import PRECISIONS, RUNTIMES
from c2f.deploy.runtime import calibration_images, compile_model
from c2f.engine.devices import resolve_device
from c2f.errors import C2FError
from c2f.model import model_from_checkpoint, unit_quaternion_pose

DEFAULT_RESIZE, DEFAULT_CROP = 256, 224
PREDICTOR_RUNTIMES = ("eager", *RUNTIMES)


class Predictor:
    """A trained model and how it runs (module docstring). Build it with :meth:`from_checkpoint`.

    ``predictor(images, **ground_truth)`` returns the model's outputs dict (the ground-truth
    arguments of :meth:`c2f.model.C2FMSTransformer.forward` only for eager and torch);
    :meth:`predict` normalises the pose's quaternion; :meth:`predict_files` reads image files."""

    def __init__(
        self,
        model,
        scene_names,
        transform: PoseTransform,
        scenes=(),
        checkpoint: dict | None = None,
        runner=None,
        runtime: str = "eager",
        precision: str = "fp32",
    ):
        self.model = model.eval()
        self.scene_names = list(scene_names)
        self.transform = transform
        self.scenes = list(scenes)
        self.checkpoint = checkpoint
        self.runner = runner
        self.runtime, self.precision = runtime, precision
        self.source = "checkpoint"  # the file it was read from, for reports

    @classmethod
    def from_checkpoint(
        cls, checkpoint, runtime: str = "eager", precision: str = "fp32", calibration=None, device=None
    ) -> Predictor:
        """``checkpoint``: a checkpoint file (read once) or an already-read checkpoint dict.

        ``runtime`` / ``precision``: the module docstring's table. ``calibration`` (int8 only): a
        tensor of preprocessed training images, or a (data root, labels file or table) pair whose
        ``train`` rows give them (:meth:`calibration_images`). ``device``: where the model runs:
        None keeps it on the CPU, where export and the compiled runtimes need it; ``auto``,
        ``cpu``, ``cuda`` or ``cuda:N`` as :func:`c2f.engine.devices.resolve_device`
        (onnxruntime and openvino run on the CPU only).
        """
        _check_choice(runtime, precision, calibration)
        device = runtime_device(runtime, device)  # a bad one before any reading
        if isinstance(checkpoint, dict):
            source = "checkpoint"
            checkpoint = upgrade(checkpoint, source)
        else:
            source = str(checkpoint)
            checkpoint = read_checkpoint(checkpoint)
        model = model_from_checkpoint(checkpoint, source).to(device)
        _refuse_missing_centroids(model, source)
        # Converted and model-only files have no training settings: the paper's sizes.
        train_config = checkpoint.get("train_config") or {}
        transform = PoseTransform(
            False, train_config.get("resize", DEFAULT_RESIZE), train_config.get("crop", DEFAULT_CROP)
        )
        predictor = cls(model, checkpoint["scene_names"], transform, train_config.get("scenes") or (), checkpoint)
        if runtime != "eager":
            if isinstance(calibration, tuple):
                calibration = predictor.calibration_images(*calibration)
            predictor.runner = compile_model(
                model, runtime, precision, image_size=transform.crop, calibration=calibration
            )
        predictor.runtime, predictor.precision, predictor.source = runtime, precision, source
        return predictor

    @property
    def device(self) -> torch.device:
        """Where the inputs go: the runner's device, else the model's."""
        return next(self.model.parameters()).device if self.runner is None else self.runner.device

    def __call__(self, images: torch.Tensor, **ground_truth) -> dict:
        images = images.to(self.device)
        given = {name: value.to(self.device) for name, value in ground_truth.items() if value is not None}
        with torch.inference_mode():
            return (self.runner or self.model)(images, **given)

    def predict(self, images: torch.Tensor) -> dict:
        """A batch of preprocessed images (B, 3, crop, crop) -> the model's outputs dict, with
        ``pose`` fp32 and its quaternion normalised."""
        outputs = self(images)
        outputs["pose"] = unit_quaternion_pose(outputs["pose"])
        return outputs

    def predict_files(self, image_paths, batch_size: int = 16) -> list[dict]:
        """Scene and pose of image files, from the image alone: one dict per image
        (``image``, ``scene`` name, ``t`` [x, y, z], ``q`` [w, x, y, z] unit length)."""
        results = []
        for start in range(0, len(image_paths), batch_size):
            chunk = [Path(path) for path in image_paths[start : start + batch_size]]
            outputs = self.predict(torch.stack([self.transform(self._read(path)) for path in chunk]))
            for path, pose, scene in zip(chunk, outputs["pose"].tolist(), outputs["scene"].tolist(), strict=True):
                results.append({"image": str(path), "scene": self.scene_names[scene], "t": pose[:3], "q": pose[3:]})
        return results

    def calibration_images(self, data_root, labels) -> torch.Tensor:
        """int8 calibration images: :data:`c2f.deploy.runtime.CALIBRATION_IMAGES` of the ``train``
        rows of ``labels`` (a file or table), spread evenly, under this model's test transform."""
        table = labels if isinstance(labels, Labels) else read_labels(labels)
        if "train" not in table.split:
            raise C2FError(f"{table.source}: no 'train' rows to calibrate int8 on (calibration uses training images)")
        dataset = PoseDataset(
            table.select(split="train"),
            data_root,
            train=False,
            scene_names=self.scene_names,
            resize=self.transform.resize,
            crop=self.transform.crop,
        )
        return calibration_images(dataset)

    @staticmethod
    def _read(path: Path):
        image = read_rgb(path)
        if image is None:
            raise C2FError(f"{path}: missing or not a readable image")
        return image


def _check_choice(runtime: str, precision: str, calibration) -> None:
    if runtime not in PREDICTOR_RUNTIMES:
        raise C2FError(f"unknown runtime '{runtime}': choose one of {', '.join(PREDICTOR_RUNTIMES)}")
    if precision not in PRECISIONS:
        raise C2FError(f"unknown precision '{precision}': choose one of {', '.join(PRECISIONS)}")
    if runtime == "eager" and precision != "fp32":
        raise C2FError(f"the eager runtime is the model as trained, in fp32: for {precision} choose a runtime (torch)")
    if precision == "int8" and calibration is None:
        raise C2FError("int8 needs calibration images: --calibration TRAIN.csv (training images to calibrate on)")


def runtime_device(runtime: str, device) -> torch.device:
    """Where the model goes: :func:`resolve_device`'s choice (None: the CPU), except that
    onnxruntime and openvino compile for the CPU only, so with them ``auto`` is the CPU."""
    if runtime in ("eager", "torch"):
        return torch.device("cpu") if device is None else resolve_device(device)
    if device is None or device == "auto":
        return torch.device("cpu")
    device = resolve_device(device)
    if device.type != "cpu":
        raise C2FError(
            f"--runtime {runtime} runs on the CPU only (c2f.deploy.runtime compiles for the CPU): use --device cpu, "
            f"or --runtime eager / torch to run the PyTorch model on {device}"
        )
    return device


def _refuse_missing_centroids(model, source) -> None:
    """A c2f model whose centroids are all zero (an authors' file converted without labels by an
    older c2f) would return residuals as poses: refuse it with the way out."""
    for name in ("position_centroids", "orientation_centroids"):
        centroids = getattr(model, name)
        if centroids.numel() and not bool(centroids.any()):
            raise C2FError(
                f"{source}: {name} are all zero (an authors' checkpoint converted without its labels?): "
                "convert the authors' file again with convert-official --labels TRAIN.csv"
            )
