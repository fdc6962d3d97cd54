"""The paper's claims, each tested on the accuracy study's runs with intervals and a verdict.

One row per claim that the paper makes (and one budget control of ours, marked as such). Each
row says where the paper makes it: sentences quoted verbatim from the LaTeX source with their
line and section (:data:`c2f.study.paper.QUOTES`), or, where only a table makes it, "our reading
of Table N". It carries the paper's numbers behind it (:mod:`c2f.study.paper`). Where the text
and a table disagree (Table X on Cambridge: the text's k = 4 is not the table's best), each gets
its own row and its own verdict.

Ours is the paired difference a − b of a statistic (the average over scenes of the per-scene
median error, or of the scene accuracy) between two rows of the study, on the seeds both ran and
the same test images, with two intervals (:mod:`c2f.study.intervals`):

* over seeds, a Student-t interval of the per-seed differences (only where both rows ran two or
  more seeds: with one seed there is no estimate of training randomness at all);
* over test images, a paired bootstrap stratified by scene (the same draw for both rows and for
  every seed).

Three kinds of claim:

* ``direction`` "negative" / "positive": a has the lower / higher error. The verdict
  (:func:`c2f.study.intervals.combined_verdict`) is "holds" only when every 95 % interval lies on
  that side, "does not hold" when every one lies on the other.
* "equivalent" (parity: "level", "similar"): two one-sided tests, every 90 % interval inside
  ±margin. The margin is ``MARGIN_FRACTION`` of b's own value on the same scenes (``MARGIN_RULE``
  says why).
* ``by_scene="count"`` ("in most of the scenes"): each scene gets its own verdict, from the
  intervals of that scene's median difference, and the claim holds when more than half of the
  scenes hold (:func:`c2f.study.intervals.count_verdict`). ``by_scene="report"`` attaches the
  same per-scene verdicts to a claim judged on the average.

c2f rows are compared under both protocols: ``authors`` is how the paper's c2f numbers were
measured, ``ours`` is what a query without ground truth gets (for MS-Transformer and the
per-scene APRs the two are the same).

Scene groups: a scene is *outdoor* when the box around its training cameras has a diagonal over
``OUTDOOR_EXTENT_M`` (the bench's courtyard, plaza and street, of Cambridge scale), else *indoor*
(its rooms and hall, of 7-Scenes scale).

The last claim, runtime and size nearly flat in the number of scenes, is measured on the study's
own architecture by :func:`scaling_check`.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch

from c2f.model import C2FMSTransformer, model_size
from c2f.study import paper
from c2f.study.intervals import (
    CONFIDENCE,
    EQUIVALENCE_CONFIDENCE,
    Interval,
    average_of_scene_means,
    average_of_scene_medians,
    combined_verdict,
    count_verdict,
    paired_bootstrap_interval,
    t_interval,
)

OUTDOOR_EXTENT_M = 20.0
SCENE_ACCURACY_BAR = 0.95  # what "near perfect" is taken to mean here (the paper reports 98.9 %)
FLAT_GROWTH = 0.10  # "nearly flat": under 10 % growth from 1 to 100 scenes (Table XI: 4 % / 0.5 %)
MARGIN_FRACTION = 0.10
MARGIN_RULE = (
    f"±{MARGIN_FRACTION:.0%} of b's own value on the same scenes (mean over seeds): the paper prints its errors "
    "to 0.01 m and 0.01°, finer than this benchmark resolves, so a rounding margin would test nothing; a share of "
    "the reference row's error is stated once and used for every parity claim (for scale: Table X calls "
    "differences of 14 % and 33 % 'similar')"
)
RESAMPLES = {"full": 2000, "quick": 200}
PROTOCOLS = ("authors", "ours")
ERRORS = {"position": "position_m", "orientation": "orientation_deg", "scene_accuracy": "scene_correct"}
UNITS = {"position": "m", "orientation": "°", "scene_accuracy": ""}
MS, C2F, SCRATCH = "MS-Transformer", "c2f-MS-Transformer", "c2f-MS-Transformer w/o init"


def _pair(dataset: str, method: str, index: int) -> str:
    value = paper.median_error(dataset, method)[index]
    return f"{value:.2f}{' m' if index == 0 else '°'}"


def _versus(a: str, b: str, index: int) -> str:
    return "; ".join(
        f"{paper.TABLE[dataset]} ({name}) {_pair(dataset, a, index)} vs {_pair(dataset, b, index)}"
        for dataset, name in (("cambridge", "Cambridge"), ("7scenes", "7-Scenes"))
    )


def _scene_count(a: str, b: str, index: int) -> str:
    """How many scenes of Tables II and III give ``a`` the lower, the same, the higher error."""
    lower = level = higher = 0
    for dataset in ("cambridge", "7scenes"):
        for scene in paper.SCENES[dataset]:
            x, y = paper.median_error(dataset, a, scene)[index], paper.median_error(dataset, b, scene)[index]
            lower, level, higher = lower + (x < y), level + (x == y), higher + (x > y)
    total = lower + level + higher
    return f"Tables II and III, per scene: lower in {lower} of {total} scenes, level in {level}, higher in {higher}"


def _ablation(dataset: str, index: int) -> str:
    unit = " m" if index == 0 else "°"
    return ", ".join(
        f"{kx}/{kq}: {values[dataset][index]:.2f}{unit}"
        for (kx, kq), values in sorted(paper.CLUSTER_ABLATION.items())
        if dataset in values
    )


def _ablation_gap(dataset: str, a: tuple[int, int], b: tuple[int, int]) -> str:
    """Table X's own position difference of setting a against b, in metres and in b's share."""
    x, y = paper.CLUSTER_ABLATION[a][dataset][0], paper.CLUSTER_ABLATION[b][dataset][0]
    return f"Table X's own {a[0]}/{a[1]} − {b[0]}/{b[1]}: {x - y:+.2f} m ({(x - y) / y:+.0%} of {b[0]}/{b[1]})"


@dataclass(frozen=True)
class Claim:
    """One claim: the paper's ``direction`` for ``statistic``(a) − ``statistic``(b) on ``scenes``
    (b None: a against ``threshold``). ``quotes``: keys of :data:`c2f.study.paper.QUOTES` that state
    it; without any, ``reading`` says which table it is read off."""

    key: str
    text: str
    quotes: tuple[str, ...]
    reading: str | None
    evidence: str
    a: str
    b: str | None
    statistic: str
    direction: str
    scenes: str = "all"
    threshold: float | None = None
    by_scene: str = ""
    paper_claim: bool = True


def claims(main_clusters: int) -> tuple[Claim, ...]:
    """The claims, their words and numbers read from :mod:`c2f.study.paper`; ``main_clusters``: the
    study's K of its "w/o init" and initialised rows."""
    return (*_main_claims(main_clusters), *_cluster_claims(main_clusters), _scene_claim())


