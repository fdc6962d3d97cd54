"""The paper's claims, each tested on the accuracy study's runs with intervals and a verdict.

One row per claim that the paper makes (and one budget control of ours, marked as such). Each
row carries the paper's evidence, taken from :mod:`c2f.study.paper` with its table named, and ours:
the paired difference a − b of a statistic (the average over scenes of the per-scene median
error, or of the scene accuracy) between two rows of the study, on the seeds both ran and the
same test images, with two 95 % intervals (:mod:`c2f.study.intervals`):

* over seeds, a Student-t interval of the per-seed differences (only where both rows ran two or
  more seeds: with one seed there is no estimate of training randomness at all);
* over test images, a paired bootstrap stratified by scene (the same draw for both rows and for
  every seed).

The verdict (:func:`c2f.study.intervals.combined_verdict`) is "holds" only when every interval lies on
the side the paper says. c2f rows are compared under both protocols: ``authors`` is how the
paper's c2f numbers were measured, ``ours`` is what a query without ground truth gets (for
MS-Transformer, K = 0, the two are the same).

Scene groups: a scene is *outdoor* when the box around its training cameras has a diagonal
over ``OUTDOOR_EXTENT_M`` (the bench's courtyard, plaza and street, of Cambridge scale), else
*indoor* (its rooms and hall, of 7-Scenes scale).

The last claim, runtime and size nearly flat in the number of scenes, is measured on the
study's own architecture by :func:`scaling_check`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch

from c2f.model import C2FMSTransformer, model_size
from c2f.study import paper
from c2f.study.intervals import (
    Interval,
    average_of_scene_means,
    average_of_scene_medians,
    combined_verdict,
    paired_bootstrap_interval,
    t_interval,
)

OUTDOOR_EXTENT_M = 20.0
SCENE_ACCURACY_BAR = 0.95  # what "near perfect" is taken to mean here (the paper reports 98.9 %)
FLAT_GROWTH = 0.10  # "nearly flat": under 10 % growth from 1 to 100 scenes (Table XI: 4 % / 0.5 %)
RESAMPLES = {"full": 2000, "quick": 200}
PROTOCOLS = ("authors", "ours")
ERRORS = {"position": "position_m", "orientation": "orientation_deg", "scene_accuracy": "scene_correct"}
UNITS = {"position": "m", "orientation": "°", "scene_accuracy": ""}


def _pair(dataset: str, method: str, index: int, unit: str) -> str:
    value = paper.median_error(dataset, method)[index]
    return f"{value:.2f}{' m' if unit == 'm' else '°'}"


def _versus(a: str, b: str, index: int) -> str:
    unit = "m" if index == 0 else "°"
    return "; ".join(
        f"{paper.TABLE[dataset]} ({name}) {_pair(dataset, a, index, unit)} vs {_pair(dataset, b, index, unit)}"
        for dataset, name in (("cambridge", "Cambridge"), ("7scenes", "7-Scenes"))
    )


def _ablation(dataset: str, index: int) -> str:
    unit = " m" if index == 0 else "°"
    return ", ".join(
        f"{kx}/{kq}: {values[dataset][index]:.2f}{unit}"
        for (kx, kq), values in sorted(paper.CLUSTER_ABLATION.items())
        if dataset in values
    )


@dataclass(frozen=True)
class Claim:
    """One claim: the paper's ``direction`` for ``statistic``(a) − ``statistic``(b) on ``scenes``
    (b None: a against ``threshold``)."""

    key: str
    text: str
    evidence: str
    a: str
    b: str | None
    statistic: str
    direction: str
    scenes: str = "all"
    threshold: float | None = None
    paper_claim: bool = True


def claims(main_clusters: int) -> tuple[Claim, ...]:
    """The claims, their evidence read from :mod:`c2f.study.paper`; ``main_clusters``: the study's K of
    its "w/o init" and initialised rows."""
    return (*_main_claims(main_clusters), *_ablation_claims(main_clusters), _scene_claim())


def _main_claims(main_clusters: int) -> tuple[Claim, ...]:
    """Tables II and III: c2f initialised, and from scratch, against MS-Transformer."""
    ms, c2f, scratch = "MS-Transformer", "c2f-MS-Transformer", "c2f-MS-Transformer w/o init"
    return (
        Claim(
            "init_position",
            "initialised from MS-Transformer, c2f has a lower position error than MS-Transformer",
            f"{_versus(c2f, ms, 0)} (c2f vs MS-T)",
            "c2f_init",
            "ms_transformer",
            "position",
            "negative",
        ),
        Claim(
            "init_position_same_budget",
            "the same, against MS-Transformer trained as long as the initialised c2f in total",
            "not in the paper (our control for the extra training of the initialised row)",
            "c2f_init",
            "ms_transformer_longer",
            "position",
            "negative",
            paper_claim=False,
        ),
        Claim(
            "init_orientation",
            "initialised c2f does not improve orientation over MS-Transformer",
            f"{_versus(c2f, ms, 1)} (c2f vs MS-T)",
            "c2f_init",
            "ms_transformer",
            "orientation",
            "not negative",
        ),
        Claim(
            "scratch_position",
            "trained from scratch (w/o init), c2f is no better in position than MS-Transformer",
            f"{_versus(scratch, ms, 0)} (w/o init vs MS-T)",
            f"c2f_k{main_clusters}",
            "ms_transformer",
            "position",
            "not negative",
        ),
        Claim(
            "scratch_orientation",
            "trained from scratch, c2f is no better in orientation than MS-Transformer",
            f"{_versus(scratch, ms, 1)} (w/o init vs MS-T)",
            f"c2f_k{main_clusters}",
            "ms_transformer",
            "orientation",
            "not negative",
        ),
    )


def _ablation_claims(main_clusters: int) -> tuple[Claim, ...]:
    """Table X: the number of clusters, by scene size."""
    cambridge_ms = _pair("cambridge", "MS-Transformer", 0, "m")
    return (
        Claim(
            "outdoor_clusters_help",
            "in large scenes a few clusters help position (K = 2 beats no clusters)",
            f"Table X (Cambridge, w/o init) {_ablation('cambridge', 0)}; Table II MS-T {cambridge_ms}",
            "c2f_k2",
            "ms_transformer",
            "position",
            "negative",
            scenes="outdoor",
        ),
        Claim(
            "outdoor_many_clusters_hurt",
            "in large scenes many clusters hurt position (K = 8 worse than K = 2)",
            f"Table X (Cambridge, w/o init) {_ablation('cambridge', 0)}",
            "c2f_k8",
            "c2f_k2",
            "position",
            "positive",
            scenes="outdoor",
        ),
        Claim(
            "indoor_one_cluster_best",
            "in small scenes one position cluster is best (K = 1 beats K = 4)",
            f"Table X (7-Scenes, w/o init) {_ablation('7scenes', 0)}",
            "c2f_k1q2",
            f"c2f_k{main_clusters}",
            "position",
            "negative",
            scenes="indoor",
        ),
    )


def _scene_claim() -> Claim:
    """The scene-classification accuracy quoted beside Table V."""
    return Claim(
        "scene_classification",
        f"scene classification is near perfect (here: mean per-scene accuracy above {SCENE_ACCURACY_BAR:.0%})",
        f"text beside Table V: {paper.SCENE_CLASSIFICATION_ACCURACY_PERCENT}% on average across scenes",
        "c2f_init",
        None,
        "scene_accuracy",
        "positive",
        threshold=SCENE_ACCURACY_BAR,
    )


def scene_groups(study: dict) -> dict[str, list[int]]:
    """Indices of the study's scenes in each group (``all``, ``outdoor``, ``indoor``)."""
    names, extent = study["scene_names"], study["scene_extent_m"]
    outdoor = [i for i, name in enumerate(names) if extent[name] > OUTDOOR_EXTENT_M]
    return {
        "all": list(range(len(names))),
        "outdoor": outdoor,
        "indoor": [i for i in range(len(names)) if i not in outdoor],
    }


