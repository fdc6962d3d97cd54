"""Figures shared by the notebooks and the demo (the only module that imports matplotlib).

Every function draws into a new figure and returns it; the caller shows or saves it.
Trajectories are drawn top-down on the two axes with the largest spread (the synthetic scenes
and 7-Scenes have a vertical axis with little motion), so the same code fits rooms and courtyards.
"""

from __future__ import annotations

import numpy as np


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
    for ax in axes.flat[len(names):]:
        ax.axis("off")
    for ax, name in zip(axes.flat, names):
        true, predicted = (np.asarray(a) for a in report_rows[name])
        a, b = _ground_axes(true)
        for t, p in zip(true, predicted):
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


def loss_curves_figure(metrics: list[dict]):
    """Every loss term, and the learnable weights s_x, s_q, against the training step."""
    plt = _pyplot()
    records = [m for m in metrics if "total" in m]
    steps = [m["step"] for m in records]
    terms = [k for k in ("total", "pose", "position", "orientation", "scene_nll", "position_cluster_nll",
                         "orientation_cluster_nll") if k in records[0]]
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.4))
    for term in terms:
        left.plot(steps, [m[term] for m in records], label=term)
    left.set_xlabel("step")
    left.set_ylabel("loss term")
    left.set_yscale("symlog", linthresh=0.1)
    left.legend(fontsize=7)
    left.grid(alpha=0.3)
    for weight in ("s_x", "s_q"):
        right.plot(steps, [m[weight] for m in records], label=weight)
    right.set_xlabel("step")
    right.set_ylabel("learnable weight")
    right.legend(fontsize=8)
    right.grid(alpha=0.3)
    figure.tight_layout()
    return figure
