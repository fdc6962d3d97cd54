"""Intervals of paired differences, checked against hand arithmetic and exact cases."""

import math

import numpy as np
import pytest
from scipy import stats

from c2f.study.intervals import (
    EQUIVALENCE_CONFIDENCE,
    Interval,
    average_of_scene_means,
    average_of_scene_medians,
    combined_verdict,
    count_verdict,
    equivalence_verdict,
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


@pytest.mark.parametrize("statistic", [average_of_scene_medians, average_of_scene_means])
def test_the_all_resamples_at_once_bootstrap_equals_one_resample_at_a_time(statistic):
    """The per-scene statistics are bootstrapped for all resamples at once; a wrapper the module does
    not know takes the one-resample-at-a-time path. Uneven, interleaved scenes, three seeds, and more
    resamples than one batch holds."""
    rng = np.random.default_rng(3)
    scenes = rng.permutation(np.repeat(np.arange(5), [7, 30, 12, 41, 3]))
    a = rng.gamma(2.0, 1.0, (3, len(scenes)))
    b = a + rng.normal(0.2, 0.5, a.shape)
    at_once = paired_bootstrap_interval(a, b, scenes, resamples=600, statistic=statistic)
    one_by_one = paired_bootstrap_interval(a, b, scenes, resamples=600, statistic=lambda e, ids: statistic(e, ids))
    assert at_once.estimate == one_by_one.estimate
    assert (at_once.low, at_once.high) == pytest.approx((one_by_one.low, one_by_one.high), abs=1e-12)
    assert at_once.low < at_once.high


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


def test_parity_holds_only_inside_the_margin_and_fails_only_wholly_outside_it():
    assert equivalence_verdict(Interval(0.0, -0.05, 0.05, 3), 0.1) == "holds"
    assert equivalence_verdict(Interval(0.3, 0.2, 0.4, 3), 0.1) == "does not hold"  # measurably worse
    assert equivalence_verdict(Interval(-0.3, -0.4, -0.2, 3), 0.1) == "does not hold"  # measurably better
    assert equivalence_verdict(Interval(0.1, -0.02, 0.2, 3), 0.1) == "inconclusive"  # straddles +margin
    # the boundary: touching a bound is not inside, and not wholly outside either
    assert equivalence_verdict(Interval(0.0, -0.1, 0.05, 3), 0.1) == "inconclusive"
    assert equivalence_verdict(Interval(0.15, 0.1, 0.2, 3), 0.1) == "inconclusive"
    # the old "no better" reading called a measured worsening a hold: parity does not
    assert verdict(Interval(0.3, 0.2, 0.4, 3), "positive") == "holds"
    with pytest.raises(ValueError, match="margin"):
        equivalence_verdict(Interval(0.0, -0.1, 0.1, 3), 0.0)
    with pytest.raises(ValueError, match="equivalence_verdict"):
        verdict(Interval(0.0, -0.1, 0.1, 3), "equivalent")


def test_parity_from_seeds_is_lost_as_the_seed_noise_grows():
    # five seeds' differences around zero: the same centre, the spread scaled up; the 90 % t-interval
    # is mean ± t(0.95, 4) s / sqrt(5), so parity within 0.1 holds until that half-width reaches 0.1
    centred = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    half_per_unit = stats.t.ppf(0.95, 4) * np.std(centred, ddof=1) / math.sqrt(5)
    verdicts = []
    for scale in (0.01, 0.5 * 0.1 / half_per_unit, 2 * 0.1 / half_per_unit):
        interval = t_interval(scale * centred, confidence=EQUIVALENCE_CONFIDENCE)
        assert interval.high == pytest.approx(scale * half_per_unit)
        verdicts.append(equivalence_verdict(interval, 0.1))
    assert verdicts == ["holds", "holds", "inconclusive"]
    # one seed: no interval over seeds, so never parity
    assert equivalence_verdict(t_interval([0.0], confidence=EQUIVALENCE_CONFIDENCE), 0.1) == "inconclusive"


def test_most_scenes_needs_a_majority_that_the_open_scenes_cannot_undo():
    assert count_verdict(["holds"] * 4 + ["inconclusive"] * 3) == "holds"
    assert count_verdict(["holds"] * 3 + ["inconclusive"] * 4) == "inconclusive"
    assert count_verdict(["holds"] * 3 + ["does not hold"] * 3 + ["inconclusive"]) == "inconclusive"
    assert count_verdict(["holds"] * 2 + ["inconclusive"] + ["does not hold"] * 4) == "does not hold"
    assert count_verdict(["holds", "does not hold"]) == "does not hold"  # half is not most
    with pytest.raises(ValueError):
        count_verdict([])


def test_several_intervals_must_all_agree_for_a_verdict():
    below, across = Interval(-0.2, -0.3, -0.1, 3), Interval(-0.2, -0.6, 0.2, 3)
    assert combined_verdict([below, below], "negative") == "holds"
    assert combined_verdict([below, across], "negative") == "inconclusive"
    assert combined_verdict([below, below], "positive") == "does not hold"
    level = Interval(0.0, -0.05, 0.05, 3)
    assert combined_verdict([level, level], "equivalent", margin=0.1) == "holds"
    assert combined_verdict([level, across], "equivalent", margin=0.1) == "inconclusive"
    with pytest.raises(ValueError, match="margin"):
        combined_verdict([level], "equivalent")
