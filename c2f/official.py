"""The authors' checkpoints -> our model: ``load_official`` and ``convert_official``.

The authors release MS-Transformer and c2f-MS-Transformer weights as plain state dicts in their
own key layout (``backbone.0.body._conv_stem.weight``, ``transformer_t.encoder.layers.0...``,
``regressor_head_t.fc_h.weight``, ...). Everything about the architecture can be read off the
shapes: the number of scenes (rows of ``query_embed_t``), d, Kx and Kq (rows of the cluster
classifiers; both absent in MS-Transformer files), the number of layers of each of the four
stacks, the feed-forward width and the head width. Two things cannot:

- the number of attention heads (every head count gives the same shapes). Their models run
  PyTorch's default of 8 (their ``nheads`` setting is never read), so we build 8.
- the centroids. The authors keep them outside the model, in per-scene scikit-learn k-means
  files fitted on the training labels their commands train on. Pass those labels
  (``labels=``), and :func:`load_official` fits the authors' own recipe
  (:func:`c2f.clustering.fit_centroids` with ``clustering="authors"``: raw vectors,
  ``random_state=170``, ``n_init=10``, KMeans' centroid order, so that class i of their
  classifier is centroid i); or pass the centroid arrays themselves. A c2f file (K > 0) without
  either is refused: its poses would be residuals added to zeros.

The backbone keys for blocks 11-15, ``_conv_head``, ``_bn1`` and ``_fc`` (4.46 M parameters
the authors compute and never use) are dropped, as are ``num_batches_tracked`` counters our
backbone has no place for.
"""

import re

import torch

from c2f.checkpoint import load_file, make_checkpoint, save_atomic, state_dict_in
from c2f.clustering import fit_centroids
from c2f.data.labels import Labels, read_labels
from c2f.errors import C2FError, at
from c2f.model import C2FMSTransformer, ModelConfig

OFFICIAL_HEADS = 8
OFFICIAL_BACKBONE = "efficientnet-b0"
BACKBONE_PREFIX = "backbone.0.body."
LAST_USED_BLOCK = 10  # block 10 gives reduction_4, the deepest map the model reads

# Their names -> ours, for everything outside the backbone and the Transformer layers.
TOP_LEVEL_KEYS = {
    "backbone.1.row_embed.weight": "positional_encoding.row_embed.weight",
    "backbone.1.col_embed.weight": "positional_encoding.col_embed.weight",
    "input_proj_t": "position_input_proj",
    "input_proj_rot": "orientation_input_proj",
    "query_embed_t": "position_scene_queries",
    "query_embed_rot": "orientation_scene_queries",
    "scene_embed": "scene_classifier",
    "t_cluster_embed": "position_cluster_classifier",
    "rot_cluster_embed": "orientation_cluster_classifier",
    "regressor_head_t.fc_h": "position_head.hidden",
    "regressor_head_t.fc_o": "position_head.output",
    "regressor_head_rot.fc_h": "orientation_head.hidden",
    "regressor_head_rot.fc_o": "orientation_head.output",
}
TRANSFORMERS = {"transformer_t": "position_transformer", "transformer_rot": "orientation_transformer"}
# Inside one layer: their module name -> ours, per stack kind.
LAYER_MODULES = {
    "encoder": {
        "self_attn": "self_attn",
        "linear1": "feedforward.linear1",
        "linear2": "feedforward.linear2",
        "norm1": "self_attn_norm",
        "norm2": "feedforward_norm",
    },
    "decoder": {
        "self_attn": "self_attn",
        "multihead_attn": "cross_attn",
        "linear1": "feedforward.linear1",
        "linear2": "feedforward.linear2",
        "norm1": "self_attn_norm",
        "norm2": "cross_attn_norm",
        "norm3": "feedforward_norm",
    },
}
_LAYER_KEY = re.compile(r"^(transformer_t|transformer_rot)\.(encoder|decoder)\.layers\.(\d+)\.([a-z_0-9]+)\.(.+)$")
_STACK_NORM_KEY = re.compile(r"^(transformer_t|transformer_rot)\.(encoder|decoder)\.norm\.(weight|bias)$")