def _errors(study: dict, method: str, protocol: str, statistic: str, seeds) -> np.ndarray:
    """seeds × images of ``method``'s per-image values (MS-Transformer: 'ours' is 'authors')."""
    rows = {run["seed"]: run for run in study["runs"][method]}
    values = []
    for seed in seeds:
        report = rows[seed].get(protocol, rows[seed]) if protocol == "authors" else rows[seed]
        values.append(report["errors"][ERRORS[statistic]])
    return np.asarray(values, dtype=np.float64)


def measure_claim(study: dict, claim: Claim, protocol: str, resamples: int) -> dict:
    """Our difference for ``claim`` under ``protocol``: estimate, intervals, verdict."""
    seeds = sorted({run["seed"] for run in study["runs"][claim.a]})
    if claim.b is not None:
        seeds = sorted(set(seeds) & {run["seed"] for run in study["runs"][claim.b]})
    scene_ids = np.asarray(study["test_scene_ids"])
    keep = np.isin(scene_ids, scene_groups(study)[claim.scenes])
    a = _errors(study, claim.a, protocol, claim.statistic, seeds)[:, keep]
    b = (
        np.full_like(a, claim.threshold)
        if claim.b is None
        else _errors(study, claim.b, protocol, claim.statistic, seeds)[:, keep]
    )
    ids = scene_ids[keep]
    statistic = average_of_scene_means if claim.statistic == "scene_accuracy" else average_of_scene_medians
    per_seed = [statistic(x, ids) - statistic(y, ids) for x, y in zip(a, b, strict=True)]
    images = paired_bootstrap_interval(a, b, ids, resamples=resamples, statistic=statistic)
    intervals = [images] + ([t_interval(per_seed)] if len(seeds) > 1 else [])
    return {
        "seeds": seeds,
        "per_seed": per_seed,
        "a": float(np.mean([statistic(x, ids) for x in a])),
        "b": float(np.mean([statistic(y, ids) for y in b])),
        "estimate": images.estimate,
        "image_interval": images.to_dict(),
        "seed_interval": intervals[1].to_dict() if len(intervals) > 1 else None,
        "verdict": combined_verdict(intervals, claim.direction),
    }


