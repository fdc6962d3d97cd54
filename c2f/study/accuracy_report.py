"""The accuracy study as text: per-method tables of per-scene medians (with their spread over
seeds), recall and the claims, under both protocols (``bench accuracy``'s printout)."""

from __future__ import annotations

from c2f.evaluate import RECALL_THRESHOLDS, recall_name
from c2f.study.claims_report import format_claims


def _cell(statistics: dict, spread: bool) -> str:
    position, orientation = statistics["median_position_m"], statistics["median_orientation_deg"]
    if spread:
        return f"{position['std']:.2f}/{orientation['std']:.1f}"
    return f"{position['mean']:.2f}/{orientation['mean']:.1f}"


def _table_lines(study: dict, methods, width: int, column: int, spread: bool, protocol: str = "ours") -> list[str]:
    scenes = study["scene_names"]
    lines = []
    for method in methods:
        values = study["summary"][method]
        values = values if protocol == "ours" else values[protocol]
        line = f"{study['labels'][method]:<{width}}" + "".join(
            f"{_cell(values['scenes'][name], spread):>{column}}" for name in scenes
        )
        line += f"{_cell(values['average'], spread):>{column}}"
        accuracy = values["average"]["scene_accuracy"]["std" if spread else "mean"]
        cost = study["summary"][method]
        line += f"{accuracy:>10.3f}{values['seeds']:>6}"
        if protocol == "ours" and not spread:
            line += f"{cost['total_train_s']['mean']:>9.0f}" + (
                f"{cost['total_steps']['mean']:>8.0f}" if "total_steps" in cost else f"{'-':>8}"
            )
        lines.append(line)
    return lines


def _fine_tunes(study: dict) -> str:
    """Each init row's extra schedule ("the preset's": the from-scratch rows' own)."""
    return "; ".join(
        f"{study['labels'][m]}: {' '.join(overrides) or 'the from-scratch schedule'}"
        for m, overrides in study["fine_tune"].items()
    )


def format_accuracy(study: dict) -> str:
    """The paper-style tables (median m / ° per scene, average over scenes; mean over the seeds
    each row ran), their spread over seeds, the c2f rows under the authors' protocol, recall,
    and the claims table."""
    scenes, summary = study["scene_names"], study["summary"]
    width = max(len(label) for label in study["labels"].values()) + 2
    column = max(13, max(len(name) for name in scenes) + 2)
    header = (
        f"{'method':<{width}}"
        + "".join(f"{name:>{column}}" for name in scenes)
        + f"{'average':>{column}}"
        + f"{'scene acc':>10}{'seeds':>6}"
    )
    seeds = study["seeds"]
    lines = [
        f"median position m / orientation ° on held-out sequences ({study['preset']} scenes, protocol 'ours', "
        f"seeds {', '.join(map(str, seeds))}: each row's mean over the seeds it ran"
        f"{'; quick run: not for conclusions' if study['quick'] else ''})",
        header + f"{'train s':>9}{'steps':>8}",
        *_table_lines(study, study["methods"], width, column, spread=False),
    ]
    several = [m for m in study["methods"] if summary[m]["seeds"] > 1]
    if several:
        lines += ["", "spread over seeds (sample standard deviation, m / °)", header]
        lines += _table_lines(study, several, width, column, spread=True)
    c2f_rows = [m for m in study["methods"] if "authors" in summary[m]]
    if c2f_rows:
        lines += [
            "",
            "c2f rows under the authors' protocol (true scene's centroids, true pose's cluster: how the "
            "paper's c2f rows were measured)",
            header,
            *_table_lines(study, c2f_rows, width, column, spread=False, protocol="authors"),
        ]
        for method in c2f_rows:
            ours, authors = summary[method]["average"], summary[method]["authors"]["average"]
            gap = [authors[key]["mean"] - ours[key]["mean"] for key in ("median_position_m", "median_orientation_deg")]
            lines.append(f"  {study['labels'][method]}: authors − ours {gap[0]:+.2f} m / {gap[1]:+.1f}°")
    lines += ["", "recall over all test images (share within both thresholds), protocol 'ours'"]
    names = [recall_name(m, d) for m, d in RECALL_THRESHOLDS]
    titles = [f"{f'{m * 100:g}cm' if m < 1 else f'{m:g}m'}/{d:g}°" for m, d in RECALL_THRESHOLDS]
    lines.append(f"{'method':<{width}}" + "".join(f"{title:>11}" for title in titles))
    for method in study["methods"]:
        overall = summary[method]["overall"]
        lines.append(f"{study['labels'][method]:<{width}}" + "".join(f"{overall[n]['mean']:>11.3f}" for n in names))
    lines += [
        "* told the scene of each test image (one model per scene), so its scene accuracy is 1 by construction",
        "train s / steps: the row's whole training cost, including the MS-Transformer it started from "
        f"(init rows: + {_fine_tunes(study)}); Transformers' seconds from each run's log, also "
        "when the run came from the cache; PoseNet: training and evaluation of all scenes; retrieval: "
        "describing and searching",
    ]
    cached = sum(run["cached"] for method in study["methods"] for run in study["runs"][method] if "steps" in run)
    lines.append(
        f"study wall time {study['wall_s'] / 60:.1f} min on {study['machine']['threads']} thread(s)"
        + (
            f"; {cached} Transformer run(s) came from the cache (their training time is not in the wall time)"
            if cached
            else ""
        )
    )
    return "\n".join(lines) + "\n\n" + format_claims(study["claims"])
