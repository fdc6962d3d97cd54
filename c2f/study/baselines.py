"""Baselines the paper measures c2f-MS-Transformer against, small enough to read in one go.

**Single-scene APR in the PoseNet manner** (Kendall et al., 2015): a CNN, global average
pooling, an MLP that regresses the 7-d pose; one model per scene, trained with the same
learned-weight pose loss as c2f (:class:`c2f.loss.C2FLoss`: a one-scene model has a single,
certain scene class, so its classification terms are exactly 0). Deviations from PoseNet, each
to make the baseline no weaker than it needs to be: the backbone is the same pretrained
EfficientNet-Lite0 trunk the study's Transformers use (PoseNet: GoogLeNet), pooled at the
stride-16 endpoint; the MLP is c2f's regression head (Linear, GELU, Linear); and the head
regresses the pose *relative to the training mean pose* of its scene (a fixed offset, as c2f
with one cluster per scene), because a 70 m courtyard's coordinates are far from where an
untrained head starts.

**Image retrieval** (the baseline of Sattler et al., 2019, "Understanding the limitations of
CNN-based absolute camera pose regression"): describe every image by one global vector, find the
training images nearest to the query and take their pose. Two variants, as theirs: the pose of
the nearest image (``nearest``), and an interpolation of the poses of the k nearest images of
the nearest image's scene (``interpolated``; averaging positions across scenes means nothing).
Our interpolation weights each pose by its inverse descriptor distance; Sattler et al.
interpolate differently (from a linear combination of the retrieved images' descriptors), so
take this as the same idea, not their exact formula. Quaternions are put on one hemisphere
before averaging (``q`` and ``-q`` are one rotation) and renormalised. The descriptor is the
pooled 1280-d feature of the pretrained Lite0 ImageNet classifier, L2-normalised (Sattler et
al. use DenseVLAD; a pretrained CNN's pooled feature is the off-the-shelf choice that needs no
extra training or download here).
The database holds every scene's training images, so retrieval also tells the scene.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from c2f.backbone import build_backbone, build_classifier
from c2f.config import TrainConfig
from c2f.data.sampling import EpochSampler, SeededItems
from c2f.engine.optim import freeze, frozen_modules_to_eval, make_optimizer, make_scheduler
from c2f.geometry import align_hemisphere
from c2f.loss import C2FLoss
from c2f.model import POSITION_ENDPOINT, RegressionHead


class PoseNetAPR(nn.Module):
    """Backbone -> global average pool -> MLP -> pose (B, 7) = mean pose + regressed offset.

    The offset starts at zero (zero-initialised output layer), so an untrained model predicts
    its scene's mean pose for every image: the error a trained one has to beat.

    Returns the outputs dict keys :class:`c2f.loss.C2FLoss` and ``c2f.evaluate`` read: ``pose``,
    ``scene_log_probs`` (B, 1) of zeros and ``scene`` (B,) of zeros (one scene), empty cluster
    log-probs.
    """

    def __init__(self, backbone: str = "efficientnet-lite0", pretrained=True, hidden: int = 1024):
        super().__init__()
        self.backbone = build_backbone(backbone, pretrained=pretrained, endpoints=(POSITION_ENDPOINT,))
        self.head = RegressionHead(self.backbone.endpoint_channels[POSITION_ENDPOINT], hidden, 7)
        # Start exactly at the mean pose: the output layer learns first, then the rest.
        nn.init.zeros_(self.head.output.weight)
        nn.init.zeros_(self.head.output.bias)
        self.register_buffer("mean_pose", torch.tensor([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))

    def set_mean_pose(self, poses) -> None:
        """Centre on the training poses (N, 7): mean position, and the renormalised mean of the
        quaternions put on one hemisphere (``c2f.geometry.align_hemisphere``)."""
        poses = np.asarray(poses, dtype=np.float64)
        quaternions = align_hemisphere(poses[:, 3:])
        mean_q = quaternions.mean(axis=0)
        mean = np.concatenate([poses[:, :3].mean(axis=0), mean_q / np.linalg.norm(mean_q)])
        self.mean_pose.copy_(torch.as_tensor(mean, dtype=torch.float32))

    def forward(self, images):
        features = self.backbone(images)[POSITION_ENDPOINT].mean(dim=(2, 3))
        pose = self.mean_pose + self.head(features)
        batch = images.shape[0]
        return {
            "pose": pose,
            "scene_log_probs": pose.new_zeros(batch, 1),
            "scene": torch.zeros(batch, dtype=torch.long, device=pose.device),
            "position_cluster_log_probs": pose.new_zeros(batch, 0),
            "orientation_cluster_log_probs": pose.new_zeros(batch, 0),
        }


def train_apr(
    model: PoseNetAPR, dataset, config: TrainConfig, steps: int, seed: int = 0, lr_step: int | None = None, log=None
) -> list[float]:
    """Train ``model`` on a one-scene :class:`c2f.data.dataset.PoseDataset` for ``steps`` Adam
    steps with ``config``'s batch size, optimiser, loss weights and frozen parameters; returns the
    losses. The learning rate is multiplied by ``config.lr_gamma`` every ``lr_step`` *steps*
    (None: after three quarters of them), as c2f.train's schedule does every ``lr_step`` epochs.

    Sample order and augmentation come from ``seed`` alone, through the same sampler as
    ``c2f.train`` (so a baseline and a Transformer with the same seed see comparable draws).
    """
    torch.manual_seed(seed)
    model.set_mean_pose(dataset.poses)
    freeze(model, config.freeze)
    criterion = C2FLoss(config.s_x, config.s_q)
    optimizer = make_optimizer([model, criterion], config)
    scheduler = make_scheduler(optimizer, lr_step if lr_step is not None else max(1, steps * 3 // 4), config.lr_gamma)
    sampler = EpochSampler(np.zeros(len(dataset), dtype=np.int64), config.batch_size, seed)
    if sampler.steps_per_epoch() == 0:
        raise ValueError(f"{len(dataset)} training images make no full batch of {config.batch_size}")
    loader = torch.utils.data.DataLoader(SeededItems(dataset), batch_size=config.batch_size, sampler=sampler)
    model.train()
    frozen_modules_to_eval(model)
    losses, epoch = [], 0
    while len(losses) < steps:
        sampler.set_epoch(epoch)
        for batch in loader:
            outputs = model(batch["image"])
            pose = batch["pose"].clone()
            # targets on the mean quaternion's hemisphere, as c2f's on their centroid's
            away_from_mean = (pose[:, 3:] @ model.mean_pose[3:]) < 0
            pose[away_from_mean, 3:] = -pose[away_from_mean, 3:]
            loss = criterion(outputs, pose, torch.zeros_like(batch["scene"]))["total"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            losses.append(float(loss.detach()))
            if log and len(losses) % 50 == 0:
                log(f"  step {len(losses)}/{steps}: loss {np.mean(losses[-50:]):.3f}")
            if len(losses) >= steps:
                break
        epoch += 1
    return losses


# ---------------------------------------------------------------------- image retrieval


class ImageRetrieval:
    """Nearest training images by global descriptor; see the module docstring.

    ``fit(dataset)`` describes the training images (a :class:`PoseDataset` with ``train=False``,
    so no augmentation); ``predict(dataset)`` returns ``{"nearest": (N, 7), "interpolated":
    (N, 7), "scene": (N,), "neighbours": (N, k), "distances": (N, k)}``: the database rows of
    the k nearest images *of the nearest image's scene*, nearest first, and their descriptor
    distances (-1 and inf where the scene has fewer than k images).
    """

    def __init__(self, k: int = 3, backbone: str = "efficientnet-lite0", pretrained=True, batch_size: int = 32):

        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        self.k = k
        self.batch_size = batch_size
        self.network = build_classifier(backbone, pretrained=pretrained).eval()
        self.descriptors = self.poses = self.scenes = None

    @torch.inference_mode()
    def describe(self, dataset) -> np.ndarray:
        """L2-normalised descriptors (N, 1280) of every item of ``dataset``."""
        loader = torch.utils.data.DataLoader(dataset, batch_size=self.batch_size, shuffle=False)
        vectors = [torch.nn.functional.normalize(self.network.features(batch["image"]), dim=1) for batch in loader]
        return torch.cat(vectors).numpy().astype(np.float32)

    def fit(self, dataset) -> ImageRetrieval:
        self.descriptors = self.describe(dataset)
        self.poses = np.asarray(dataset.poses, dtype=np.float64)
        self.scenes = np.asarray(dataset.scene_ids)
        return self

    def predict(self, dataset) -> dict:
        if self.descriptors is None:
            raise RuntimeError("call fit(training dataset) before predict")
        return self.predict_descriptors(self.describe(dataset))

    def predict_descriptors(self, queries: np.ndarray) -> dict:

        # Unit vectors: squared distance = 2 - 2 cos, in float64 so that an exact match comes
        # out as 0 (float32 leaves ~5e-4); clip the rounding below 0.
        queries = np.asarray(queries, dtype=np.float64)
        database = np.asarray(self.descriptors, dtype=np.float64)
        distances = np.sqrt(np.clip(2.0 - 2.0 * queries @ database.T, 0.0, None))
        order = np.argsort(distances, axis=1, kind="stable")
        nearest = order[:, 0]
        neighbours = np.empty((len(queries), self.k), dtype=np.int64)
        interpolated = np.empty((len(queries), 7))
        for i, ranked in enumerate(order):
            # the k nearest of the nearest image's scene (fewer if the scene has fewer images)
            rows = ranked[self.scenes[ranked] == self.scenes[ranked[0]]][: self.k]
            neighbours[i] = np.pad(rows, (0, self.k - len(rows)), constant_values=-1)
            weights = 1.0 / (distances[i, rows] + 1e-6)
            weights /= weights.sum()
            interpolated[i, :3] = weights @ self.poses[rows, :3]
            quaternions = align_hemisphere(self.poses[rows, 3:])
            mean_q = weights @ quaternions
            interpolated[i, 3:] = mean_q / np.linalg.norm(mean_q)
        nearest_pose = self.poses[nearest].copy()
        nearest_pose[:, 3:] /= np.linalg.norm(nearest_pose[:, 3:], axis=1, keepdims=True)
        return {
            "nearest": nearest_pose,
            "interpolated": interpolated,
            "scene": self.scenes[nearest],
            "neighbours": neighbours,
            "distances": np.where(
                neighbours >= 0, np.take_along_axis(distances, np.maximum(neighbours, 0), axis=1), np.inf
            ),
        }