def is_unused_backbone_key(name):
    """True for the efficientnet_pytorch keys (prefix stripped) the c2f model never reads."""
    if name.startswith(("_conv_head.", "_bn1.", "_fc.")):
        return True
    match = re.match(r"_blocks\.(\d+)\.", name)
    return bool(match) and int(match.group(1)) > LAST_USED_BLOCK


def map_official_key(key):
    """One of their keys -> ours; None for a key we drop (unused backbone part)."""
    if key.startswith(BACKBONE_PREFIX):
        name = key[len(BACKBONE_PREFIX) :]
        return None if is_unused_backbone_key(name) else "backbone." + name
    match = _LAYER_KEY.match(key)
    if match:
        transformer, stack, index, module, rest = match.groups()
        if module not in LAYER_MODULES[stack]:
            raise KeyError(key)
        return f"{TRANSFORMERS[transformer]}.{stack}.layers.{index}.{LAYER_MODULES[stack][module]}.{rest}"
    match = _STACK_NORM_KEY.match(key)
    if match:
        transformer, stack, leaf = match.groups()
        return f"{TRANSFORMERS[transformer]}.{stack}.norm.{leaf}"
    for theirs, ours in TOP_LEVEL_KEYS.items():
        if key == theirs:
            return ours
        if key.startswith(theirs + "."):
            return ours + key[len(theirs) :]
    raise KeyError(key)


def _read_state_dict(path_or_state_dict, source=None):
    """A path (torch.load, weights_only) or a dict -> (state dict, name for messages)."""
    if isinstance(path_or_state_dict, dict):
        return state_dict_in(path_or_state_dict, source or "official state dict"), str(source or "official state dict")
    source = str(path_or_state_dict)
    return state_dict_in(load_file(path_or_state_dict, "checkpoint"), source), source


def _shape(state_dict, key, source, dims):
    if key not in state_dict:
        raise at(source, "missing (not an MS-Transformer / c2f-MS-Transformer state dict?)", field=key)
    shape = tuple(state_dict[key].shape)
    if len(shape) != dims:
        raise at(source, f"expected a {dims}-d tensor, got shape {shape}", field=key)
    return shape


def _layer_count(state_dict, prefix, source):
    indices = {int(match.group(1)) for key in state_dict if (match := re.match(re.escape(prefix) + r"(\d+)\.", key))}
    if indices != set(range(len(indices))):
        raise at(source, f"layers {sorted(indices)} are not numbered 0..n-1", field=prefix)
    return len(indices)


def infer_official_config(state_dict, source="official state dict", heads=OFFICIAL_HEADS):
    """Read a :class:`ModelConfig` off the shapes of the authors' state dict."""
    num_scenes, d_model = _shape(state_dict, "query_embed_t.weight", source, 2)
    head_hidden = _shape(state_dict, "regressor_head_t.fc_h.weight", source, 2)[0]
    clusters = {}
    for name, key in (
        ("position_clusters", "t_cluster_embed.weight"),
        ("orientation_clusters", "rot_cluster_embed.weight"),
    ):
        clusters[name] = _shape(state_dict, key, source, 2)[0] if key in state_dict else 0
    layers = {
        f"{branch}_{stack}_layers": _layer_count(state_dict, f"{theirs}.{stack}.layers.", source)
        for theirs, branch in (("transformer_t", "position"), ("transformer_rot", "orientation"))
        for stack in ("encoder", "decoder")
    }
    feedforward = d_model
    for key in state_dict:
        if key.endswith(".linear1.weight") and key.startswith(tuple(TRANSFORMERS)):
            feedforward = _shape(state_dict, key, source, 2)[0]
            break
    try:
        return ModelConfig(
            num_scenes=num_scenes,
            d_model=d_model,
            heads=heads,
            feedforward=feedforward,
            head_hidden=head_hidden,
            dropout=0.1,
            backbone=OFFICIAL_BACKBONE,
            pretrained_backbone=False,
            **clusters,
            **layers,
        )
    except C2FError as error:
        raise C2FError(f"{source}: the shapes give an impossible model: {error}") from None


