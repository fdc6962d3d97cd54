"""A trained model ready to run: one checkpoint read once, with everything inference needs.

:meth:`Predictor.from_checkpoint` reads one of our checkpoints (any version, through
:func:`c2f.checkpoint.read_checkpoint`), builds the model, optionally prepares it
(:func:`c2f.inference.prepare_for_inference`) and keeps the scene names, the test transform
(the training run's resize and crop, else the paper's 256 / 224) and the training ``scenes``
setting beside it. ``evaluate``, ``predict`` and ``export`` all start from one.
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


def unit_quaternion_pose(pose: torch.Tensor) -> torch.Tensor:
    """(B, 7) model poses as fp32 with the quaternion normalised (the model's is not unit length)."""
    pose = pose.float().clone()
    pose[:, 3:] = torch.nn.functional.normalize(pose[:, 3:], dim=1)
    return pose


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
        ``prepare_for_inference(model, dtype)``. ``device``: where the model goes (default CPU).
        """
        if isinstance(checkpoint, dict):
            source = "checkpoint"
            checkpoint = upgrade(checkpoint, source)
        else:
            source = str(checkpoint)
            checkpoint = read_checkpoint(checkpoint)
        model = model_from_checkpoint(checkpoint, source)
        if device is not None:
            model.to(device)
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