def claims_table(study: dict) -> list[dict]:
    """Every claim whose rows the study ran, under both protocols (scene accuracy: one), and the
    scaling claim from ``study["scaling"]``."""
    resamples = RESAMPLES["quick" if study["quick"] else "full"]
    rows = []
    for claim in claims(study["main_clusters"]):
        if claim.a not in study["runs"] or (claim.b is not None and claim.b not in study["runs"]):
            continue
        protocols = ("ours",) if claim.statistic == "scene_accuracy" else PROTOCOLS
        row = {**asdict(claim), "unit": UNITS[claim.statistic], "labels": [study["labels"][claim.a]]}
        if claim.b is not None:
            row["labels"].append(study["labels"][claim.b])
        row["results"] = {protocol: measure_claim(study, claim, protocol, resamples) for protocol in protocols}
        rows.append(row)
    if "scaling" in study:
        rows.append(scaling_claim(study["scaling"]))
    return rows


def scaling_claim(scaling: dict) -> dict:
    """The claim that runtime and size stay nearly flat from 1 to 100 scenes (Table XI)."""
    one, hundred = paper.SCALABILITY[1][2], paper.SCALABILITY[100][2]
    growth = scaling["runtime_growth_100"]
    size = scaling["size_growth_100"]
    # growth − FLAT_GROWTH must be negative; the size is exact (an interval of zero width)
    runtime = Interval(
        growth["estimate"] - FLAT_GROWTH, growth["low"] - FLAT_GROWTH, growth["high"] - FLAT_GROWTH, scaling["repeats"]
    )
    size_margin = Interval(size - FLAT_GROWTH, size - FLAT_GROWTH, size - FLAT_GROWTH, 1)
    return {
        "key": "scaling",
        "text": (
            f"runtime and size stay nearly flat in the number of scenes (here: under {FLAT_GROWTH:.0%} growth "
            "from 1 to 100)"
        ),
        "evidence": (
            f"Table XI (2 layers): {one[0]} ms / {one[1]} MB at 1 scene, {hundred[0]} ms / {hundred[1]} MB at 100, "
            f"{paper.SCALABILITY[1000][2][0]} ms / {paper.SCALABILITY[1000][2][1]} MB at 1000"
        ),
        "paper_claim": True,
        "results": {"ours": {**scaling, "verdict": combined_verdict([runtime, size_margin], "negative")}},
    }


def scaling_check(config, quick: bool = False, scene_counts=(1, 100, 1000)) -> dict:
    """Size and batch-1 runtime of the study's architecture (``config.model``, random weights, at
    ``config.crop``) for each number of scenes; the runtime growth from 1 to 100 scenes as the
    ratio of interleaved timings, with a t-interval over the pairs of its logarithm."""
    repeats = 5 if quick else 30
    models = {}
    for count in scene_counts:
        torch.manual_seed(0)
        models[count] = C2FMSTransformer(replace(config.model, num_scenes=count)).eval()
    image = torch.rand(1, 3, config.crop, config.crop)
    seconds = {count: [] for count in scene_counts}
    with torch.inference_mode():
        for count in scene_counts:
            models[count](image)  # warm-up
        for _ in range(repeats):
            for count in scene_counts:
                began = time.perf_counter()
                models[count](image)
                seconds[count].append(time.perf_counter() - began)
    ratio = t_interval(np.log(np.asarray(seconds[100]) / np.asarray(seconds[1])))
    sizes = {count: model_size(models[count]) for count in scene_counts}
    return {
        "scene_counts": list(scene_counts),
        "ms": {str(c): 1000 * float(np.median(seconds[c])) for c in scene_counts},
        "parameters": {str(c): sizes[c][0] for c in scene_counts},
        "megabytes": {str(c): sizes[c][1] for c in scene_counts},
        "repeats": repeats,
        "runtime_growth_100": {
            "estimate": math.expm1(ratio.estimate),
            "low": math.expm1(ratio.low),
            "high": math.expm1(ratio.high),
        },
        "size_growth_100": sizes[100][1] / sizes[1][1] - 1,
    }