def _set_official_centroids(model, position_centroids, orientation_centroids, source):
    for name, value in (("position_centroids", position_centroids), ("orientation_centroids", orientation_centroids)):
        if value is None:
            continue
        try:
            model.set_centroids(**{name: torch.as_tensor(value, dtype=torch.float32)})
        except (ValueError, TypeError, RuntimeError) as error:
            raise at(source, str(error), field=name) from None


def official_state_dict(path_or_state_dict, heads=OFFICIAL_HEADS, source=None):
    """``(ModelConfig, state dict in our names)`` of the authors' weights, centroids left out
    (zeros): what ``init_from`` copies, and what :func:`load_official` completes."""
    state_dict, source = _read_state_dict(path_or_state_dict, source)
    config = infer_official_config(state_dict, source, heads)
    expected = C2FMSTransformer(config).state_dict()
    mapped = {}
    for key, value in state_dict.items():
        try:
            ours = map_official_key(key)
        except KeyError:
            raise at(source, "not a key of the authors' model layout", field=key) from None
        if ours is None:
            continue
        if ours not in expected:
            if ours.endswith("num_batches_tracked"):
                continue
            raise at(source, "does not fit the model its other shapes describe", field=key)
        if tuple(value.shape) != tuple(expected[ours].shape):
            raise at(
                source,
                f"shape {tuple(value.shape)} is inconsistent with the rest (expected {tuple(expected[ours].shape)})",
                field=key,
            )
        mapped[ours] = value
    for ours, value in expected.items():
        if ours in mapped or ours.endswith("num_batches_tracked"):
            continue
        if ours in ("position_centroids", "orientation_centroids"):
            mapped[ours] = value  # zeros: the authors keep the centroids outside the model
            continue
        raise at(source, "missing", field=_official_name(ours))
    return config, mapped


def official_centroids(labels, config: ModelConfig, source="labels", outliers: str = "error"):
    """The authors' centroids of a model of ``config``, fitted on the *training* rows of ``labels``
    (a labels file or table: the file their commands trained on) by their recipe."""
    table = labels if isinstance(labels, Labels) else read_labels(labels, outliers=outliers)
    centroids = fit_centroids(table, config.position_clusters, config.orientation_clusters, clustering="authors")
    if len(centroids.scene_names) != config.num_scenes:
        raise C2FError(
            f"{table.source}: {len(centroids.scene_names)} scene(s) in the training labels, "
            f"the checkpoint {source} has {config.num_scenes}"
        )
    return centroids


def load_official(
    path_or_state_dict,
    position_centroids=None,
    orientation_centroids=None,
    heads=OFFICIAL_HEADS,
    source=None,
    labels=None,
):
    """Build our model from the authors' MS-Transformer or c2f-MS-Transformer weights (eval mode).

    ``path_or_state_dict``: a ``.pth`` path (read with ``weights_only=True``; a dict wrapping the
    state dict under ``model`` or ``state_dict`` is fine) or the state dict itself. A file without
    ``t_cluster_embed`` / ``rot_cluster_embed`` (MS-Transformer) gives a Kx = Kq = 0 model that
    needs no centroids. A c2f file needs them, one of two ways:

    - ``labels``: the training labels (file or table) the authors' k-means was fitted on, e.g.
      their ``7scenes_all_scenes.csv``; the centroids are refitted by their recipe
      (:func:`official_centroids`; scenes in sorted order, as their scene ids);
    - ``position_centroids`` / ``orientation_centroids``: arrays (S, K, 3) / (S, K, 4) per scene,
      or (K, 3) / (K, 4) shared by every scene (as when the authors evaluate one scene with one
      centroid file), taken as the authors' (``model.clustering = "authors"``).

    Anything that is not such a state dict, and a c2f file given no centroids, raise a
    C2FError naming the source (and the key).
    """
    source = source if source is not None or isinstance(path_or_state_dict, dict) else str(path_or_state_dict)
    config, state_dict = official_state_dict(path_or_state_dict, heads, source)
    source = source or "official state dict"
    if labels is not None:
        if position_centroids is not None or orientation_centroids is not None:
            raise ValueError("pass either labels or position_centroids/orientation_centroids, not both")
        centroids = official_centroids(labels, config, source)
        position_centroids, orientation_centroids = centroids.position, centroids.orientation
    missing = [
        name
        for name, clusters, value in (
            ("position", config.position_clusters, position_centroids),
            ("orientation", config.orientation_clusters, orientation_centroids),
        )
        if clusters and value is None
    ]
    if missing:
        raise C2FError(
            f"{source}: a c2f-MS-Transformer checkpoint (Kx={config.position_clusters}, "
            f"Kq={config.orientation_clusters}) carries no {' or '.join(missing)} centroids: give the training "
            "labels the authors fitted their k-means on (convert-official --labels TRAIN.csv, "
            "load_official(..., labels=TRAIN.csv))"
        )
    model = C2FMSTransformer(config)
    model.load_state_dict(state_dict)
    _set_official_centroids(model, position_centroids, orientation_centroids, source)
    model.clustering = "authors"
    model.eval()
    return model


