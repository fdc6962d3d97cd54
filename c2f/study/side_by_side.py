"""Training speed of this checkout against an older revision, side by side
(``python -m c2f bench train --preset tiny --against REV``).

A speed-up is only believable measured in one sitting on one machine, the two versions taking
turns: a shared or virtual machine drifts by tens of percent between minutes (measured here: one
unchanged step 145-184 ms over four runs). :func:`compare_training_speed` exports ``REV`` with
``git archive`` into a temporary folder and then, ``rounds`` times, trains the same preset with
the same settings once with each version, each in a fresh Python process whose ``import c2f``
is that version's (checked). Both versions train on one data folder: ``data`` (a render; by
default this checkout's render of the preset), so a revision whose renderer or render settings
differ still times the same images. The committed ``tiny`` ratios were measured on the three-walk
render (``python -m c2f synth --preset tiny --sequences 3``), the data of the code before issue 26.
A run reports training images per second from its first optimiser
step to its last: loading, the steps, the epoch-end checkpoints, everything a student waits for
after start-up. The ratio is taken round by round (new / old), so a slow minute slows both.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

from c2f.config import apply_overrides, load_preset
from c2f.data.synthetic import ensure_rendered, read_manifest
from c2f.errors import C2FError

REPO_ROOT = Path(__file__).resolve().parents[2]

# Runs in either version's process: only the API both have (load_preset, apply_overrides, train
# with on_step). It prints one JSON line.
DRIVER = """
import json, sys, time
from pathlib import Path
import c2f
from c2f.config import apply_overrides, load_preset
from c2f.train import train
preset, overrides, out, data = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3], Path(sys.argv[4])
config = apply_overrides(load_preset(preset), overrides)
stamps = []
start = time.perf_counter()
train(config, data, data / "train.csv", out, log=None, on_step=lambda step, terms: stamps.append(time.perf_counter()))
print(json.dumps({"c2f": c2f.__file__, "steps": len(stamps), "batch_size": config.batch_size,
                  "first_step_s": stamps[0] - start, "seconds": stamps[-1] - stamps[0]}))
"""


def export_revision(revision: str, into: Path, repo=REPO_ROOT) -> Path:
    """The files of ``revision`` (``git archive``) written under ``into``; returns that folder."""
    result = subprocess.run(["git", "-C", str(repo), "archive", revision], capture_output=True)
    if result.returncode:
        raise C2FError(f"git archive {revision}: {result.stderr.decode(errors='replace').strip()}")
    with tarfile.open(fileobj=BytesIO(result.stdout)) as archive:
        archive.extractall(into, filter="data")
    return into


def timed_run(tree: Path, preset: str, overrides, out_dir: Path, data: Path) -> dict:
    """One training run of ``preset`` on ``data`` (a folder with ``train.csv``) by the c2f of
    ``tree``, in its own process."""
    environment = {**os.environ, "PYTHONPATH": str(tree)}
    settings = json.dumps(list(overrides) + ["progress=false"])
    command = [sys.executable, "-c", DRIVER, preset, settings, str(out_dir), str(data)]
    result = subprocess.run(command, capture_output=True, text=True, cwd=tree, env=environment)
    if result.returncode:
        raise C2FError(f"training {preset} with the c2f of {tree}: {result.stderr.strip().splitlines()[-1:]}")
    report = json.loads(result.stdout.strip().splitlines()[-1])
    if not Path(report.pop("c2f")).resolve().is_relative_to(tree.resolve()):
        raise C2FError(f"the run meant for {tree} imported another c2f")
    report["images_per_s"] = (report["steps"] - 1) * report["batch_size"] / report["seconds"]
    return report


def compare_training_speed(
    preset: str, against: str, rounds: int = 2, overrides=(), log=print, data: Path | None = None
) -> dict:
    """Images/s of ``preset`` with this checkout and with ``against``, alternating, both on ``data``
    (default: this checkout's render of the preset; module docstring)."""
    if rounds < 1:
        raise C2FError(f"rounds: at least 1, got {rounds}")
    config = apply_overrides(load_preset(preset), list(overrides))
    render = Path(data) if data is not None else ensure_rendered(config.synthetic, seed=config.seed)
    if not (render / "train.csv").is_file():
        raise C2FError(f"{render}: no train.csv; --data takes a render (python -m c2f synth --out ...)")
    manifest = read_manifest(render)
    render_settings = manifest["settings"] if manifest is not None else None
    runs = {"before": [], "after": []}
    with tempfile.TemporaryDirectory(prefix="c2f-side-by-side-") as work:
        trees = {"before": export_revision(against, Path(work) / "before"), "after": REPO_ROOT}
        for round_index in range(rounds):
            for version in ("before", "after"):
                out = Path(work) / f"run-{version}-{round_index}"
                run = timed_run(trees[version], preset, overrides, out, render)
                code = f"git archive {against}" if version == "before" else "this checkout"
                runs[version].append({"code": code, **run})
                if log is not None:
                    log(f"round {round_index + 1}, {version}: {runs[version][-1]['images_per_s']:.1f} images/s")
    ratios = [after["images_per_s"] / before["images_per_s"] for before, after in zip(*runs.values(), strict=True)]
    return {
        "preset": preset,
        "against": against,
        "overrides": list(overrides),
        "render_settings": render_settings,
        "runs": runs,
        "ratios": ratios,
        "median_ratio": statistics.median(ratios),
    }


def format_side_by_side(study: dict) -> str:
    """One line a version and round, and the ratios."""
    lines = [f"{study['preset']}: this checkout against {study['against']}, alternating, one process a run"]
    for index, (before, after) in enumerate(zip(study["runs"]["before"], study["runs"]["after"], strict=True)):
        lines.append(
            f"round {index + 1}: {before['images_per_s']:.1f} -> {after['images_per_s']:.1f} images/s "
            f"({before['steps']} steps: {before['seconds']:.1f} s -> {after['seconds']:.1f} s), "
            f"{study['ratios'][index]:.2f}x"
        )
    lines.append(f"median ratio {study['median_ratio']:.2f}x over {len(study['ratios'])} round(s)")
    return "\n".join(lines)
