"""Figures shared by the notebooks and the demo (the only module that imports matplotlib).

Every function draws into a new figure and returns it; the caller shows or saves it. All of
them draw in one style, :data:`STYLE` (fonts of at least 9 pt, one dpi, a title on every panel),
applied while the figure is built whatever the global settings are; :func:`use_style` applies it
to a notebook's own figures too. Trajectories are drawn top-down on the two axes with the
largest spread (the synthetic scenes and 7-Scenes have a vertical axis with little motion), so
the same code fits rooms and courtyards; 3-D views keep one scale on all three axes.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from c2f.geometry import quaternion_to_matrix
from c2f.model import C2FMSTransformer

MIN_FONT_SIZE = 9
# 80 dpi: what the notebooks used before. It keeps notebook 01 (a 20-photo grid and four trajectory
# figures) well under the 2 MB a committed notebook may weigh; at 100 dpi it would come near 2 MB.
STYLE = {
    "figure.dpi": 80,
    "savefig.dpi": 80,
    "font.size": 10,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
    "xtick.labelsize": MIN_FONT_SIZE,
    "ytick.labelsize": MIN_FONT_SIZE,
    "legend.fontsize": MIN_FONT_SIZE,
    "legend.title_fontsize": MIN_FONT_SIZE,
    "figure.titlesize": 12,
}
# One colour per split, the same in every scene and figure; rows of an unknown split are grey.
SPLIT_COLOURS = {"train": "tab:blue", "test": "tab:orange"}
UNKNOWN_SPLIT_COLOUR = "0.5"


def _pyplot():
    # imported on first use: without a display matplotlib picks the Agg backend by itself
    import matplotlib.pyplot as plt

    return plt


def use_style() -> None:
    """Apply :data:`STYLE` to matplotlib's global settings, for the figures a notebook draws itself."""
    _pyplot().rcParams.update(STYLE)


def _styled(draw):
    """Build the figure under :data:`STYLE` (matplotlib reads the settings when it creates each
    artist, so a figure keeps the style when it is drawn later, outside the context)."""

    @functools.wraps(draw)
    def styled(*args, **kwargs):
        with _pyplot().rc_context(STYLE):
            return draw(*args, **kwargs)

    return styled


def _ground_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two coordinate axes with the largest spread: the ground plane of a trajectory."""
    order = np.argsort(-np.ptp(positions, axis=0))
    return tuple(sorted(order[:2]))


def _remove_unused(axes, used: int) -> list:
    """Drop the grid cells past the last panel (an empty cell would be a panel without a title)."""
    for ax in axes.flat[used:]:
        ax.remove()
    return list(axes.flat[:used])


@_styled
def trajectories_figure(report_rows: dict, scene_names: list[str], max_cols: int = 4, margin: float = 0.25):
    """Predicted vs true positions per scene, top-down, with a line from each truth to its estimate.

    ``report_rows`` maps scene name -> (true positions N×3, predicted positions N×3). Each
    panel's axes span the true positions plus ``margin`` of their extent on each side; a
    prediction beyond them is drawn as a × on the edge, and the panel's title counts them.
    """
    plt = _pyplot()
    names = [n for n in scene_names if n in report_rows]
    cols = min(max_cols, len(names))
    rows = int(np.ceil(len(names) / cols))
    figure, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.4 * rows), squeeze=False)
    panels = _remove_unused(axes, len(names))
    for ax, name in zip(panels, names, strict=True):
        true, predicted = (np.asarray(a) for a in report_rows[name])
        a, b = _ground_axes(true)
        low, high = _trajectory_limits(true[:, [a, b]], margin)
        # one far-off prediction would squash the whole trajectory into a corner: the axes follow
        # the truth, and a prediction beyond them is drawn on the edge, marked and counted
        ground = predicted[:, [a, b]]
        beyond = np.any((ground < low) | (ground > high), axis=1)
        shown = _towards_edge(true[:, [a, b]], ground, low, high)
        for t, p in zip(true[:, [a, b]], shown, strict=True):
            ax.plot([t[0], p[0]], [t[1], p[1]], color="0.8", linewidth=0.6, zorder=1)
        ax.scatter(true[:, a], true[:, b], s=6, color="tab:green", label="true", zorder=2)
        ax.scatter(*shown[~beyond].T, s=6, color="tab:red", label="predicted", zorder=3)
        if beyond.any():
            edge = {"marker": "x", "color": "tab:red", "clip_on": False, "zorder": 4}
            ax.scatter(*shown[beyond].T, s=28, label="predicted, beyond the axes", **edge)
        ax.set_title(name if not beyond.any() else f"{name}\n{beyond.sum()} of {len(beyond)} beyond the axes (×)")
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
        ax.set_aspect("equal", adjustable="box")
    # one legend above the panels: inside a small panel it would hide the points
    handles = {}
    for ax in panels:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    figure.legend(list(handles.values()), list(handles), loc="upper center", ncol=len(handles), frameon=False)
    figure.tight_layout(rect=(0, 0, 1, 1 - 0.4 / figure.get_figheight()))
    return figure


def _trajectory_limits(ground: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Square limits (one metre as long on both axes) around a trajectory's N×2 ground-plane
    positions, widened by ``margin`` of its larger span on each side."""
    centre = (ground.min(axis=0) + ground.max(axis=0)) / 2
    half = max(float(np.ptp(ground, axis=0).max()), 1e-6) * (0.5 + margin)
    return centre - half, centre + half


