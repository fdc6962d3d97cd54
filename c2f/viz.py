"""Figures shared by the notebooks and the demo (the only module that imports matplotlib).

Every function draws into a new figure and returns it; the caller shows or saves it.
Trajectories are drawn top-down on the two axes with the largest spread (the synthetic scenes
and 7-Scenes have a vertical axis with little motion), so the same code fits rooms and courtyards.
"""

from __future__ import annotations

import numpy as np

from c2f.geometry import quaternion_to_matrix


def _pyplot():
    # imported on first use: without a display matplotlib picks the Agg backend by itself
    import matplotlib.pyplot as plt

    return plt


def _ground_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two coordinate axes with the largest spread: the ground plane of a trajectory."""
    order = np.argsort(-np.ptp(positions, axis=0))
    return tuple(sorted(order[:2]))


def trajectories_figure(report_rows: dict, scene_names: list[str], max_cols: int = 4):
    """Predicted vs true positions per scene, top-down, with a line from each truth to its estimate.

    ``report_rows`` maps scene name -> (true positions N×3, predicted positions N×3).
    """
    plt = _pyplot()
    names = [n for n in scene_names if n in report_rows]
    cols = min(max_cols, len(names))
    rows = int(np.ceil(len(names) / cols))
    figure, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.flat[len(names) :]:
        ax.axis("off")
    for ax, name in zip(axes.flat, names, strict=False):
        true, predicted = (np.asarray(a) for a in report_rows[name])
        a, b = _ground_axes(true)
        for t, p in zip(true, predicted, strict=True):
            ax.plot([t[a], p[a]], [t[b], p[b]], color="0.8", linewidth=0.6, zorder=1)
        ax.scatter(true[:, a], true[:, b], s=6, color="tab:green", label="true", zorder=2)
        ax.scatter(predicted[:, a], predicted[:, b], s=6, color="tab:red", label="predicted", zorder=3)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
        ax.set_aspect("equal", adjustable="datalim")
    axes.flat[0].legend(loc="best", fontsize=8)
    figure.tight_layout()
    return figure


def error_cdf_figure(errors_by_scene: dict):
    """Cumulative distributions of position (m) and orientation (°) errors, one line per scene.

    ``errors_by_scene`` maps scene name -> (position errors, orientation errors).
    """
    plt = _pyplot()
    figure, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4))
    for name, (position, orientation) in errors_by_scene.items():
        for ax, values in ((left, position), (right, orientation)):
            values = np.sort(np.asarray(values))
            ax.plot(values, np.arange(1, len(values) + 1) / len(values), label=name)
    left.set_xscale("log")
    left.set_xlabel("position error (m)")
    right.set_xlabel("orientation error (°)")
    for ax in (left, right):
        ax.set_ylabel("fraction of images")
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 1)
    right.legend(fontsize=8)
    figure.tight_layout()
    return figure


def _smoothed(values, window: int) -> np.ndarray:
    """Running mean over ``window`` logged steps (shorter at the start), to read a noisy curve."""
    values = np.asarray(values, dtype=float)
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    counts = np.minimum(np.arange(1, len(values) + 1), window)
    return (cumulative[1:] - cumulative[np.arange(1, len(values) + 1) - counts]) / counts


def loss_curves_figure(metrics: list[dict], window: int = 5):
    """The loss against the training step: the total and the pose loss (which the learned
    weights can push below zero), every non-negative term on a log scale, and s_x, s_q.
    Thin lines are the logged values, thick ones their running mean."""
    plt = _pyplot()
    records = [m for m in metrics if "total" in m]
    steps = [m["step"] for m in records]
    figure, (left, middle, right) = plt.subplots(1, 3, figsize=(13, 3.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    def draw(ax, keys):
        for colour, key in zip(colours, keys, strict=False):
            values = [m[key] for m in records]
            ax.plot(steps, values, color=colour, linewidth=0.6, alpha=0.4)
            ax.plot(steps, _smoothed(values, window), color=colour, linewidth=1.8, label=key)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)

    draw(left, ["total", "pose"])
    left.set_ylabel("loss")
    terms = [
        k
        for k in ("position", "orientation", "scene_nll", "position_cluster_nll", "orientation_cluster_nll")
        if k in records[0] and any(m[k] > 0 for m in records)
    ]
    draw(middle, terms)
    middle.set_yscale("log")
    middle.set_ylabel("term (position in m)")
    draw(right, ["s_x", "s_q"])
    right.set_ylabel("learned weight s")
    figure.tight_layout()
    return figure


def image_grid_figure(images: list, titles: list[str] | None = None, cols: int = 6, size: float = 1.9):
    """A grid of RGB uint8 images (H×W×3), with optional titles."""
    plt = _pyplot()
    rows = int(np.ceil(len(images) / cols))
    figure, axes = plt.subplots(rows, cols, figsize=(size * cols, size * 0.8 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for i, (ax, image) in enumerate(zip(axes.flat, images, strict=False)):
        ax.imshow(image)
        if titles:
            ax.set_title(titles[i], fontsize=8)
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


def camera_trajectories_figure(
    positions: np.ndarray,
    quaternions: np.ndarray,
    sequences: list[str],
    camera: dict,
    title: str = "",
    frustum_every: int = 12,
    frustum_scale=None,
):
    """A scene's camera trajectories in 3-D and top-down, one colour per sequence, with frustums."""
    plt = _pyplot()
    positions = np.asarray(positions)
    extent = float(np.ptp(positions, axis=0).max()) or 1.0
    scale = frustum_scale or 0.08 * extent
    figure = plt.figure(figsize=(10, 4.2))
    ax3d = figure.add_subplot(1, 2, 1, projection="3d")
    top = figure.add_subplot(1, 2, 2)
    a, b = _ground_axes(positions)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, sequence in enumerate(sorted(set(sequences))):
        rows = np.array([s == sequence for s in sequences])
        colour = colours[k % len(colours)]
        p = positions[rows]
        ax3d.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, linewidth=1.2, label=sequence)
        top.plot(p[:, a], p[:, b], color=colour, linewidth=1.2, label=sequence)
        for i in np.nonzero(rows)[0][::frustum_every]:
            for line in frustum_lines(positions[i], quaternions[i], camera, scale):
                ax3d.plot(line[:, 0], line[:, 1], line[:, 2], color=colour, linewidth=0.6)
                top.plot(line[:, a], line[:, b], color=colour, linewidth=0.6)
    ax3d.set_xlabel("x (m)")
    ax3d.set_ylabel("y (m)")
    ax3d.set_zlabel("z (m)")
    top.set_xlabel("xyz"[a] + " (m)")
    top.set_ylabel("xyz"[b] + " (m)")
    top.set_aspect("equal", adjustable="datalim")
    top.legend(fontsize=8)
    top.set_title("top-down")
    figure.suptitle(title)
    figure.tight_layout()
    return figure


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
        ax.legend(fontsize=8)
    ax.set_xlabel("xyz"[a] + " (m)")
    ax.set_ylabel("xyz"[b] + " (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    figure.tight_layout()
    return figure
