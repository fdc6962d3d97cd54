"""c2f-MS-Transformer: multi-scene absolute pose regression, coarse (cluster) to fine (residual).

One network for many scenes. An image goes through an EfficientNet backbone; two of its feature
maps feed two Transformers, one per pose component:

- position:    ``reduction_4`` (stride 16, 112 channels) -> 1×1 conv to d -> Transformer
- orientation: ``reduction_3`` (stride 8, 40 channels; finer detail) -> 1×1 conv to d -> Transformer

Each Transformer's decoder has one learned query per scene and returns one embedding per scene,
X_i (position) and Q_i (orientation). Then:

1. Scene classification: Linear(2d -> 1) scores each ``[X_i; Q_i]``; log-softmax over scenes.
   One scene is *selected*: the ground truth when given (training), else the arg-max.
2. Coarse: the selected scene's X (Q) is classified into one of Kx position clusters (Kq
   orientation clusters), the k-means centroids of that scene's training poses. Again the ground
   truth cluster when given, else the arg-max.
3. Fine: an MLP (Linear(d -> 1024), GELU, Linear(1024 -> 3 or 4)) regresses the residual from
   the selected centroid: x = c_x[scene, cluster] + Δx, q = c_q[scene, cluster] + Δq.

With Kx = Kq = 0 there is no coarse step and the heads regress the pose directly: this is the
MS-Transformer the authors initialise c2f from. Kx = 0 with Kq > 0 (or the reverse) works too:
each branch is coarse-to-fine on its own.

The returned quaternion ``pose[:, 3:]`` (w, x, y, z) is *not* normalised, exactly as in the
authors' outputs (the reference poses have norms about 0.86): the loss and the metrics normalise
it. Normalise it yourself before using it as a rotation.

Deviations from the authors' code:

- Centroids are buffers of the model (``position_centroids`` S×Kx×3, ``orientation_centroids``
  S×Kq×4), saved in its state dict, and indexed by the *selected* scene. The authors pass the
  centroids of one scene, named on the command line, into ``forward``, so at test time every
  image uses the centroids of the scene the user said it came from: ground truth a real query
  does not have. Here an image whose scene is misclassified uses that (wrong) scene's centroids,
  as a deployed model would.
- Only the backbone blocks that are used exist (see ``c2f.backbone``); parameter names are ours
  (``c2f.official`` maps the authors' keys).
- The number of attention heads is a real setting (the paper's 4 by default). The authors'
  configuration key for it is never read, so their released models run PyTorch's default of 8;
  ``c2f.official.load_official`` builds 8-head models for their weights.
- Training mode without the ground-truth scene (or cluster ids when K > 0) raises a ValueError
  instead of silently selecting by arg-max.
"""

import contextlib
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from c2f.backbone import build_backbone
from c2f.errors import C2FError, at
from c2f.transformer import LearnedPositionalEncoding, Transformer

POSITION_ENDPOINT = "reduction_4"
ORIENTATION_ENDPOINT = "reduction_3"


