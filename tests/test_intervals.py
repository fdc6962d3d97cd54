"""Intervals of paired differences, checked against hand arithmetic and exact cases."""

import math

import numpy as np
import pytest

from c2f.intervals import Interval, average_of_scene_medians, paired_bootstrap_interval, t_interval, verdict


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
