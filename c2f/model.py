"""The c2f-MS-Transformer (:class:`C2FMSTransformer`): multi-scene pose regression, coarse to fine.

An EfficientNet backbone gives two feature maps; each goes through its own DETR-style
Transformer, whose decoder returns one embedding per scene. The embeddings classify the scene;
the selected scene's embeddings classify a position and an orientation cluster (coarse), and two
MLP heads regress the residual from that cluster's centroid (fine). Kx = Kq = 0 is the
MS-Transformer the authors initialise c2f from. The class docstring lists the stages and outputs.

Deviations from the authors' code:

- Centroids are buffers of the model (S×Kx×3, S×Kq×4), indexed by the *selected* scene. The
  authors pass the centroids of the scene named on their command line into ``forward``: ground
  truth a real query does not have. Here a misclassified image uses the wrong scene's centroids.
- Only the backbone blocks that are used exist; parameter names are ours (``c2f.official`` maps
  the authors' keys).
- ``heads`` is a real setting (the paper's 4). The authors' key for it is never read, so their
  models run PyTorch's default of 8 (``c2f.official`` builds 8-head models for their weights).
- Training mode without the ground-truth scene (or cluster ids when K > 0) raises a ValueError
  instead of silently selecting by arg-max.
"""

import torch
from torch import nn
from torch.nn import functional as F

from c2f.backbone import build_backbone
from c2f.config import ModelConfig  # also re-exported here: ``from c2f.model import ModelConfig``
from c2f.errors import at
from c2f.transformer import LearnedPositionalEncoding, Transformer

POSITION_ENDPOINT = "reduction_4"
ORIENTATION_ENDPOINT = "reduction_3"
# return_attention=True asks for the head-averaged maps; the modes are the transformer's ATTENTION_MODES
RETURN_ATTENTION = {False: None, True: "mean", "per_head": "per_head"}


class RegressionHead(nn.Module):
    """Linear(d -> hidden) -> GELU -> Linear(hidden -> out): the authors' PoseRegressor."""

    def __init__(self, d_model, hidden, outputs):
        super().__init__()
        self.hidden = nn.Linear(d_model, hidden)
        self.output = nn.Linear(hidden, outputs)
        for parameter in self.parameters():
            if parameter.dim() > 1:
                nn.init.xavier_uniform_(parameter)

    def forward(self, x):
        return self.output(F.gelu(self.hidden(x)))


