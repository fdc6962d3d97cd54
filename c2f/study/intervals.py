"""Uncertainty of a comparison: paired differences with 95 % intervals, and the verdict they allow.

Two methods compared on the same seeds and the same test images give paired differences. Two
sources of chance are measured separately:

* seeds (training randomness): a Student-t interval over the per-seed differences of the
  statistic (:func:`t_interval`); with one seed there is no interval (infinite width);
* test images (which views happened to be held out): a bootstrap of the images, resampled
  within each scene and identically for both methods (:func:`paired_bootstrap_interval`).

A claim that one method has the lower error *holds* only when its interval lies entirely on
the side the paper says, *does not hold* when it lies entirely on the other side, and is
*inconclusive* otherwise (:func:`verdict`). Agreeing in sign on a few seeds is not enough: under
no effect at all, two seeds agree half the time.

A claim of parity ("level with", "similar") is a claim that the difference is small, so it is
tested as equivalence within a stated margin (:func:`equivalence_verdict`): two one-sided tests
at 5 % each, i.e. the 90 % interval (``EQUIVALENCE_CONFIDENCE``) inside ±margin. Failing to find
a difference is not evidence of parity; only a narrow interval near zero is.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
#: Two one-sided tests at 5 % each: the difference lies inside ±margin when the 90 % interval does.
EQUIVALENCE_CONFIDENCE = 0.90


@dataclass(frozen=True)
class Interval:
    """An estimate with its ``confidence`` interval [low, high] from ``n`` samples."""

    estimate: float
    low: float
    high: float
    n: int
    confidence: float = CONFIDENCE

    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0

    def to_dict(self) -> dict:
        return {
            "estimate": self.estimate,
            "low": self.low,
            "high": self.high,
            "n": self.n,
            "confidence": self.confidence,
        }


def t_interval(values, confidence: float = CONFIDENCE) -> Interval:
    """Mean of ``values`` ± t(confidence, n − 1) · s / √n; infinite for fewer than two values."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or len(values) == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"t_interval needs a non-empty 1-D array of finite values, got {values!r}")
    mean = float(values.mean())
    if len(values) < 2:
        return Interval(mean, -math.inf, math.inf, len(values), confidence)
    half = float(stats.t.ppf(0.5 + confidence / 2, len(values) - 1) * values.std(ddof=1) / math.sqrt(len(values)))
    return Interval(mean, mean - half, mean + half, len(values), confidence)


def average_of_scene_medians(errors: np.ndarray, scene_ids: np.ndarray) -> float:
    """The paper's statistic: the median error of each scene, averaged over the scenes."""
    return float(np.mean([np.median(errors[scene_ids == scene]) for scene in np.unique(scene_ids)]))


def average_of_scene_means(values: np.ndarray, scene_ids: np.ndarray) -> float:
    """The mean of each scene's values (e.g. 1 for a correct scene, 0 otherwise), averaged over scenes."""
    return float(np.mean([np.mean(values[scene_ids == scene]) for scene in np.unique(scene_ids)]))


def paired_bootstrap_interval(
    errors_a,
    errors_b,
    scene_ids,
    resamples: int = 2000,
    confidence: float = CONFIDENCE,
    seed: int = 0,
    statistic=average_of_scene_medians,
) -> Interval:
    """Percentile-bootstrap interval of ``statistic(a) − statistic(b)`` over test images.

    ``errors_a`` and ``errors_b`` are per-image errors of two methods on the same images (same
    order): 1-D, or 2-D with one row per seed (the difference is then averaged over the seeds).
    Each resample draws every scene's images with replacement, the same draw for both methods
    and every seed, so what is compared stays paired.
    """
    errors_a = np.atleast_2d(np.asarray(errors_a, dtype=np.float64))
    errors_b = np.atleast_2d(np.asarray(errors_b, dtype=np.float64))
    scene_ids = np.asarray(scene_ids)
    if errors_a.shape != errors_b.shape or errors_a.ndim != 2 or errors_a.shape[1:] != scene_ids.shape:
        raise ValueError(
            f"paired errors need equal shapes (seeds × images, or images) over the same images, got "
            f"{errors_a.shape}, {errors_b.shape} and scene ids {scene_ids.shape}"
        )

    rng = np.random.default_rng(seed)
    rows_of = [np.nonzero(scene_ids == scene)[0] for scene in np.unique(scene_ids)]
    # every resample's rows, scene after scene: (resamples, images)
    drawn = np.array(
        [np.concatenate([rng.choice(rows, size=len(rows), replace=True) for rows in rows_of]) for _ in range(resamples)]
    )
    if statistic in _PER_SCENE:
        draws = _batched_difference(errors_a, errors_b, drawn, [len(rows) for rows in rows_of], _PER_SCENE[statistic])
    else:
        draws = np.array([_difference(errors_a, errors_b, scene_ids, rows, statistic) for rows in drawn])
    low, high = np.quantile(draws, [0.5 - confidence / 2, 0.5 + confidence / 2])
    estimate = _difference(errors_a, errors_b, scene_ids, np.arange(len(scene_ids)), statistic)
    return Interval(estimate, float(low), float(high), errors_a.shape[1], confidence)