def _towards_edge(start: np.ndarray, end: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``end``, or where the segment from ``start`` (inside the limits) to it leaves them: an
    off-axes prediction is drawn in the direction it lies."""
    step = end - start
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = np.where(step > 0, (high - start) / step, np.where(step < 0, (low - start) / step, np.inf))
    return start + np.minimum(reach.min(axis=1), 1.0)[:, None] * step


@_styled
def error_cdf_figure(errors_by_scene: dict):
    """Cumulative distributions of position (m) and orientation (°) errors, one line per scene.

    ``errors_by_scene`` maps scene name -> (position errors, orientation errors).
    """
    plt = _pyplot()
    figure, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    for name, (position, orientation) in errors_by_scene.items():
        for ax, values in ((left, position), (right, orientation)):
            values = np.sort(np.asarray(values))
            ax.plot(values, np.arange(1, len(values) + 1) / len(values), label=name)
    left.set_xscale("log")
    left.set_xlabel("position error (m)")
    left.set_title("position error")
    right.set_xlabel("orientation error (°)")
    right.set_title("orientation error")
    for ax in (left, right):
        ax.set_ylabel("fraction of images")
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 1)
    right.legend()
    figure.tight_layout()
    return figure


def _smoothed(values, window: int) -> np.ndarray:
    """Running mean over ``window`` logged steps (shorter at the start), to read a noisy curve."""
    values = np.asarray(values, dtype=float)
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    counts = np.minimum(np.arange(1, len(values) + 1), window)
    return (cumulative[1:] - cumulative[np.arange(1, len(values) + 1) - counts]) / counts


@_styled
def loss_curves_figure(metrics: list[dict], window: int = 5):
    """The loss against the training step: the total and the pose loss (which the learned
    weights can push below zero), every non-negative term on a log scale, and s_x, s_q.
    Thin lines are the logged values, thick ones their running mean."""
    plt = _pyplot()
    records = [m for m in metrics if "total" in m]
    steps = [m["step"] for m in records]
    figure, (left, middle, right) = plt.subplots(1, 3, figsize=(13, 3.6))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    def draw(ax, keys, title):
        for colour, key in zip(colours, keys, strict=False):
            values = [m[key] for m in records]
            ax.plot(steps, values, color=colour, linewidth=0.6, alpha=0.4)
            ax.plot(steps, _smoothed(values, window), color=colour, linewidth=1.8, label=key)
        ax.set_xlabel("step")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()

    draw(left, ["total", "pose"], "loss")
    left.set_ylabel("loss")
    terms = [
        k
        for k in ("position", "orientation", "scene_nll", "position_cluster_nll", "orientation_cluster_nll")
        if k in records[0] and any(m[k] > 0 for m in records)
    ]
    draw(middle, terms, "loss terms")
    middle.set_yscale("log")
    middle.set_ylabel("term (position in m)")
    draw(right, ["s_x", "s_q"], "learned weights")
    right.set_ylabel("learned weight s")
    figure.tight_layout()
    return figure


@_styled
def image_grid_figure(images: list, titles: list[str] | None = None, cols: int = 6, size: float = 1.9):
    """A grid of RGB uint8 images (H×W×3), titled ``titles`` (default: "image 0", "image 1", ...)."""
    plt = _pyplot()
    titles = titles or [f"image {i}" for i in range(len(images))]
    cols = min(cols, len(images))
    rows = int(np.ceil(len(images) / cols))
    figure, axes = plt.subplots(rows, cols, figsize=(size * cols, (size * 0.8 + 0.3) * rows), squeeze=False)
    for ax, image, title in zip(_remove_unused(axes, len(images)), images, titles, strict=True):
        ax.imshow(image)
        ax.set_title(title)
        ax.axis("off")
    figure.tight_layout()
    return figure


def frustum_lines(position, quaternion, camera: dict, scale: float) -> list[np.ndarray]:
    """Line segments (world coordinates) of a camera frustum of depth ``scale``.

    ``quaternion`` is camera-to-world; ``camera`` has ``width, height, fx, fy, cx, cy``. The
    camera looks along its +z axis (OpenCV frame: x right, y down).
    """

    rotation = quaternion_to_matrix(quaternion)
    corners_px = [(0, 0), (camera["width"], 0), (camera["width"], camera["height"]), (0, camera["height"])]
    corners = (
        np.array([[(u - camera["cx"]) / camera["fx"], (v - camera["cy"]) / camera["fy"], 1.0] for u, v in corners_px])
        * scale
    )
    world = corners @ rotation.T + np.asarray(position)
    centre = np.asarray(position)
    lines = [np.stack([centre, c]) for c in world]
    lines += [np.stack([world[i], world[(i + 1) % 4]]) for i in range(4)]
    return lines


def _row_splits(sequences: list[str], splits) -> list[str]:
    """Each row's split: ``splits`` when given, else read off the sequence label ("seq-01 (train)")."""
    if splits is not None:
        splits = [str(s) for s in splits]
        if len(splits) != len(sequences):
            raise ValueError(f"{len(splits)} splits for {len(sequences)} rows")
        return splits
    return [next((name for name in SPLIT_COLOURS if name in str(label)), "unknown") for label in sequences]


def set_equal_3d_scale(ax, points: np.ndarray, min_fraction: float = 0.02, margin: float = 0.03) -> np.ndarray:
    """Limits around ``points`` (N×3), widened by ``margin`` of each span on both sides, and a box
    whose sides are proportional to the limits' spans, so that a metre is as long on z as on x
    and y. A span is at least ``min_fraction`` of the largest (a flat trajectory stays visible).
    Returns the three spans of the limits."""
    low, high = points.min(axis=0), points.max(axis=0)
    spans = np.maximum(high - low, min_fraction * max(float(np.max(high - low)), 1e-9)) * (1 + 2 * margin)
    centre = (low + high) / 2
    ax.set_xlim3d(centre[0] - spans[0] / 2, centre[0] + spans[0] / 2)
    ax.set_ylim3d(centre[1] - spans[1] / 2, centre[1] + spans[1] / 2)
    ax.set_zlim3d(centre[2] - spans[2] / 2, centre[2] + spans[2] / 2)
    ax.set_box_aspect(spans.copy())  # matplotlib rescales the array it is given in place
    return spans


@_styled
def camera_trajectories_figure(
    positions: np.ndarray,
    quaternions: np.ndarray,
    sequences: list[str],
    camera: dict,
    title: str = "",
    frustum_every: int = 12,
    frustum_scale=None,
    splits=None,
):
    """A scene's camera trajectories in 3-D (one scale on all three axes) and top-down, with a
    camera frustum every ``frustum_every`` frames, coloured by split (:data:`SPLIT_COLOURS`).

    One line per sequence. ``splits`` (one per row, e.g. the labels' ``split`` column) says which
    split each row is in; without it the split is read off the sequence label (a label containing
    "train" or "test", such as "seq-01 (train)"), and rows of neither are grey.
    """
    plt = _pyplot()
    positions = np.asarray(positions, dtype=float)
    row_splits = _row_splits(sequences, splits)
    scale = frustum_scale or 0.08 * (float(np.ptp(positions, axis=0).max()) or 1.0)
    figure = plt.figure(figsize=(10, 4.6))
    ax3d = figure.add_subplot(1, 2, 1, projection="3d")
    top = figure.add_subplot(1, 2, 2)
    a, b = _ground_axes(positions)
    drawn, labelled = [positions], set()
    for sequence, split in dict.fromkeys(zip(sequences, row_splits, strict=True)):
        rows = np.array([(s, p) == (sequence, split) for s, p in zip(sequences, row_splits, strict=True)])
        colour = SPLIT_COLOURS.get(split, UNKNOWN_SPLIT_COLOUR)
        label = "_nolegend_" if split in labelled else split
        labelled.add(split)
        p = positions[rows]
        ax3d.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, linewidth=1.2, label=label)
        top.plot(p[:, a], p[:, b], color=colour, linewidth=1.2, label=label)
        for i in np.nonzero(rows)[0][::frustum_every]:
            for line in frustum_lines(positions[i], quaternions[i], camera, scale):
                ax3d.plot(line[:, 0], line[:, 1], line[:, 2], color=colour, linewidth=0.6)
                top.plot(line[:, a], line[:, b], color=colour, linewidth=0.6)
                drawn.append(line)
    set_equal_3d_scale(ax3d, np.concatenate(drawn))
    ax3d.locator_params(axis="z", nbins=4)  # a flat box has room for few labels
    ax3d.set_xlabel("x (m)")
    ax3d.set_ylabel("y (m)")
    ax3d.set_zlabel("z (m)")
    ax3d.set_title("3-D, one scale on every axis")
    top.set_xlabel("xyz"[a] + " (m)")
    top.set_ylabel("xyz"[b] + " (m)")
    top.set_aspect("equal", adjustable="datalim")
    top.legend(title="split")
    top.set_title("top-down")
    figure.suptitle(title or "camera trajectories")
    figure.tight_layout()
    return figure