def source_text(claim: Claim | dict) -> str:
    """Where the paper makes a claim: its quoted sentences with line and section, or the reading."""
    row = asdict(claim) if isinstance(claim, Claim) else claim
    quoted = [
        f"“{paper.QUOTES[key][2]}” (line {paper.QUOTES[key][0]}, {paper.QUOTES[key][1]})" for key in row["quotes"]
    ]
    return "; ".join(quoted) if quoted else row["reading"]


def _main_claims(k: int) -> tuple[Claim, ...]:
    """Section IV-B (Tables II, III, V): c2f initialised, and from scratch, against MS-Transformer
    and the single-scene APRs."""
    scratch = f"c2f_k{k}"
    return (
        Claim(
            "init_position",
            "initialised from MS-Transformer, c2f has a lower average position error than MS-Transformer",
            ("lowest_average_position",),
            None,
            _versus(C2F, MS, 0),
            "c2f_init",
            "ms_transformer",
            "position",
            "negative",
        ),
        Claim(
            "init_position_same_budget",
            "the same, against MS-Transformer trained again for the initialised c2f's schedule",
            (),
            "not in the paper: our control for the initialised row's extra training",
            "—",
            "c2f_init",
            "ms_transformer_longer",
            "position",
            "negative",
            paper_claim=False,
        ),
        Claim(
            "init_position_most_scenes",
            "initialised c2f has a lower position error than MS-Transformer in most scenes",
            ("most_scenes",),
            None,
            _scene_count(C2F, MS, 0),
            "c2f_init",
            "ms_transformer",
            "position",
            "negative",
            by_scene="count",
        ),
        Claim(
            "init_orientation_most_scenes",
            "initialised c2f has a lower orientation error than MS-Transformer in most scenes",
            ("most_scenes",),
            None,
            f"{_scene_count(C2F, MS, 1)}; averages {_versus(C2F, MS, 1)}",
            "c2f_init",
            "ms_transformer",
            "orientation",
            "negative",
            by_scene="count",
        ),
        Claim(
            "scratch_position_level",
            "trained from scratch (w/o init), c2f is level with MS-Transformer in position",
            (),
            "our reading of Tables II and III (the text never compares this row with MS-Transformer)",
            _versus(SCRATCH, MS, 0),
            scratch,
            "ms_transformer",
            "position",
            "equivalent",
        ),
        Claim(
            "single_scene_position",
            "initialised c2f has a lower average position error than single-scene APRs (one per scene)",
            ("abstract_single_scene", "table_v_single_scene"),
            None,
            "Table V: single-scene APR "
            + ", ".join(
                f"{paper.MULTI_DATASET['Single-scene APR (PoseNetLearn)'][d][0]:.2f} m vs c2f multi-scene "
                f"{paper.MULTI_DATASET['c2f-MS-Transformer multi-scene'][d][0]:.2f} m ({name})"
                for d, name in (("cambridge", "Cambridge"), ("7scenes", "7-Scenes"))
            ),
            "c2f_init",
            "posenet",
            "position",
            "negative",
        ),
    )


