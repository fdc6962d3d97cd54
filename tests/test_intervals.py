"""Intervals of paired differences, checked against hand arithmetic and exact cases."""

import math

import numpy as np
import pytest

from c2f.study.intervals import (
    Interval,
    average_of_scene_means,
    average_of_scene_medians,
    combined_verdict,
    paired_bootstrap_interval,
    t_interval,
    verdict,
)


def test_t_interval_is_the_textbook_formula():
    interval = t_interval([1.0, 2.0, 4.0])
    mean, sd = 7 / 3, math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2)
    half = 4.302652729911275 * sd / math.sqrt(3)  # Student t, 2 degrees of freedom, 97.5 %
    assert interval.estimate == pytest.approx(mean)
    assert (interval.low, interval.high) == pytest.approx((mean - half, mean + half))
    single = t_interval([0.3])
    assert single.low == -math.inf and single.high == math.inf and not single.excludes_zero()
    with pytest.raises(ValueError):
        t_interval([1.0, float("nan")])


def test_paired_bootstrap_of_a_constant_shift_is_that_shift():
    rng = np.random.default_rng(0)
    scenes = np.repeat([0, 1, 2], [7, 5, 9])
    errors = rng.gamma(2.0, size=len(scenes))
    shifted = paired_bootstrap_interval(errors, errors + 0.25, scenes, resamples=200)
    assert shifted.estimate == pytest.approx(-0.25) and shifted.low == pytest.approx(-0.25)
    assert shifted.high == pytest.approx(-0.25)  # paired resampling: the shift survives every draw
    same = paired_bootstrap_interval(errors, errors, scenes, resamples=200)
    assert (same.low, same.high) == (0.0, 0.0) and not same.excludes_zero()


def test_paired_bootstrap_covers_the_estimate_and_widens_with_noise():
    rng = np.random.default_rng(1)
    scenes = np.repeat([0, 1], 40)
    a = rng.normal(1.0, 0.1, 80)
    quiet = paired_bootstrap_interval(a, a + rng.normal(0.5, 0.01, 80), scenes, resamples=500)
    noisy = paired_bootstrap_interval(a, a + rng.normal(0.5, 1.0, 80), scenes, resamples=500)
    assert quiet.low <= quiet.estimate <= quiet.high and noisy.low <= noisy.estimate <= noisy.high
    assert noisy.high - noisy.low > 10 * (quiet.high - quiet.low)
    assert average_of_scene_medians(np.array([1.0, 3.0, 10.0]), np.array([0, 0, 1])) == pytest.approx(6.0)


def test_a_claim_holds_only_when_its_interval_excludes_zero_on_its_side():
    assert verdict(Interval(-0.2, -0.3, -0.1, 3), "negative") == "holds"
    assert verdict(Interval(-0.2, -0.3, -0.1, 3), "positive") == "does not hold"
    assert verdict(Interval(-0.2, -0.5, 0.1, 3), "negative") == "inconclusive"
    with pytest.raises(ValueError):
        verdict(Interval(0.0, -1.0, 1.0, 3), "lower")


def test_bootstrap_over_seeds_averages_the_per_seed_differences_under_one_shared_draw():
    rng = np.random.default_rng(2)
    scenes = np.repeat([0, 1, 2], [6, 8, 5])
    a = rng.gamma(2.0, size=(3, len(scenes)))
    b = a + np.array([[0.1], [0.2], [0.6]])  # each seed's own shift; their mean is 0.3
    interval = paired_bootstrap_interval(a, b, scenes, resamples=300)
    assert interval.estimate == pytest.approx(-0.3) and interval.n == len(scenes)
    assert (interval.low, interval.high) == pytest.approx((-0.3, -0.3))
    # Identical seeds give exactly the one-seed interval (the same draws, the same mean).
    noise = rng.normal(0, 0.3, len(scenes))
    single = paired_bootstrap_interval(a[0], a[0] + noise, scenes, resamples=300)
    triple = paired_bootstrap_interval(np.stack([a[0]] * 3), np.stack([a[0] + noise] * 3), scenes, resamples=300)
    assert (triple.estimate, triple.low, triple.high) == pytest.approx((single.estimate, single.low, single.high))
    with pytest.raises(ValueError, match="equal shapes"):
        paired_bootstrap_interval(a, b[:2], scenes)


def test_scene_means_weigh_every_scene_alike():
    correct = np.array([1, 1, 1, 0, 1.0])
    assert average_of_scene_means(correct, np.array([0, 0, 0, 1, 1])) == pytest.approx((1 + 0.5) / 2)


def test_a_no_better_claim_fails_only_on_a_measured_improvement():
    worse, better, tie = Interval(0.2, 0.1, 0.3, 3), Interval(-0.2, -0.3, -0.1, 3), Interval(0.0, -0.1, 0.1, 3)
    assert verdict(worse, "not negative") == "holds"
    assert verdict(better, "not negative") == "does not hold"
    assert verdict(tie, "not negative") == "inconclusive"


def test_several_intervals_must_all_agree_for_a_verdict():
    below, across = Interval(-0.2, -0.3, -0.1, 3), Interval(-0.2, -0.6, 0.2, 3)
    assert combined_verdict([below, below], "negative") == "holds"
    assert combined_verdict([below, across], "negative") == "inconclusive"
    assert combined_verdict([below, below], "positive") == "does not hold"