@_styled
def clusters_figure(positions: np.ndarray, cluster_ids: np.ndarray, centroids: np.ndarray, title: str = ""):
    """Top-down positions coloured by their k-means cluster, with the centroids as crosses."""
    plt = _pyplot()
    positions = np.asarray(positions)
    a, b = _ground_axes(positions)
    figure, ax = plt.subplots(figsize=(4.2, 3.8))
    ax.scatter(positions[:, a], positions[:, b], c=cluster_ids, cmap="tab10", s=8, vmin=0, vmax=9)
    if len(centroids):
        ax.scatter(
            np.asarray(centroids)[:, a],
            np.asarray(centroids)[:, b],
            marker="x",
            s=120,
            color="black",
            linewidths=2.5,
            label="centroids",
        )
        ax.legend()
    ax.set_xlabel("xyz"[a] + " (m)")
    ax.set_ylabel("xyz"[b] + " (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title or "k-means clusters")
    figure.tight_layout()
    return figure


def _one_image_per_map(images, count: int) -> list:
    """``images``: None, one H×W×3 image for every map, or a list with one image per map."""
    if images is None:
        return [None] * count
    if isinstance(images, (list, tuple)):
        if len(images) != count:
            raise ValueError(f"{len(images)} images for {count} attention maps")
        return [None if image is None else np.asarray(image) for image in images]
    return [np.asarray(images)] * count


@_styled
def attention_maps_figure(
    maps,
    images,
    titles: list[str],
    grid_shape: tuple[int, int],
    title: str = "",
    cols: int = 4,
    size: float = 2.6,
    cmap: str = "inferno",
    alpha: float = 0.6,
    label: str = "attention weight",
):
    """Attention maps over their images, all on ONE colour scale with one colour bar.

    ``maps``: one per panel (e.g. one per scene query), each h·w weights in row-major cell order
    (as the model returns them) or an h×w array; ``grid_shape`` = (h, w), the feature grid the
    attention was computed on (the outputs' ``attention[branch]["grid"]``). ``images``: one
    H×W×3 image per map, one image for all maps, or None (the maps alone). The cells are
    stretched bilinearly over the image; the colour bar's label says the grid's resolution. One
    scale makes panels comparable: a map that looks hotter holds larger weights.
    """
    plt = _pyplot()
    height, width = grid_shape
    heats = [np.asarray(m, dtype=float).reshape(height, width) for m in maps]
    if len(titles) != len(heats):
        raise ValueError(f"{len(titles)} titles for {len(heats)} attention maps")
    backgrounds = _one_image_per_map(images, len(heats))
    norm = plt.Normalize(vmin=min(h.min() for h in heats), vmax=max(h.max() for h in heats))
    cols = min(cols, len(heats))
    rows = int(np.ceil(len(heats) / cols))
    figure, axes = plt.subplots(
        rows, cols, figsize=(size * cols + 1.2, size * rows + 0.6), squeeze=False, layout="constrained"
    )
    panels = _remove_unused(axes, len(heats))
    for ax, heat, image, panel_title in zip(panels, heats, backgrounds, titles, strict=True):
        extent = None
        if image is not None:
            ax.imshow(image)
            extent = (-0.5, image.shape[1] - 0.5, image.shape[0] - 0.5, -0.5)
        ax.imshow(
            heat,
            cmap=cmap,
            norm=norm,
            alpha=alpha if image is not None else 1.0,
            extent=extent,
            interpolation="bilinear" if image is not None else "nearest",
        )
        ax.set_title(panel_title)
        ax.set_xticks([])
        ax.set_yticks([])
    colourbar = figure.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=panels, shrink=0.9)
    resolution = f"{height}×{width} cells"
    # the label says the grid once: a caller's label that already names it is not extended again
    colourbar.set_label(label if resolution in label else f"{label} ({resolution})")
    figure.suptitle(title or f"attention over the {height}×{width} feature grid, one colour scale")
    return figure