def _cluster_claims(k: int) -> tuple[Claim, ...]:
    """Section IV-D, the number of clusters (Table X, from scratch), by scene size."""
    return (*_division_claims(k), *_table_x_claims(k), *_indoor_claims(k))


def _division_claims(k: int) -> tuple[Claim, ...]:
    """Section IV-D on dividing a scene at all: the clusters against none (MS-Transformer)."""
    main = f"c2f_k{k}"
    return (
        Claim(
            "clusters_orientation",
            "trained from scratch, the clusters improve orientation over MS-Transformer (K = 4 vs none), "
            "less consistently across scenes",
            ("division_orientation",),
            None,
            f"Table X has no K = 0 row; {_versus(SCRATCH, MS, 1)} (w/o init vs MS-T: the tables read the other way)",
            main,
            "ms_transformer",
            "orientation",
            "negative",
            by_scene="report",
        ),
        Claim(
            "scratch_orientation_tables",
            "trained from scratch, c2f has a higher orientation error than MS-Transformer",
            (),
            "our reading of Tables II and III (the text, line 1117, says the clusters improve orientation)",
            _versus(SCRATCH, MS, 1),
            main,
            "ms_transformer",
            "orientation",
            "positive",
        ),
        Claim(
            "outdoor_partitioning_helps",
            "in large scenes the clusters help position (K = 4 from scratch vs MS-Transformer)",
            ("partitioning_helps",),
            None,
            f"Table X has no K = 0 row; Table II (Cambridge) w/o init {_pair('cambridge', SCRATCH, 0)} vs MS-T "
            f"{_pair('cambridge', MS, 0)}",
            main,
            "ms_transformer",
            "position",
            "negative",
            scenes="outdoor",
        ),
    )


def _table_x_claims(k: int) -> tuple[Claim, ...]:
    """Table X's settings against each other; the text's and the table's readings of Cambridge
    apart where they disagree."""
    main = f"c2f_k{k}"
    table_x = f"Table X (Cambridge, w/o init) {_ablation('cambridge', 0)}"
    return (
        Claim(
            "outdoor_k4_beats_k2",
            "in large scenes K = 4 has a lower position error than K = 2 (the text's 'k=4 yields the best')",
            ("k4_best",),
            None,
            f"{table_x}: the table disagrees, 2/2 is lower",
            main,
            "c2f_k2",
            "position",
            "negative",
            scenes="outdoor",
        ),
        Claim(
            "outdoor_k2_beats_k4",
            "in large scenes K = 2 has a lower position error than K = 4 (the table's best)",
            (),
            "our reading of Table X (Cambridge: 2/2 has the lowest position error; the text says k = 4)",
            table_x,
            "c2f_k2",
            main,
            "position",
            "negative",
            scenes="outdoor",
        ),
        Claim(
            "outdoor_k4_beats_k8",
            "in large scenes K = 4 has a lower position error than K = 8 (text and table agree)",
            ("k4_best",),
            None,
            table_x,
            main,
            "c2f_k8",
            "position",
            "negative",
            scenes="outdoor",
        ),
        *(
            Claim(
                f"outdoor_k{other}_similar",
                f"in large scenes K = {other} is level with K = 4 in position ('similar performance')",
                ("others_similar",),
                None,
                _ablation_gap("cambridge", (other, other), (4, 4)),
                f"c2f_k{other}",
                main,
                "position",
                "equivalent",
                scenes="outdoor",
            )
            for other in (2, 8)
        ),
    )


def _indoor_claims(k: int) -> tuple[Claim, ...]:
    """Table X on 7-Scenes: one position cluster (1/2, its chosen row) against 2/2 and the study's K."""
    seven = _ablation("7scenes", 0)
    return tuple(
        Claim(
            f"indoor_one_cluster_beats_k{other}",
            f"in small scenes one position cluster (Kx/Kq = 1/2) beats {other}/{other} in position",
            ("one_cluster_best",),
            None,
            f"Table X (7-Scenes, w/o init) {seven}",
            "c2f_k1q2",
            f"c2f_k{other}",
            "position",
            "negative",
            scenes="indoor",
        )
        for other in (2, k)
    )


