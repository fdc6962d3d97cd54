"""Uncertainty of a comparison: paired differences with 95 % intervals, and the verdict they allow.

Two methods compared on the same seeds and the same test images give paired differences. Two
sources of chance are measured separately:

* seeds (training randomness): a Student-t interval over the per-seed differences of the
  statistic (:func:`t_interval`); with one seed there is no interval (infinite width);
* test images (which views happened to be held out): a bootstrap of the images, resampled
  within each scene and identically for both methods (:func:`paired_bootstrap_interval`).

A claim *holds* only when its interval lies entirely on the side the paper says, *does not
hold* when it lies entirely on the other side, and is *inconclusive* otherwise
(:func:`verdict`). Agreeing in sign on a few seeds is not enough: under no effect at all, two
seeds agree half the time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95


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
    order); each resample draws every scene's images with replacement, the same draw for both
    methods, so what is compared stays paired.
    """
    errors_a = np.asarray(errors_a, dtype=np.float64)
    errors_b = np.asarray(errors_b, dtype=np.float64)
    scene_ids = np.asarray(scene_ids)
    if not (errors_a.shape == errors_b.shape == scene_ids.shape) or errors_a.ndim != 1:
        raise ValueError(
            f"paired errors need equal 1-D shapes, got {errors_a.shape}, {errors_b.shape}, {scene_ids.shape}"
        )
    rng = np.random.default_rng(seed)
    rows_of = [np.nonzero(scene_ids == scene)[0] for scene in np.unique(scene_ids)]
    differences = np.empty(resamples)
    for index in range(resamples):
        rows = np.concatenate([rng.choice(rows, size=len(rows), replace=True) for rows in rows_of])
        differences[index] = statistic(errors_a[rows], scene_ids[rows]) - statistic(errors_b[rows], scene_ids[rows])
    low, high = np.quantile(differences, [0.5 - confidence / 2, 0.5 + confidence / 2])
    estimate = statistic(errors_a, scene_ids) - statistic(errors_b, scene_ids)
    return Interval(float(estimate), float(low), float(high), len(errors_a), confidence)


def verdict(interval: Interval, paper_says: str) -> str:
    """``"holds"``, ``"does not hold"`` or ``"inconclusive"`` for a difference (a − b) that the
    paper says is ``"negative"`` (a has the lower error) or ``"positive"``."""
    if paper_says not in ("negative", "positive"):
        raise ValueError(f"paper_says must be 'negative' or 'positive', got {paper_says!r}")
    if not interval.excludes_zero():
        return "inconclusive"
    agrees = interval.high < 0 if paper_says == "negative" else interval.low > 0
    return "holds" if agrees else "does not hold"