def architecture_shapes(model: C2FMSTransformer, image_size=(224, 224), batch: int = 1) -> dict[str, tuple]:
    """The shape of every tensor on the way through ``model``, measured with forward hooks on one
    pass of random images (eval mode, no gradients; the model's mode is restored). Keys name the
    tensors in the order they are computed; a branch without clusters has no cluster entry."""
    shapes = {"image": (batch, 3, *image_size)}
    hooks = []

    def record(module, name, inputs=None):
        def before(_, args):
            for key, index in (inputs or {}).items():
                shapes[key] = tuple(args[index].shape)

        def after(_, args, output):
            shapes[name] = tuple((output[0] if isinstance(output, tuple) else output).shape)

        hooks.extend([module.register_forward_pre_hook(before), module.register_forward_hook(after)])

    def record_endpoints(_, args, output):
        shapes["A_x (reduction_4)"] = tuple(output["reduction_4"].shape)
        shapes["A_q (reduction_3)"] = tuple(output["reduction_3"].shape)

    hooks.append(model.backbone.register_forward_hook(record_endpoints))
    for branch, letter in (("position", "x"), ("orientation", "q")):
        record(getattr(model, f"{branch}_input_proj"), f"{branch} 1×1 projection")
        transformer = getattr(model, f"{branch}_transformer")
        tokens = {f"{branch} tokens": 0, f"{branch} positional encoding": 1, f"{branch} scene queries": 2}
        record(transformer, "X (position embeddings)" if letter == "x" else "Q (orientation embeddings)", tokens)
        record(transformer.encoder, f"{branch} encoder output")
        record(getattr(model, f"{branch}_head"), f"Δ{letter} residual", {f"selected {branch} embedding": 0})
        classifier = getattr(model, f"{branch}_cluster_classifier")
        if classifier is not None:
            record(classifier, f"{branch} cluster scores")
    record(model.scene_classifier, "scene scores", {"fused [X_i; Q_i]": 0})
    was_training = model.training
    try:
        model.eval()
        with torch.no_grad():
            outputs = model(torch.randn(batch, 3, *image_size))
    finally:
        for hook in hooks:
            hook.remove()
        model.train(was_training)
    shapes["scene log-probs"] = tuple(outputs["scene_log_probs"].shape)
    shapes["pose"] = tuple(outputs["pose"].shape)
    return shapes