def _scene_claim() -> Claim:
    """The scene-classification accuracy quoted beside Table V."""
    return Claim(
        "scene_classification",
        f"scene classification is near perfect (here: mean per-scene accuracy above {SCENE_ACCURACY_BAR:.0%})",
        ("scene_classification",),
        None,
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
    """seeds × images of ``method``'s per-image values (rows without clusters: 'authors' is 'ours')."""
    rows = {run["seed"]: run for run in study["runs"][method]}
    values = []
    for seed in seeds:
        report = rows[seed].get(protocol, rows[seed]) if protocol == "authors" else rows[seed]
        values.append(report["errors"][ERRORS[statistic]])
    return np.asarray(values, dtype=np.float64)


def _difference(a, b, ids, statistic, resamples: int, confidence: float) -> tuple[dict, list[Interval]]:
    """The paired difference of ``statistic`` (seeds × images ``a`` and ``b`` on scenes ``ids``):
    per seed, its mean, both sides' values, and the intervals over images and (two seeds or more) seeds."""
    per_seed = [statistic(x, ids) - statistic(y, ids) for x, y in zip(a, b, strict=True)]
    images = paired_bootstrap_interval(a, b, ids, resamples=resamples, statistic=statistic, confidence=confidence)
    intervals = [images] + ([t_interval(per_seed, confidence=confidence)] if len(a) > 1 else [])
    result = {
        "per_seed": per_seed,
        "a": float(np.mean([statistic(x, ids) for x in a])),
        "b": float(np.mean([statistic(y, ids) for y in b])),
        "estimate": images.estimate,
        "image_interval": images.to_dict(),
        "seed_interval": intervals[1].to_dict() if len(intervals) > 1 else None,
    }
    return result, intervals


def measure_claim(study: dict, claim: Claim, protocol: str, resamples: int) -> dict:
    """Our difference for ``claim`` under ``protocol``: estimate, intervals, margin, verdict, and
    for ``by_scene`` claims every scene's own difference and verdict."""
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
    confidence = EQUIVALENCE_CONFIDENCE if claim.direction == "equivalent" else CONFIDENCE
    result, intervals = _difference(a, b, ids, statistic, resamples, confidence)
    margin = MARGIN_FRACTION * abs(result["b"]) if claim.direction == "equivalent" else None
    result = {"seeds": seeds, **result, "confidence": confidence, "margin": margin}
    result["verdict"] = combined_verdict(intervals, claim.direction, margin)
    if claim.by_scene:
        result["by_scene"] = {}
        for scene in np.unique(ids):
            inside = ids == scene
            scene_result, scene_intervals = _difference(
                a[:, inside], b[:, inside], ids[inside], statistic, resamples, confidence
            )
            scene_result["verdict"] = combined_verdict(scene_intervals, claim.direction, margin)
            result["by_scene"][study["scene_names"][scene]] = scene_result
        verdicts = [row["verdict"] for row in result["by_scene"].values()]
        result["verdict_counts"] = dict(Counter(verdicts))
        if claim.by_scene == "count":
            result["verdict"] = count_verdict(verdicts)
    return result


def claims_table(study: dict) -> list[dict]:
    """Every claim whose rows the study ran, under both protocols (scene accuracy: one), and the
    scaling claim from ``study["scaling"]``."""
    resamples = RESAMPLES["quick" if study["quick"] else "full"]
    rows = []
    for claim in claims(study["main_clusters"]):
        if claim.a not in study["runs"] or (claim.b is not None and claim.b not in study["runs"]):
            continue
        protocols = ("ours",) if claim.statistic == "scene_accuracy" else PROTOCOLS
        row = {**asdict(claim), "source": source_text(claim), "unit": UNITS[claim.statistic]}
        row["labels"] = [study["labels"][claim.a]] + ([study["labels"][claim.b]] if claim.b is not None else [])
        if claim.direction == "equivalent":
            row["margin_rule"] = MARGIN_RULE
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
    quotes = ("memory_flat", "runtime_flat")
    return {
        "key": "scaling",
        "text": (
            f"runtime and size stay nearly flat in the number of scenes (here: under {FLAT_GROWTH:.0%} growth "
            "from 1 to 100)"
        ),
        "quotes": list(quotes),
        "reading": None,
        "source": source_text({"quotes": quotes, "reading": None}),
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
