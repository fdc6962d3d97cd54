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
  files; pass them in (per scene, S×K×3 / S×K×4, or one set K×3 / K×4 that every scene then
  shares). Without them the centroids are zeros and the poses are the residuals alone, which
  is meaningless for K > 0: set them with ``model.set_centroids`` before use.

The backbone keys for blocks 11-15, ``_conv_head``, ``_bn1`` and ``_fc`` (4.46 M parameters
the authors compute and never use) are dropped, as are ``num_batches_tracked`` counters our
backbone has no place for.
"""

import re

import torch

from c2f.checkpoint import load_file, make_checkpoint, save_atomic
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
        loaded, source = path_or_state_dict, str(source or "official state dict")
    else:
        source = str(path_or_state_dict)
        loaded = load_file(path_or_state_dict, "checkpoint")
    if isinstance(loaded, dict):
        for wrapper in ("model", "state_dict"):
            if isinstance(loaded.get(wrapper), dict):
                loaded = loaded[wrapper]
                break
    if not isinstance(loaded, dict) or not loaded:
        raise C2FError(f"{source}: expected a state dict (or a dict holding one under 'model' or 'state_dict')")
    for key, value in loaded.items():
        if not torch.is_tensor(value):
            raise at(source, f"expected a tensor, got {type(value).__name__} (not a state dict?)", field=key)
    return loaded, source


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


def load_official(
    path_or_state_dict, position_centroids=None, orientation_centroids=None, heads=OFFICIAL_HEADS, source=None
):
    """Build our model from the authors' MS-Transformer or c2f-MS-Transformer weights (eval mode).

    ``path_or_state_dict``: a ``.pth`` path (read with ``weights_only=True``; a dict wrapping the
    state dict under ``model`` or ``state_dict`` is fine) or the state dict itself. A file without
    ``t_cluster_embed`` / ``rot_cluster_embed`` (MS-Transformer) gives a Kx = Kq = 0 model.
    ``position_centroids`` / ``orientation_centroids``: arrays (S, K, 3) / (S, K, 4) per scene, or
    (K, 3) / (K, 4) shared by every scene (as when the authors evaluate one scene with one
    centroid file); None leaves zeros, which the caller must replace (``model.set_centroids``).
    Anything that is not such a state dict raises a C2FError naming the source and the key.
    """
    state_dict, source = _read_state_dict(path_or_state_dict, source)
    config = infer_official_config(state_dict, source, heads)
    model = C2FMSTransformer(config)
    expected = model.state_dict()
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
    centroid_keys = {"position_centroids", "orientation_centroids"}
    for ours in expected:
        if ours not in mapped and ours not in centroid_keys and not ours.endswith("num_batches_tracked"):
            theirs = _official_name(ours)
            raise at(source, "missing", field=theirs)
    model.load_state_dict(mapped, strict=False)
    _set_official_centroids(model, position_centroids, orientation_centroids, source)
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
):
    """Convert an authors' checkpoint into ours (see :mod:`c2f.checkpoint`); returns ``out_path``.

    ``checkpoint_path``: their ``.pth`` file, or what :func:`c2f.checkpoint.load_file` read from
    it (then ``source`` names the file, for messages and the record in the converted file).
    Centroids as in :func:`load_official`, or ``centroids``: a :class:`c2f.clustering.Centroids`
    (anything with ``position``, ``orientation`` and ``scene_names``), which also supplies the
    scene names when ``scene_names`` is None. The written file loads with ``torch.load(out_path,
    weights_only=True)`` and :meth:`c2f.predictor.Predictor.from_checkpoint`; its config records
    heads = 8, as the authors ran.
    """
    if centroids is not None:
        if position_centroids is not None or orientation_centroids is not None:
            raise ValueError("pass either centroids or position_centroids/orientation_centroids, not both")
        position_centroids, orientation_centroids = centroids.position, centroids.orientation
        scene_names = list(centroids.scene_names) if scene_names is None else scene_names
    source = str(checkpoint_path) if source is None and not isinstance(checkpoint_path, dict) else source
    model = load_official(checkpoint_path, position_centroids, orientation_centroids, source=source)
    if scene_names is not None and len(scene_names) != model.config.num_scenes:
        raise C2FError(
            f"{source}: {len(scene_names)} scene names given for a model of {model.config.num_scenes} scenes"
        )
    checkpoint = make_checkpoint(model, scene_names, source={"official_checkpoint": str(source)})
    return save_atomic(checkpoint, out_path)