def _architecture_boxes(shapes: dict, config) -> list[tuple[float, float, str, str]]:
    """(x, y, text, name) per box of the diagram: position branch left, orientation right."""

    def box(x, y, operation, key):
        return (x, y, f"{operation}\n{shapes[key]}", key)

    left, middle, right = 0.2, 0.5, 0.8
    boxes = [
        box(middle, 0.97, "input image", "image"),
        box(left, 0.875, "EfficientNet endpoint, stride 16", "A_x (reduction_4)"),
        box(right, 0.875, "EfficientNet endpoint, stride 8", "A_q (reduction_3)"),
    ]
    for x, branch, letter in ((left, "position", "x"), (right, "orientation", "q")):
        embeddings = "X (position embeddings)" if letter == "x" else "Q (orientation embeddings)"
        encoder_layers = getattr(config, f"{branch}_encoder_layers")
        decoder_layers = getattr(config, f"{branch}_decoder_layers")
        queries = shapes[f"{branch} scene queries"]
        boxes += [
            box(x, 0.78, f"1×1 conv to d = {config.d_model}", f"{branch} 1×1 projection"),
            box(x, 0.685, "flatten to cells, E_pos beside (Eq. 1-2)", f"{branch} tokens"),
            box(x, 0.59, f"encoder, {encoder_layers} pre-LN layers (Eq. 3-5)", f"{branch} encoder output"),
            box(x, 0.495, f"decoder, {decoder_layers} layers, scene queries {queries}", embeddings),
            box(x, 0.215, "embedding of the selected scene", f"selected {branch} embedding"),
            box(x, 0.11, f"MLP head (d → {config.head_hidden} → {3 if letter == 'x' else 4})", f"Δ{letter} residual"),
        ]
        if f"{branch} cluster scores" in shapes:
            inner = middle + (x - middle) * 0.3
            boxes.append(box(inner, 0.11, f"K{letter} cluster scores", f"{branch} cluster scores"))
    boxes += [
        box(middle, 0.40, "fused [X_i; Q_i] (Eq. 6) → Linear(2d → 1)", "fused [X_i; Q_i]"),
        box(middle, 0.305, "scene log-probs (log-softmax)", "scene log-probs"),
        box(middle, 0.01, "x = c_x + Δx, q = c_q + Δq (Eq. 7)", "pose"),
    ]
    return boxes