def _interval_text(interval: dict | None, unit: str) -> str:
    if interval is None:
        return "n/a (1 seed)"
    return f"[{interval['low']:+.2f}, {interval['high']:+.2f}]{unit}"


def format_claims(rows: list[dict]) -> str:
    """The claims table as text: the paper's evidence, our difference with its intervals, verdict."""
    lines = ["claims of the paper on this benchmark (difference a − b; 95 % intervals over test images and over seeds)"]
    for number, row in enumerate(rows, 1):
        lines.append(f"{number}. {row['text']}{'' if row['paper_claim'] else '  [our control]'}")
        lines.append(f"   paper: {row['evidence']}")
        if row["key"] == "scaling":
            result = row["results"]["ours"]
            growth, counts = result["runtime_growth_100"], result["scene_counts"]
            ms = " / ".join(f"{result['ms'][str(c)]:.1f}" for c in counts)
            megabytes = " / ".join(f"{result['megabytes'][str(c)]:.2f}" for c in counts)
            lines.append(
                f"   ours: {ms} ms and {megabytes} MB at {' / '.join(map(str, counts))} scenes; growth 1 → 100: "
                f"runtime {growth['estimate']:+.1%} [{growth['low']:+.1%}, {growth['high']:+.1%}], size "
                f"{result['size_growth_100']:+.1%}  → {result['verdict']}"
            )
            continue
        pair = " − ".join(row["labels"]) + ("" if row["b"] is not None else f" − {row['threshold']:g}")
        lines.append(f"   ours: {pair}, {row['statistic']}, {row['scenes']} scenes")
        for protocol, result in row["results"].items():
            unit = row["unit"]
            lines.append(
                f"     {protocol:8s} {result['a']:.3f} vs {result['b']:.3f}: {result['estimate']:+.3f}{unit}  images "
                f"{_interval_text(result['image_interval'], unit)}  seeds ({len(result['seeds'])}) "
                f"{_interval_text(result['seed_interval'], unit)}  → {result['verdict']}"
            )
    return "\n".join(lines)


def _result_cell(row: dict, protocol: str) -> str:
    result = row["results"].get(protocol)
    if result is None:
        return "—"
    if row["key"] == "scaling":
        growth = result["runtime_growth_100"]
        return (
            f"1 → 100 scenes: runtime {growth['estimate']:+.1%} [{growth['low']:+.1%}, {growth['high']:+.1%}], "
            f"size {result['size_growth_100']:+.1%}: **{result['verdict']}**"
        )
    unit = row["unit"] and f" {row['unit']}".replace(" °", "°")
    image, seed = result["image_interval"], result["seed_interval"]
    seeds = f"seeds [{seed['low']:+.2f}, {seed['high']:+.2f}]" if seed else "1 seed"
    value = (
        f"{result['a']:.1%} (bar {row['threshold']:.0%})" if row["b"] is None else f"{result['estimate']:+.2f}{unit}"
    )
    return f"{value} (difference: images [{image['low']:+.2f}, {image['high']:+.2f}], {seeds}): **{result['verdict']}**"


def claims_markdown(rows: list[dict]) -> str:
    """The claims table as Markdown (the README's, generated from the committed study)."""
    lines = [
        "| # | the paper's claim | paper | ours, authors' protocol | ours, image only |",
        "|---|---|---|---|---|",
    ]
    for number, row in enumerate(rows, 1):
        text = row["text"] + ("" if row["paper_claim"] else " *(our control, not a claim of the paper)*")
        cells = [str(number), text, row["evidence"], _result_cell(row, "authors"), _result_cell(row, "ours")]
        lines.append("| " + " | ".join(cell.replace("|", "/") for cell in cells) + " |")
    return "\n".join(lines)