def _official_name(ours):
    """Our key -> theirs, for error messages (inverse of :func:`map_official_key`)."""
    if ours.startswith("backbone."):
        return BACKBONE_PREFIX + ours[len("backbone.") :]
    for theirs_transformer, our_transformer in TRANSFORMERS.items():
        if ours.startswith(our_transformer + "."):
            rest = ours[len(our_transformer) + 1 :]
            for stack, modules in LAYER_MODULES.items():
                for theirs_module, our_module in modules.items():
                    rest = re.sub(
                        rf"^({stack}\.layers\.\d+\.){re.escape(our_module)}\.", rf"\g<1>{theirs_module}.", rest
                    )
            return f"{theirs_transformer}.{rest}"
    for theirs, mine in TOP_LEVEL_KEYS.items():
        if ours == mine or ours.startswith(mine + "."):
            return theirs + ours[len(mine) :]
    return ours


def convert_official(
    checkpoint_path,
    out_path,
    position_centroids=None,
    orientation_centroids=None,
    scene_names=None,
    centroids=None,
    source=None,
    labels=None,
):
    """Convert an authors' checkpoint into ours (see :mod:`c2f.checkpoint`); returns ``out_path``.

    ``checkpoint_path``: their ``.pth`` file, or what :func:`c2f.checkpoint.load_file` read from
    it (then ``source`` names the file, for messages and the record in the converted file).
    The centroids of a c2f file, one of: ``labels`` (the training labels their k-means was fitted
    on; see :func:`load_official`), whose sorted scene names become the checkpoint's; arrays as
    in :func:`load_official`; or ``centroids``, a :class:`c2f.clustering.Centroids` of
    ``clustering="authors"``, which also supplies the scene names when ``scene_names`` is None.
    The written file loads with ``torch.load(out_path, weights_only=True)`` and
    :meth:`c2f.predictor.Predictor.from_checkpoint`; it records heads = 8, as the authors ran,
    and ``clustering = "authors"``.
    """
    source = str(checkpoint_path) if source is None and not isinstance(checkpoint_path, dict) else source
    arrays = position_centroids is not None or orientation_centroids is not None
    if (labels is not None) + (centroids is not None) + arrays > 1:
        raise ValueError("pass one of labels, centroids or position_centroids/orientation_centroids")
    if centroids is not None:
        if centroids.clustering != "authors":
            raise C2FError(
                f"{source}: the authors' classifiers learned the ids of their own k-means: fit the centroids "
                "with clustering='authors' (or pass labels)"
            )
        position_centroids, orientation_centroids = centroids.position, centroids.orientation
        scene_names = list(centroids.scene_names) if scene_names is None else scene_names
    if labels is not None:
        labels = labels if isinstance(labels, Labels) else read_labels(labels)
        scene_names = labels.select(split="train").scene_names if scene_names is None else scene_names
    model = load_official(checkpoint_path, position_centroids, orientation_centroids, source=source, labels=labels)
    if scene_names is not None and len(scene_names) != model.config.num_scenes:
        raise C2FError(
            f"{source}: {len(scene_names)} scene names given for a model of {model.config.num_scenes} scenes"
        )
    checkpoint = make_checkpoint(model, scene_names, source={"official_checkpoint": str(source)})
    return save_atomic(checkpoint, out_path)