ARCHITECTURE_ARROWS = [
    ("image", "A_x (reduction_4)"),
    ("image", "A_q (reduction_3)"),
    ("A_x (reduction_4)", "position 1×1 projection"),
    ("A_q (reduction_3)", "orientation 1×1 projection"),
    ("position 1×1 projection", "position tokens"),
    ("orientation 1×1 projection", "orientation tokens"),
    ("position tokens", "position encoder output"),
    ("orientation tokens", "orientation encoder output"),
    ("position encoder output", "X (position embeddings)"),
    ("orientation encoder output", "Q (orientation embeddings)"),
    ("X (position embeddings)", "fused [X_i; Q_i]"),
    ("Q (orientation embeddings)", "fused [X_i; Q_i]"),
    ("fused [X_i; Q_i]", "scene log-probs"),
    ("X (position embeddings)", "selected position embedding"),
    ("Q (orientation embeddings)", "selected orientation embedding"),
    ("scene log-probs", "selected position embedding"),
    ("scene log-probs", "selected orientation embedding"),
    ("selected position embedding", "position cluster scores"),
    ("selected orientation embedding", "orientation cluster scores"),
    ("selected position embedding", "Δx residual"),
    ("selected orientation embedding", "Δq residual"),
    ("position cluster scores", "pose"),
    ("orientation cluster scores", "pose"),
    ("Δx residual", "pose"),
    ("Δq residual", "pose"),
]


@_styled
def architecture_figure(model: C2FMSTransformer, image_size=(224, 224)):
    """The architecture as boxes and arrows, each box with the shape of its tensor as measured by
    :func:`architecture_shapes` on a forward pass of ``model`` (so the diagram cannot go stale).
    ``model`` may also be a :class:`c2f.model.ModelConfig` or its dict (a model is built)."""
    plt = _pyplot()
    if not isinstance(model, C2FMSTransformer):
        model = C2FMSTransformer(model)
    shapes = architecture_shapes(model, image_size)
    figure, ax = plt.subplots(figsize=(10, 9.5))
    ax.set_axis_off()
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.03, 1.01)
    figure.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.93)
    artists = {}
    for x, y, text, name in _architecture_boxes(shapes, model.config):
        colour = {0.2: "#dbe9f6", 0.8: "#fde4cf"}.get(x, "#e8e8e8")
        box = {"boxstyle": "round,pad=0.35", "facecolor": colour, "edgecolor": "0.4"}
        artists[name] = ax.text(x, y, text, ha="center", va="center", fontsize=STYLE["font.size"], bbox=box)
    arrow = {"arrowstyle": "-|>", "color": "0.35", "shrinkA": 6, "shrinkB": 6, "linewidth": 0.9}
    for start, end in ARCHITECTURE_ARROWS:
        if start in artists and end in artists:
            ax.annotate(
                "", xy=(0.5, 1), xycoords=artists[end], xytext=(0.5, 0), textcoords=artists[start], arrowprops=arrow
            )
    config = model.config
    ax.set_title(
        f"c2f-MS-Transformer: S = {config.num_scenes} scenes, d = {config.d_model}, "
        f"Kx = {config.position_clusters}, Kq = {config.orientation_clusters}\nshapes measured on a forward pass of "
        f"a {image_size[0]}×{image_size[1]} image; position branch left, orientation right"
    )
    return figure
