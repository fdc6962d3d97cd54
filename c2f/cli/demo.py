"""``python -m c2f demo``: the whole method on the embedded synthetic data, in a few CPU minutes.

Renders the ``tiny`` scenes (once; they are cached), trains the ``tiny`` preset on their training
sequences, evaluates on the held-out sequences with the model choosing the scene itself, prints
the per-scene table and writes figures: predicted vs true trajectories, error CDFs, loss curves.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from c2f.config import apply_overrides, load_preset
from c2f.data.labels import read_labels
from c2f.data.synthetic import ensure_rendered
from c2f.errors import C2FError
from c2f.evaluate import evaluate_predictor, format_report
from c2f.predictor import Predictor
from c2f.train import read_metrics, train
from c2f.viz import error_cdf_figure, loss_curves_figure, trajectories_figure


def run_demo(out_dir="runs/demo", overrides: list[str] | None = None, seed: int = 0, log=print) -> dict:

    out_dir = Path(out_dir)
    if (out_dir / "last.pt").exists():
        raise C2FError(f"{out_dir / 'last.pt'} exists: the demo starts a fresh run; remove {out_dir} or pass --out")
    started = time.perf_counter()
    config = apply_overrides(load_preset("tiny"), [f"seed={seed}"] + list(overrides or []))
    log(f"1/3 synthetic data: preset '{config.synthetic}', seed {seed}")
    data = ensure_rendered(config.synthetic, seed=seed)
    log(f"    {data}")
    log("2/3 training the tiny preset (ground-truth scene and clusters select the heads, as in the paper)")
    checkpoint = train(config, data, data / "train.csv", out_dir, log=log)
    log("3/3 evaluating on the held-out sequences (the model picks the scene itself)")
    report_path = out_dir / "report.json"
    report = evaluate_predictor(
        Predictor.from_checkpoint(checkpoint), data, data / "test.csv", report_path, progress=config.progress
    )
    log(format_report(report))
    figures = write_figures(out_dir, report_path, read_metrics(out_dir))
    report["wall_time_s"] = time.perf_counter() - started
    log(f"figures: {', '.join(str(f) for f in figures)}")
    log(f"demo finished in {report['wall_time_s']:.0f} s; checkpoint {checkpoint}, report {report_path}")
    return report


def write_figures(out_dir: Path, report_path: Path, metrics: list[dict]) -> list[Path]:
    """Trajectories, error CDFs and loss curves of an evaluated run, as PNG files in ``out_dir``."""
    import csv

    import numpy as np

    report = json.loads(Path(report_path).read_text())
    labels = read_labels(report["labels"])
    truth = {path: position for path, position in zip(labels.img_path, labels.position, strict=True)}
    by_scene: dict = {}
    with open(Path(report_path).with_suffix(".predictions.csv"), newline="") as handle:
        for row in csv.DictReader(handle):
            entry = by_scene.setdefault(row["scene"], ([], [], [], []))
            entry[0].append(truth[row["img_path"]])
            entry[1].append([float(row[k]) for k in ("t1", "t2", "t3")])
            entry[2].append(float(row["position_error_m"]))
            entry[3].append(float(row["orientation_error_deg"]))
    paths = []
    figures = {
        "trajectories.png": trajectories_figure(
            {s: (np.array(v[0]), np.array(v[1])) for s, v in by_scene.items()}, report["scene_names"]
        ),
        "error_cdf.png": error_cdf_figure({s: (v[2], v[3]) for s, v in by_scene.items()}),
        "loss_curves.png": loss_curves_figure(metrics),
    }
    for name, figure in figures.items():
        figure.savefig(out_dir / name, dpi=110)
        paths.append(out_dir / name)
    import matplotlib.pyplot as plt

    plt.close("all")
    return paths
