"""A trained model ready to run: one checkpoint read once, with everything inference needs.

:meth:`Predictor.from_checkpoint` reads one of our checkpoints (any version, through
:func:`c2f.checkpoint.read_checkpoint`), builds the model, optionally prepares it
(:func:`c2f.inference.prepare_for_inference`) and keeps the scene names, the test transform
(the training run's resize and crop, else the paper's 256 / 224) and the training ``scenes``
setting beside it. ``evaluate``, ``predict`` and ``export`` all start from one.

Devices: :func:`resolve_device` turns ``auto`` / ``cpu`` / ``cuda`` / ``cuda:N`` into a
``torch.device`` (``auto``: CUDA when ``torch.cuda.is_available()``, else the CPU), and a device
this machine does not have into a one-line error. :func:`synchronize` waits for a CUDA device's
queued work, so that a clock read after it measures the computation, not its launch.
"""

from __future__ import annotations

from pathlib import Path

import torch

from c2f.checkpoint import read_checkpoint, upgrade
from c2f.data.dataset import PoseTransform, read_rgb
from c2f.errors import C2FError
from c2f.inference import prepare_for_inference
from c2f.model import model_from_checkpoint

DEFAULT_RESIZE, DEFAULT_CROP = 256, 224
DEVICES = "auto, cpu, cuda or cuda:N"


def resolve_device(device="auto") -> torch.device:
    """``device`` (a name or a ``torch.device``; ``auto`` or None: CUDA when available, else the
    CPU) as a ``torch.device``; a bad name or a device this machine lacks is a C2FError.

    ``cuda`` gets the current CUDA device's index, so that reports name the GPU that ran."""
    if device is None or device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError):
        raise C2FError(f"unknown device '{device}': choose {DEVICES}") from None
    if device.type == "cpu":
        return torch.device("cpu")
    if device.type != "cuda":
        raise C2FError(f"device '{device}' is not supported: choose {DEVICES}")
    if not torch.cuda.is_available():
        raise C2FError(f"device '{device}': CUDA is not available on this machine; use --device cpu (or auto)")
    index = torch.cuda.current_device() if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise C2FError(f"device '{device}': this machine has {torch.cuda.device_count()} CUDA device(s)")
    return torch.device("cuda", index)


def synchronize(device) -> None:
    """Wait until ``device`` has finished its queued work (CUDA runs asynchronously; the CPU
    needs no wait): call it before reading a clock that times GPU work."""
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def unit_quaternion_pose(pose: torch.Tensor) -> torch.Tensor:
    """(B, 7) model poses as fp32 with the quaternion normalised (the model's is not unit length)."""
    pose = pose.float().clone()
    pose[:, 3:] = torch.nn.functional.normalize(pose[:, 3:], dim=1)
    return pose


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


class Predictor:
    """A model in eval mode (a :class:`c2f.inference.PreparedModel` when a dtype was asked for, a
    :class:`c2f.runtime.CompiledModel` from :func:`c2f.evaluate.load_predictor`) and
    what goes with it: ``scene_names`` (index i is ``scene_names[i]``), ``transform`` (the test
    :class:`~c2f.data.dataset.PoseTransform`), ``scenes`` (the scenes the run was trained on;
    empty: every scene) and ``checkpoint`` (the checkpoint dict, current format)."""

    def __init__(self, model, scene_names, transform: PoseTransform, scenes=(), checkpoint: dict | None = None):
        self.model = model
        self.scene_names = list(scene_names)
        self.transform = transform
        self.scenes = list(scenes)
        self.checkpoint = checkpoint

    @classmethod
    def from_checkpoint(cls, checkpoint, dtype=None, device=None) -> Predictor:
        """``checkpoint``: a checkpoint file (read once) or an already-read checkpoint dict.

        ``dtype``: None runs the model as loaded; torch.float32 or torch.bfloat16 run
        ``prepare_for_inference(model, dtype)``. ``device``: where the model goes: None (the
        default) keeps it on the CPU, where export and the compiled runtimes (:mod:`c2f.runtime`)
        need it; ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` as :func:`resolve_device`.
        """
        device = torch.device("cpu") if device is None else resolve_device(device)  # a bad one before any reading
        if isinstance(checkpoint, dict):
            source = "checkpoint"
            checkpoint = upgrade(checkpoint, source)
        else:
            source = str(checkpoint)
            checkpoint = read_checkpoint(checkpoint)
        model = model_from_checkpoint(checkpoint, source).to(device)
        _refuse_missing_centroids(model, source)
        if dtype is not None:
            model = prepare_for_inference(model, dtype)
        # Converted and model-only files have no training settings: the paper's sizes.
        train_config = checkpoint.get("train_config") or {}
        transform = PoseTransform(
            False, train_config.get("resize", DEFAULT_RESIZE), train_config.get("crop", DEFAULT_CROP)
        )
        return cls(model, checkpoint["scene_names"], transform, train_config.get("scenes") or (), checkpoint)

    @property
    def device(self) -> torch.device:
        # a compiled model (c2f.runtime) names its device; a module's is its parameters'
        return getattr(self.model, "device", None) or next(self.model.parameters()).device

    @torch.inference_mode()
    def predict(self, images: torch.Tensor) -> dict:
        """A batch of preprocessed images (B, 3, crop, crop) -> the model's outputs dict, with
        ``pose`` fp32 and its quaternion normalised."""
        outputs = self.model(images.to(self.device))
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

    @staticmethod
    def _read(path: Path):
        image = read_rgb(path)
        if image is None:
            raise C2FError(f"{path}: missing or not a readable image")
        return image