class C2FMSTransformer(nn.Module):
    """The c2f-MS-Transformer (MS-Transformer when Kx = Kq = 0).

    ``forward`` runs three public stages, which :class:`c2f.deploy.inference.PreparedModel` composes too:

    1. ``self.backbone(images)``: ``reduction_4`` (stride 16, 112 channels) for position,
       ``reduction_3`` (stride 8, 40 channels; finer detail) for orientation;
    2. :meth:`embed`: each map -> 1×1 conv to d -> + learned 2-D positional encoding -> its
       Transformer, whose decoder has one learned query per scene: X_i (position) and Q_i
       (orientation), (B, S, d) each;
    3. :meth:`select_and_regress`: Linear(2d -> 1) scores each ``[X_i; Q_i]`` (log-softmax over
       scenes) and one scene is selected (the ground truth when given, else the arg-max); its
       X (Q) is classified into one of Kx (Kq) clusters, the k-means centroids of that scene's
       training poses (given or arg-max); an MLP (Linear(d -> 1024), GELU, Linear(1024 -> 3 or
       4)) regresses the residual: x = c_x[scene, cluster] + Δx, q = c_q[scene, cluster] + Δq.

    ``forward(images, scene=None, position_cluster=None, orientation_cluster=None,
    return_attention=False, centroid_scene=None)`` takes ImageNet-normalised images (B, 3, H, W),
    H and W at most 400 (the positional tables hold 50 cells at stride 8), and returns a dict:

    - ``pose`` (B, 7): [x, y, z, qw, qx, qy, qz]; the quaternion is *not* normalised, exactly as
      the authors' outputs (the loss and the metrics normalise it);
    - ``scene_log_probs`` (B, S), ``position_cluster_log_probs`` (B, Kx),
      ``orientation_cluster_log_probs`` (B, Kq) (B×0 when K = 0);
    - ``scene``, ``position_cluster``, ``orientation_cluster`` (B,): the selected ids (given or
      arg-max); cluster ids are -1 when the branch has no clusters;
    - ``position_residual`` (B, 3), ``orientation_residual`` (B, 4): the heads' outputs (the
      pose itself when K = 0);
    - ``attention`` when ``return_attention`` is True (weights averaged over heads) or
      "per_head": ``{"position": ..., "orientation": ...}``, each the Transformer's dict
      (``encoder_self`` (B, L, N, N), ``decoder_self`` (B, L, S, S), ``decoder_cross``
      (B, L, S, N)) plus ``grid`` = (h, w) of the feature map, to reshape N = h·w into an image.

    In training mode the ground-truth ``scene`` is required, and so are the cluster ids of every
    branch with clusters; in eval mode given ids are used (e.g. for a validation loss), missing
    ones are the arg-max. ``centroid_scene`` (B,) takes the centroids from another scene than
    the one whose embeddings are used: the authors' test protocol (``c2f.evaluate``, protocol
    "authors") takes the embeddings of the predicted scene but the true scene's centroids.
    Kx = 0 with Kq > 0 (or the reverse) works too: each branch is coarse-to-fine on its own.
    """

    def __init__(self, config):
        super().__init__()
        if isinstance(config, dict):
            config = ModelConfig.from_dict(config)
        if config.num_scenes < 1:
            raise at("model config", f"must be positive to build a model, got {config.num_scenes}", field="num_scenes")
        self.config = config
        d, kx, kq = config.d_model, config.position_clusters, config.orientation_clusters
        self.backbone = build_backbone(
            config.backbone, pretrained=config.pretrained_backbone, endpoints=(ORIENTATION_ENDPOINT, POSITION_ENDPOINT)
        )
        channels = self.backbone.endpoint_channels
        self.positional_encoding = LearnedPositionalEncoding(d)
        self.position_input_proj = nn.Conv2d(channels[POSITION_ENDPOINT], d, kernel_size=1)
        self.orientation_input_proj = nn.Conv2d(channels[ORIENTATION_ENDPOINT], d, kernel_size=1)
        self.position_transformer = self._transformer(config.position_encoder_layers, config.position_decoder_layers)
        self.orientation_transformer = self._transformer(
            config.orientation_encoder_layers, config.orientation_decoder_layers
        )
        self.position_scene_queries = nn.Embedding(config.num_scenes, d)
        self.orientation_scene_queries = nn.Embedding(config.num_scenes, d)
        self.scene_classifier = nn.Linear(2 * d, 1)
        self.position_cluster_classifier = nn.Linear(d, kx) if kx else None
        self.orientation_cluster_classifier = nn.Linear(d, kq) if kq else None
        self.position_head = RegressionHead(d, config.head_hidden, 3)
        self.orientation_head = RegressionHead(d, config.head_hidden, 4)
        self.register_buffer("position_centroids", torch.zeros(config.num_scenes, kx, 3))
        self.register_buffer("orientation_centroids", torch.zeros(config.num_scenes, kq, 4))
        # which k-means recipe made the centroids (c2f.clustering): "authors" for their weights,
        # whose classifiers learned those ids; it also fixes the oracle rule of the authors' protocol
        self.clustering = "ours"

    def _transformer(self, encoder_layers, decoder_layers):
        config = self.config
        return Transformer(
            config.d_model,
            config.heads,
            encoder_layers,
            decoder_layers,
            config.feedforward,
            config.dropout,
            config.attention_dropout,
        )

    def set_centroids(self, position_centroids=None, orientation_centroids=None):
        """Copy k-means centroids in: (S, K, 3) / (S, K, 4) per scene, or (K, ·) for every scene.

        A (K, ·) set is broadcast to all S scenes (useful for a single-scene model, or for the
        authors' one-scene-at-a-time centroid files). Anything else raises a ValueError.
        """
        for name, value in (
            ("position_centroids", position_centroids),
            ("orientation_centroids", orientation_centroids),
        ):
            if value is None:
                continue
            target = getattr(self, name)
            value = torch.as_tensor(value, dtype=target.dtype).to(target.device)
            if value.dim() == 2:
                value = value.unsqueeze(0).expand(target.shape[0], -1, -1)
            if value.shape != target.shape:
                raise ValueError(
                    f"{name}: expected shape {tuple(target.shape)} (scenes, clusters, dims) or "
                    f"{tuple(target.shape[1:])}, got {tuple(torch.as_tensor(value).shape)}"
                )
            with torch.no_grad():
                target.copy_(value)

    # ------------------------------------------------------------------ forward

    def forward(
        self,
        images,
        scene=None,
        position_cluster=None,
        orientation_cluster=None,
        return_attention=False,
        centroid_scene=None,
    ):
        """Images -> the outputs dict (class docstring): backbone, :meth:`embed`, :meth:`select_and_regress`."""
        # Before any work: in training mode a missing id is an error (and BatchNorm must not
        # update its statistics for a call that fails).
        self._check_ground_truth(images.shape[0], images.device, scene, position_cluster, orientation_cluster)
        endpoints = self.backbone(images)
        embeddings = self.embed(endpoints, return_attention)
        return self.select_and_regress(embeddings, scene, position_cluster, orientation_cluster, centroid_scene)

    def embed(self, endpoints, return_attention=False):
        """Backbone endpoints -> ``{"position": (B, S, d), "orientation": (B, S, d)}`` per-scene
        embeddings, plus ``"attention"`` (the outputs' ``attention`` entry) when asked for."""
        if return_attention not in RETURN_ATTENTION:
            raise ValueError(f"return_attention must be False, True or 'per_head', got {return_attention!r}")
        attention = RETURN_ATTENTION[return_attention]
        position, position_weights = self._encode_branch(
            endpoints[POSITION_ENDPOINT],
            self.position_input_proj,
            self.position_transformer,
            self.position_scene_queries,
            attention,
        )
        orientation, orientation_weights = self._encode_branch(
            endpoints[ORIENTATION_ENDPOINT],
            self.orientation_input_proj,
            self.orientation_transformer,
            self.orientation_scene_queries,
            attention,
        )
        embeddings = {"position": position, "orientation": orientation}
        if attention is not None:
            embeddings["attention"] = {"position": position_weights, "orientation": orientation_weights}
        return embeddings

    def select_and_regress(
        self, embeddings, scene=None, position_cluster=None, orientation_cluster=None, centroid_scene=None
    ):
        """Per-scene embeddings (:meth:`embed`) -> scene, clusters and pose: the outputs of ``forward``."""
        position_embeddings, orientation_embeddings = embeddings["position"], embeddings["orientation"]
        batch, device = position_embeddings.shape[0], position_embeddings.device
        scene, position_cluster, orientation_cluster, centroid_scene = self._check_ground_truth(
            batch, device, scene, position_cluster, orientation_cluster, centroid_scene
        )
        scene_scores = self.scene_classifier(torch.cat([position_embeddings, orientation_embeddings], dim=2))
        scene_log_probs = F.log_softmax(scene_scores.squeeze(2), dim=1)
        if scene is None:
            scene = scene_log_probs.argmax(dim=1)
        rows = torch.arange(batch, device=device)
        centroid_scene = scene if centroid_scene is None else centroid_scene
        position, position_log_probs, position_cluster, position_residual = self._coarse_to_fine(
            position_embeddings[rows, scene],
            self.position_cluster_classifier,
            self.position_head,
            self.position_centroids,
            centroid_scene,
            position_cluster,
        )
        orientation, orientation_log_probs, orientation_cluster, orientation_residual = self._coarse_to_fine(
            orientation_embeddings[rows, scene],
            self.orientation_cluster_classifier,
            self.orientation_head,
            self.orientation_centroids,
            centroid_scene,
            orientation_cluster,
        )
        outputs = {
            "pose": torch.cat([position, orientation], dim=1),
            "scene_log_probs": scene_log_probs,
            "position_cluster_log_probs": position_log_probs,
            "orientation_cluster_log_probs": orientation_log_probs,
            "scene": scene,
            "position_cluster": position_cluster,
            "orientation_cluster": orientation_cluster,
            "position_residual": position_residual,
            "orientation_residual": orientation_residual,
        }
        if "attention" in embeddings:
            outputs["attention"] = embeddings["attention"]
        return outputs

    # ------------------------------------------------------------------ helpers

    def _encode_branch(self, feature_map, input_proj, transformer, scene_queries, attention):
        """Feature map (B, C, h, w) -> per-scene embeddings (B, S, d) (+ attention weights)."""
        src = input_proj(feature_map)
        batch, d, height, width = src.shape
        pos = self.positional_encoding(height, width).unsqueeze(0)
        # (B, h*w, d), row-major cells; a free view when src is channels-last. The encoder's
        # residual stream takes the scene queries' dtype (fp32), as the decoder's does (it starts
        # as zeros like them), also under autocast, which then rounds only the products' inputs;
        # without autocast this is a no-op.
        tokens = src.permute(0, 2, 3, 1).reshape(batch, height * width, d).to(scene_queries.weight.dtype)
        embeddings, weights = transformer(tokens, pos, scene_queries.weight, attention)
        if weights is not None:
            weights["grid"] = (height, width)
        return embeddings, weights

    def _coarse_to_fine(self, embedding, classifier, head, centroids, scene, cluster):
        """Selected-scene embedding -> (pose part, cluster log-probs, cluster ids, residual)."""
        batch = embedding.shape[0]
        residual = head(embedding)
        if classifier is None:
            ids = torch.full((batch,), -1, dtype=torch.long, device=embedding.device)
            return residual, embedding.new_zeros(batch, 0), ids, residual
        log_probs = F.log_softmax(classifier(embedding), dim=1)
        ids = log_probs.argmax(dim=1) if cluster is None else cluster
        return centroids[scene, ids] + residual, log_probs, ids, residual

    def _check_ground_truth(self, batch, device, scene, position_cluster, orientation_cluster, centroid_scene=None):
        """Given ids as (B,) long tensors (None stays None); in training mode missing ids raise."""
        missing = []
        if self.training:
            if scene is None:
                missing.append("scene")
            if self.position_cluster_classifier is not None and position_cluster is None:
                missing.append("position_cluster")
            if self.orientation_cluster_classifier is not None and orientation_cluster is None:
                missing.append("orientation_cluster")
        if missing:
            raise ValueError(
                f"C2FMSTransformer in training mode selects by ground truth: pass {', '.join(missing)} "
                "(one id per image), or call model.eval() to select by arg-max"
            )
        given = {
            "scene": scene,
            "position_cluster": position_cluster,
            "orientation_cluster": orientation_cluster,
            "centroid_scene": centroid_scene,
        }
        return tuple(None if value is None else _as_index(value, batch, name, device) for name, value in given.items())