@dataclass
class ModelConfig:
    """Every setting that shapes a :class:`C2FMSTransformer` (and nothing about training).

    Defaults follow the paper: d = 256, 6+6 layers per Transformer, 4 heads, feed-forward 256,
    dropout 0.1 (also on the attention weights unless ``attention_dropout`` says otherwise),
    1024-wide regression heads, EfficientNet-B0. The authors' 7-Scenes runs used
    Kx = 1, Kq = 2; Cambridge Kx = Kq = 4; their models really ran 8 heads (see module docstring).
    ``pretrained_backbone``: False, True (Lite0's packaged ImageNet weights), or a weights path.
    """

    num_scenes: int
    position_clusters: int = 0
    orientation_clusters: int = 0
    d_model: int = 256
    position_encoder_layers: int = 6
    position_decoder_layers: int = 6
    orientation_encoder_layers: int = 6
    orientation_decoder_layers: int = 6
    heads: int = 4
    feedforward: int = 256
    dropout: float = 0.1
    attention_dropout: float | None = None
    head_hidden: int = 1024
    backbone: str = "efficientnet-b0"
    pretrained_backbone: bool | str = False

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise a C2FError naming the field when a value cannot build a model."""
        source = "model config"
        positive = ("num_scenes", "d_model", "heads", "feedforward", "head_hidden")
        non_negative = (
            "position_clusters",
            "orientation_clusters",
            "position_encoder_layers",
            "position_decoder_layers",
            "orientation_encoder_layers",
            "orientation_decoder_layers",
        )
        for name in positive + non_negative:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise at(source, f"must be an integer, got {value!r}", field=name)
            if value < (1 if name in positive else 0):
                raise at(source, f"must be {'positive' if name in positive else '>= 0'}, got {value}", field=name)
        if self.d_model % 2:
            raise at(source, f"must be even (half for rows, half for columns), got {self.d_model}", field="d_model")
        if self.d_model % self.heads:
            raise at(source, f"d_model {self.d_model} is not divisible by {self.heads} heads", field="heads")
        for name in ("dropout", "attention_dropout"):
            value = getattr(self, name)
            if name == "attention_dropout" and value is None:
                continue  # the same as dropout
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value < 1.0:
                raise at(source, f"must be a number in [0, 1), got {value!r}", field=name)
        if not isinstance(self.pretrained_backbone, (bool, str)):
            raise at(source, f"must be true, false or a path, got {self.pretrained_backbone!r}", field="pretrained_backbone")

    @classmethod
    def from_dict(cls, values, source=None):
        """Build from a plain dict (a preset, a checkpoint's ``config``); unknown keys are errors.

        ``source`` (e.g. the file the dict came from) starts every error message.
        """
        prefix = source
        source = source or "model config"
        if not isinstance(values, dict):
            raise at(source, f"expected a mapping of settings, got {type(values).__name__}")
        known = {field.name for field in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise at(source, f"unknown setting(s) {unknown}; known: {sorted(known)}", field=unknown[0])
        if "num_scenes" not in values:
            raise at(source, "is required", field="num_scenes")
        try:
            return cls(**values)
        except C2FError as error:
            if prefix is None:
                raise
            raise C2FError(f"{prefix}: {error}") from None

    def to_dict(self):
        """A plain dict of ints, floats, strings and bools (JSON- and ``weights_only``-safe)."""
        return asdict(self)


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


def _as_index(value, batch, name, device):
    """Ground-truth ids as a (B,) long tensor on the model's device."""
    index = torch.as_tensor(value, device=device).long().reshape(-1)
    if index.numel() != batch:
        raise ValueError(f"{name} must hold one id per image ({batch}), got shape {tuple(torch.as_tensor(value).shape)}")
    return index


class C2FMSTransformer(nn.Module):
    """The c2f-MS-Transformer (MS-Transformer when Kx = Kq = 0); see the module docstring.

    ``forward(images, scene=None, position_cluster=None, orientation_cluster=None,
    return_attention=False)`` takes ImageNet-normalised images (B, 3, H, W) with H, W at most
    400 (the positional tables hold 50 cells at stride 8) and returns a dict:

    - ``pose`` (B, 7): [x, y, z, qw, qx, qy, qz], quaternion not normalised;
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
    """

    # Set by ``c2f.inference.prepare_for_inference``: the dtypes the Transformers and the
    # backbone run in under autocast (None: as stored), channels-last images, no training mode.
    compute_dtype = None
    backbone_compute_dtype = None
    channels_last = False
    inference_only = False

    def __init__(self, config):
        super().__init__()
        if isinstance(config, dict):
            config = ModelConfig.from_dict(config)
        self.config = config
        d = config.d_model
        self.backbone = build_backbone(
            config.backbone, pretrained=config.pretrained_backbone, endpoints=(ORIENTATION_ENDPOINT, POSITION_ENDPOINT)
        )
        channels = self.backbone.endpoint_channels
        self.positional_encoding = LearnedPositionalEncoding(d)
        self.position_input_proj = nn.Conv2d(channels[POSITION_ENDPOINT], d, kernel_size=1)
        self.orientation_input_proj = nn.Conv2d(channels[ORIENTATION_ENDPOINT], d, kernel_size=1)
        self.position_transformer = Transformer(
            d, config.heads, config.position_encoder_layers, config.position_decoder_layers,
            config.feedforward, config.dropout, config.attention_dropout,
        )
        self.orientation_transformer = Transformer(
            d, config.heads, config.orientation_encoder_layers, config.orientation_decoder_layers,
            config.feedforward, config.dropout, config.attention_dropout,
        )
        self.position_scene_queries = nn.Embedding(config.num_scenes, d)
        self.orientation_scene_queries = nn.Embedding(config.num_scenes, d)
        self.scene_classifier = nn.Linear(2 * d, 1)
        kx, kq = config.position_clusters, config.orientation_clusters
        self.position_cluster_classifier = nn.Linear(d, kx) if kx else None
        self.orientation_cluster_classifier = nn.Linear(d, kq) if kq else None
        self.position_head = RegressionHead(d, config.head_hidden, 3)
        self.orientation_head = RegressionHead(d, config.head_hidden, 4)
        self.register_buffer("position_centroids", torch.zeros(config.num_scenes, kx, 3))
        self.register_buffer("orientation_centroids", torch.zeros(config.num_scenes, kq, 4))

    # ------------------------------------------------------------------ centroids

    def set_centroids(self, position_centroids=None, orientation_centroids=None):
        """Copy k-means centroids in: (S, K, 3) / (S, K, 4) per scene, or (K, ·) for every scene.

        A (K, ·) set is broadcast to all S scenes (useful for a single-scene model, or for the
        authors' one-scene-at-a-time centroid files). Anything else raises a ValueError.
        """
        for name, value in (("position_centroids", position_centroids), ("orientation_centroids", orientation_centroids)):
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

    def train(self, mode: bool = True):
        if mode and self.inference_only:
            raise RuntimeError("this model was prepared for inference (BatchNorm folded into the convolutions): "
                               "train the original model instead")
        return super().train(mode)

    # ------------------------------------------------------------------ forward

    def _reduced_precision(self, device, dtype):
        """Autocast to ``dtype``; when None, nothing (not a disabled autocast, which would
        switch off a caller's own autocast)."""
        if dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device.type, dtype=dtype)

    def _encode_branch(self, feature_map, input_proj, transformer, scene_queries, attention):
        """Feature map (B, C, h, w) -> per-scene embeddings (B, S, d) (+ attention weights)."""
        src = input_proj(feature_map)
        _, _, height, width = src.shape
        pos = self.positional_encoding(height, width).unsqueeze(0)
        batch, d = src.shape[:2]
        # (B, h*w, d), row-major cells; a free view when src is channels-last.
        tokens = src.permute(0, 2, 3, 1).reshape(batch, height * width, d)
        if self.compute_dtype is not None:
            tokens = tokens.float()  # the residual stream stays fp32; autocast rounds each product's inputs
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

    def _check_ground_truth(self, batch, device, scene, position_cluster, orientation_cluster):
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
        given = (("scene", scene), ("position_cluster", position_cluster), ("orientation_cluster", orientation_cluster))
        return tuple(None if value is None else _as_index(value, batch, name, device) for name, value in given)

    def forward(self, images, scene=None, position_cluster=None, orientation_cluster=None, return_attention=False,
                centroid_scene=None):
        self._check_ground_truth(images.shape[0], images.device, scene, position_cluster, orientation_cluster)
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        with self._reduced_precision(images.device, self.backbone_compute_dtype):
            endpoints = self.backbone(images)
        return self.forward_endpoints(endpoints, scene, position_cluster, orientation_cluster, return_attention,
                                      centroid_scene)

    def forward_endpoints(
        self, endpoints, scene=None, position_cluster=None, orientation_cluster=None, return_attention=False,
        centroid_scene=None,
    ):
        """Everything after the backbone: ``endpoints`` is the dict ``self.backbone`` returns.

        Useful to run the heads on cached features, and to test the Transformer half alone.
        """
        if return_attention not in (False, True, "per_head"):
            raise ValueError(f"return_attention must be False, True or 'per_head', got {return_attention!r}")
        attention = {False: None, True: "mean", "per_head": "per_head"}[return_attention]
        position_map = endpoints[POSITION_ENDPOINT]
        batch, device = position_map.shape[0], position_map.device
        scene, position_cluster, orientation_cluster = self._check_ground_truth(
            batch, device, scene, position_cluster, orientation_cluster
        )
        if centroid_scene is not None:
            centroid_scene = _as_index(centroid_scene, batch, "centroid_scene", device)

        with self._reduced_precision(device, self.compute_dtype):
            position_embeddings, position_weights = self._encode_branch(
                position_map, self.position_input_proj, self.position_transformer, self.position_scene_queries,
                attention,
            )
            orientation_embeddings, orientation_weights = self._encode_branch(
                endpoints[ORIENTATION_ENDPOINT], self.orientation_input_proj, self.orientation_transformer,
                self.orientation_scene_queries, attention,
            )
        if self.compute_dtype is not None:
            # The classifiers, heads and centroid sums run in the heads' own dtype (fp32).
            head_dtype = self.scene_classifier.weight.dtype
            position_embeddings = position_embeddings.to(head_dtype)
            orientation_embeddings = orientation_embeddings.to(head_dtype)
        return self._select_and_regress(position_embeddings, orientation_embeddings, position_weights,
                                        orientation_weights, attention, scene, position_cluster, orientation_cluster,
                                        centroid_scene)

    def _select_and_regress(self, position_embeddings, orientation_embeddings, position_weights, orientation_weights,
                            attention, scene, position_cluster, orientation_cluster, centroid_scene=None):
        """Per-scene embeddings -> scene, clusters and pose (the outputs dict of ``forward``)."""
        batch, device = position_embeddings.shape[0], position_embeddings.device
        scene_scores = self.scene_classifier(torch.cat([position_embeddings, orientation_embeddings], dim=2))
        scene_log_probs = F.log_softmax(scene_scores.squeeze(2), dim=1)
        if scene is None:
            scene = scene_log_probs.argmax(dim=1)
        rows = torch.arange(batch, device=device)
        position_embedding = position_embeddings[rows, scene]
        orientation_embedding = orientation_embeddings[rows, scene]
        centroid_scene = scene if centroid_scene is None else centroid_scene

        position, position_log_probs, position_cluster, position_residual = self._coarse_to_fine(
            position_embedding, self.position_cluster_classifier, self.position_head,
            self.position_centroids, centroid_scene, position_cluster,
        )
        orientation, orientation_log_probs, orientation_cluster, orientation_residual = self._coarse_to_fine(
            orientation_embedding, self.orientation_cluster_classifier, self.orientation_head,
            self.orientation_centroids, centroid_scene, orientation_cluster,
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
        if attention is not None:
            outputs["attention"] = {"position": position_weights, "orientation": orientation_weights}
        return outputs


# ---------------------------------------------------------------------- checkpoints


def make_checkpoint(model, scene_names=None, **extra):
    """Our checkpoint format, a dict of plain tensors, lists and dicts (``weights_only``-safe).

    ``{"model": state_dict, "config": model config dict, "model_config": the same dict,
    "scene_names": [...], "position_centroids": (S, Kx, 3), "orientation_centroids": (S, Kq, 4),
    **extra}``. ``model_config`` is the key the training loop's checkpoints use (their ``config``
    holds the training settings), so both kinds of file read the same way. The centroids are also
    inside the state dict; the copies are there for readers that do not build a model.
    ``scene_names`` defaults to ``scene_0``, ``scene_1``, ... placeholders.
    """
    num_scenes = model.config.num_scenes
    if scene_names is None:
        scene_names = [f"scene_{index}" for index in range(num_scenes)]
    scene_names = [str(name) for name in scene_names]
    if len(scene_names) != num_scenes:
        raise C2FError(f"scene_names: {len(scene_names)} names for a model of {num_scenes} scenes")
    config = model.config.to_dict()
    config["pretrained_backbone"] = False  # the weights are in the checkpoint
    return {
        "model": {key: value.detach().cpu() for key, value in model.state_dict().items()},
        "config": config,
        "model_config": dict(config),
        "scene_names": scene_names,
        "position_centroids": model.position_centroids.detach().cpu().clone(),
        "orientation_centroids": model.orientation_centroids.detach().cpu().clone(),
        **extra,
    }


def read_checkpoint(path, map_location="cpu") -> dict:
    """Read one of our checkpoints (``weights_only=True``) with a clear error for a bad file.

    A missing file, a truncated or corrupt one, or a dict without ``model`` and a config raise a
    C2FError naming the file. The authors' files have no config: use :func:`c2f.load_official`.
    """
    path = Path(path)
    if not path.is_file():
        raise C2FError(f"{path}: checkpoint not found")
    try:
        checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # a truncated zip, a pickle that is not weights-only, garbage
        first_line = str(error).splitlines()[0] if str(error) else ""
        raise C2FError(f"{path}: not a readable checkpoint (truncated, corrupt or not a torch file: "
                       f"{type(error).__name__}: {first_line})") from None
    if not isinstance(checkpoint, dict):
        raise C2FError(f"{path}: expected a checkpoint dict, got {type(checkpoint).__name__}")
    for key in ("model", "model_config" if "model_config" in checkpoint else "config"):
        if key not in checkpoint:
            raise at(path, "missing from the checkpoint (is this an authors' file? use load_official)", field=key)
    return checkpoint


def model_from_checkpoint(checkpoint: dict, source="checkpoint"):
    """Build the model a checkpoint dict describes and load its weights (eval mode).

    The model settings come from ``model_config`` (training checkpoints, and ours) or, failing
    that, ``config``. Weights that do not fit the settings raise a C2FError naming the tensor.
    """
    config_key = "model_config" if "model_config" in checkpoint else "config"
    config = ModelConfig.from_dict(
        {**checkpoint[config_key], "pretrained_backbone": False}, source=f"{source}, {config_key}"
    )
    model = C2FMSTransformer(config)
    state_dict = checkpoint["model"]
    expected = model.state_dict()
    for key, value in expected.items():
        if key not in state_dict:
            raise at(source, "missing from the model weights", field=f"model.{key}")
        if tuple(state_dict[key].shape) != tuple(value.shape):
            raise at(
                source, f"shape {tuple(state_dict[key].shape)} does not fit the config's {tuple(value.shape)} "
                "(a checkpoint for other scenes, clusters or sizes)", field=f"model.{key}",
            )
    unexpected = sorted(set(state_dict) - set(expected))
    if unexpected:
        raise at(source, "not a weight of this model", field=f"model.{unexpected[0]}")
    model.load_state_dict(state_dict)
    model.eval()
    return model


def load_checkpoint_model(path, map_location="cpu"):
    """Read one of our checkpoints -> (model in eval mode, the checkpoint dict)."""
    checkpoint = read_checkpoint(path, map_location)
    return model_from_checkpoint(checkpoint, str(path)), checkpoint
