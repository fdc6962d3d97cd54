"""The order of training samples: equal scene counts, process slices, resumption."""

import numpy as np
import pytest
import torch

from c2f.data.sampling import EpochSampler, equalized_indices


def test_equalized_indices_give_every_scene_equal_counts():
    scene_ids = np.array([0] * 7 + [1] * 2 + [3] * 3)  # scene 2 absent: it gets nothing
    epoch = equalized_indices(scene_ids, torch.Generator().manual_seed(0))
    assert epoch.dtype == np.int64 and len(epoch) == 3 * 7
    np.testing.assert_array_equal(np.bincount(scene_ids[epoch], minlength=4), [7, 7, 0, 7])
    for scene in (0, 1, 3):
        rows = np.nonzero(scene_ids == scene)[0]
        counts = np.bincount(epoch, minlength=len(scene_ids))[rows]
        assert counts.min() >= 1 and counts.max() - counts.min() <= 1  # every row, as evenly as possible
    assert not np.array_equal(epoch, np.sort(epoch))  # shuffled


def test_sampler_splits_global_batches_across_processes():
    scene_ids = np.repeat([0, 1, 2], [5, 3, 9])
    single = list(EpochSampler(scene_ids, global_batch=4, seed=7))
    for world in (2, 4):
        share = 4 // world
        samplers = [EpochSampler(scene_ids, global_batch=4, seed=7, rank=r, world_size=world) for r in range(world)]
        assert all(s.steps_per_epoch() == len(single) // 4 and s.batch_size == share for s in samplers)
        ranks = [list(s) for s in samplers]
        merged = [
            item
            for step in range(len(single) // 4)
            for r in range(world)
            for item in ranks[r][share * step : share * (step + 1)]
        ]
        assert merged == single  # the same samples, with the same augmentation seeds, at every world size
    with pytest.raises(ValueError, match="does not divide among 3 processes"):
        EpochSampler(scene_ids, global_batch=4, seed=7, world_size=3)
    resumed = EpochSampler(scene_ids, global_batch=4, seed=7)
    resumed.set_epoch(0, start_step=2)
    assert list(resumed) == single[8:]
    other_epoch = EpochSampler(scene_ids, global_batch=4, seed=7)
    other_epoch.set_epoch(1)
    assert [r for r, _ in other_epoch] != [r for r, _ in single]


def test_equalising_sampler_gives_every_scene_the_largest_scenes_count_each_epoch():
    scene_ids = np.repeat([0, 1, 2], [9, 2, 4])
    sampler = EpochSampler(scene_ids, global_batch=3, seed=4, equalize_scenes=True)
    epochs = []
    for epoch in range(3):
        sampler.set_epoch(epoch)
        rows = [row for row, _ in sampler]
        assert len(rows) == len(sampler) == 27  # 3 scenes × 9 rows, in full batches of 3
        np.testing.assert_array_equal(np.bincount(scene_ids[rows]), [9, 9, 9])
        epochs.append(rows)
    assert epochs[0] != epochs[1]
    again = EpochSampler(scene_ids, global_batch=3, seed=4, equalize_scenes=True)
    assert [row for row, _ in again] == epochs[0]  # a function of (seed, epoch) alone