def _as_index(value, batch, name, device):
    """Ground-truth ids as a (B,) long tensor on the model's device."""
    index = torch.as_tensor(value, device=device).long().reshape(-1)
    if index.numel() != batch:
        raise ValueError(
            f"{name} must hold one id per image ({batch}), got shape {tuple(torch.as_tensor(value).shape)}"
        )
    return index


# ---------------------------------------------------------------------- checkpoints


def model_size(model) -> tuple[int, float]:
    """(parameters, megabytes of parameters and buffers as stored, in 10^6 bytes)."""
    parameters = sum(p.numel() for p in model.parameters())
    stored = sum(t.numel() * t.element_size() for t in list(model.parameters()) + list(model.buffers()))
    return parameters, stored / 1e6


def unit_quaternion_pose(pose: torch.Tensor) -> torch.Tensor:
    """(B, 7) model poses as fp32 with the quaternion normalised (the model's is not unit length)."""
    pose = pose.float().clone()
    pose[:, 3:] = torch.nn.functional.normalize(pose[:, 3:], dim=1)
    return pose


def model_from_checkpoint(checkpoint: dict, source="checkpoint"):
    """Build the model a checkpoint dict (:mod:`c2f.checkpoint` format) describes and load its
    weights (eval mode). Weights that do not fit the settings raise a C2FError naming the tensor."""
    config = ModelConfig.from_dict(
        {**checkpoint["model_config"], "pretrained_backbone": False}, source=f"{source}, model_config"
    )
    model = C2FMSTransformer(config)
    state_dict = checkpoint["model"]
    expected = model.state_dict()
    for key, value in expected.items():
        if key not in state_dict:
            raise at(source, "missing from the model weights", field=f"model.{key}")
        if tuple(state_dict[key].shape) != tuple(value.shape):
            raise at(
                source,
                f"shape {tuple(state_dict[key].shape)} does not fit the config's {tuple(value.shape)} "
                "(a checkpoint for other scenes, clusters or sizes)",
                field=f"model.{key}",
            )
    unexpected = sorted(set(state_dict) - set(expected))
    if unexpected:
        raise at(source, "not a weight of this model", field=f"model.{unexpected[0]}")
    model.load_state_dict(state_dict)
    model.clustering = str(checkpoint.get("clustering", "ours"))  # files from before the field: ours
    model.eval()
    return model