#: The statistics that reduce each scene's values and average the scenes: their bootstrap is
#: computed for all resamples at once (the same numbers as one resample at a time, minutes faster).
_PER_SCENE = {average_of_scene_medians: np.median, average_of_scene_means: np.mean}
_CHUNK = 256  # resamples reduced at once: bounds the memory to seeds × 256 × a scene's images


def _difference(errors_a, errors_b, scene_ids, rows, statistic) -> float:
    """``statistic`` of a minus b on the images ``rows``, averaged over the seeds (the rows of a and b)."""
    ids = scene_ids[rows]
    pairs = zip(errors_a, errors_b, strict=True)
    return float(np.mean([statistic(a[rows], ids) - statistic(b[rows], ids) for a, b in pairs]))


def _batched_difference(errors_a, errors_b, drawn, scene_sizes, reduce) -> np.ndarray:
    """:func:`_difference` of every resample (row of ``drawn``, its images scene after scene in
    blocks of ``scene_sizes``) for a per-scene ``reduce`` averaged over scenes."""
    blocks = list(itertools.pairwise(np.cumsum([0, *scene_sizes])))

    def statistic(errors, rows):  # seeds × resamples
        return np.mean([reduce(errors[:, rows[:, lo:hi]], axis=-1) for lo, hi in blocks], axis=0)

    chunks = [drawn[start : start + _CHUNK] for start in range(0, len(drawn), _CHUNK)]
    return np.concatenate([(statistic(errors_a, rows) - statistic(errors_b, rows)).mean(axis=0) for rows in chunks])


#: What the paper says about a difference a − b: lower ("negative"), higher ("positive"), or
#: level within a margin ("equivalent", tested by :func:`equivalence_verdict`).
DIRECTIONS = ("negative", "positive", "equivalent")


def verdict(interval: Interval, paper_says: str) -> str:
    """``"holds"``, ``"does not hold"`` or ``"inconclusive"`` for a difference (a − b) that the
    paper says is ``"negative"`` (a has the lower error) or ``"positive"``: zero inside the
    interval is inconclusive (no difference was detected, which is not the same as none)."""
    if paper_says not in DIRECTIONS or paper_says == "equivalent":
        raise ValueError(
            f"paper_says must be 'negative' or 'positive' (parity: equivalence_verdict), got {paper_says!r}"
        )
    if not interval.excludes_zero():
        return "inconclusive"
    return "holds" if (interval.high < 0) == (paper_says == "negative") else "does not hold"


def equivalence_verdict(interval: Interval, margin: float) -> str:
    """Parity of a − b within ``margin`` by two one-sided tests (pass the 90 % interval,
    ``EQUIVALENCE_CONFIDENCE``): ``"holds"`` when the interval lies strictly inside (−margin,
    +margin), ``"does not hold"`` when it lies wholly outside [−margin, +margin] (entirely above
    +margin or below −margin), ``"inconclusive"`` otherwise, touching a bound included."""
    if not (math.isfinite(margin) and margin > 0):
        raise ValueError(f"an equivalence margin must be a finite positive number, got {margin!r}")
    if -margin < interval.low and interval.high < margin:
        return "holds"
    if interval.low > margin or interval.high < -margin:
        return "does not hold"
    return "inconclusive"


def combined_verdict(intervals: list[Interval], paper_says: str, margin: float | None = None) -> str:
    """One verdict from several intervals of the same difference (over seeds, over images):
    a claim holds, or fails, only when every interval says so; otherwise it is inconclusive.
    ``paper_says="equivalent"`` needs the ``margin`` (and 90 % intervals)."""
    if paper_says == "equivalent":
        if margin is None:
            raise ValueError("an equivalence claim needs its margin")
        verdicts = {equivalence_verdict(interval, margin) for interval in intervals}
    else:
        verdicts = {verdict(interval, paper_says) for interval in intervals}
    return verdicts.pop() if len(verdicts) == 1 else "inconclusive"


def count_verdict(verdicts: list[str]) -> str:
    """A claim about *most* of several scenes from each scene's verdict: it holds when more than
    half hold, does not hold when even counting every inconclusive scene as a hold would not
    make more than half, and is inconclusive otherwise."""
    if not verdicts:
        raise ValueError("a count over scenes needs at least one scene's verdict")
    holds, open_ = verdicts.count("holds"), verdicts.count("inconclusive")
    if 2 * holds > len(verdicts):
        return "holds"
    return "does not hold" if 2 * (holds + open_) <= len(verdicts) else "inconclusive"
