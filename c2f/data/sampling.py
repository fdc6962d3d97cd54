"""The order of training samples: a function of (seed, epoch, position in the epoch) only.

:class:`EpochSampler` makes each epoch's order (a seeded permutation, or with scene equalisation
:func:`equalized_indices`) and hands every process its slice of each global batch, together with
one augmentation seed per sample; :class:`SeededItems` draws each sample's augmentation from
that seed. So a sample gets the same crop and jitter however the run is split into processes or
restarted, and a resumed run is the uninterrupted one (with ``deterministic`` on).

Deviation from the authors' ``equalize_scenes``: the same epoch length (the largest scene's row
count × the number of scenes), but every scene gets exactly that many draws, where theirs picks
scenes at random in proportion to their shortfall and so equalises only on average.
"""

from __future__ import annotations

import numpy as np
import torch


def equalized_indices(scene_ids, generator: torch.Generator | None = None) -> np.ndarray:
    """One epoch of row indices in which every scene present appears equally often.

    With ``M`` the row count of the largest scene, each scene contributes ``M`` indices: all of
    its own rows once, plus ``M − n`` more drawn from its rows at random — whole random passes
    over the scene first, so no row repeats more than any other by more than one. The result
    (``M × number of scenes`` indices, int64) is shuffled.

    The authors' ``equalize_scenes`` has the same epoch length, ``M × scenes``, but fills the
    extra indices one at a time: it picks a scene with probability proportional to its
    shortfall ``M − n`` and then any of its rows, so scenes are equal only on average. Here the
    counts are exact, which makes epochs comparable and the behaviour testable.
    """
    scene_ids = np.asarray(scene_ids, dtype=np.int64)
    if scene_ids.ndim != 1 or len(scene_ids) == 0:
        raise ValueError("equalized_indices needs a non-empty 1-D array of scene ids")
    scenes = np.unique(scene_ids)
    rows_of = [np.nonzero(scene_ids == scene)[0] for scene in scenes]
    largest = max(len(rows) for rows in rows_of)
    chosen = []
    for rows in rows_of:
        passes = -(-largest // len(rows))  # ceil
        order = [rows[torch.randperm(len(rows), generator=generator).numpy()] for _ in range(passes - 1)]
        chosen.append(np.concatenate([rows] + order)[:largest])
    epoch = np.concatenate(chosen)
    return epoch[torch.randperm(len(epoch), generator=generator).numpy()]


class EpochSampler(torch.utils.data.Sampler):
    """Yields ``(row, augmentation seed)`` for one process, from ``(seed, epoch)`` alone.

    The epoch's order is a permutation drawn from a generator seeded with ``(seed, epoch)`` (or,
    with scene equalisation, a draw with replacement that gives every scene as many samples as
    the largest one). Global batches of ``global_batch`` rows are consecutive slices of it, and
    process ``rank`` of ``world_size`` takes its own ``global_batch / world_size`` rows of each,
    so one process sees exactly what two processes see together, and the steps per epoch do not
    depend on the number of processes. Incomplete final batches are dropped (as ``drop_last``)
    so every step has the same size on every process. Skipping the first ``start_step`` batches
    resumes mid-epoch.
    """

    def __init__(
        self,
        scene_ids: np.ndarray,
        global_batch: int,
        seed: int,
        rank: int = 0,
        world_size: int = 1,
        equalize_scenes: bool = False,
    ):
        if global_batch % world_size:
            raise ValueError(f"a global batch of {global_batch} does not divide among {world_size} processes")
        self.scene_ids = np.asarray(scene_ids)
        self.global_batch, self.seed = global_batch, seed
        self.rank, self.world_size = rank, world_size
        self.batch_size = global_batch // world_size  # this process's share of each step
        self.equalize_scenes = equalize_scenes
        self.epoch, self.start_step = 0, 0

    def epoch_rows(self, epoch: int) -> np.ndarray:
        generator = torch.Generator().manual_seed(self.seed * 100_003 + epoch)
        if not self.equalize_scenes:
            return torch.randperm(len(self.scene_ids), generator=generator).numpy()
        return np.asarray(equalized_indices(self.scene_ids, generator))

    def steps_per_epoch(self) -> int:
        return len(self.epoch_rows(0)) // self.global_batch

    def set_epoch(self, epoch: int, start_step: int = 0) -> None:
        self.epoch, self.start_step = epoch, start_step

    def __iter__(self):
        rows = self.epoch_rows(self.epoch)
        for step in range(self.start_step, len(rows) // self.global_batch):
            first = step * self.global_batch + self.rank * self.batch_size
            for position in range(first, first + self.batch_size):
                # one seed per (run seed, epoch, position): the same sample gets the same
                # augmentation however the run was split into processes or restarts
                yield int(rows[position]), (self.seed * 1_000_003 + self.epoch) * 10_000_019 + position

    def __len__(self) -> int:
        return (self.steps_per_epoch() - self.start_step) * self.batch_size


class SeededItems(torch.utils.data.Dataset):
    """Wraps a :class:`~c2f.data.dataset.PoseDataset` so that item ``(row, seed)`` draws its
    augmentation from a private generator seeded by ``seed``: no global generator (the CPU one
    that dropout uses, or a CUDA one) is read or reseeded."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, key):
        row, seed = key
        return self.dataset.item(row, torch.Generator().manual_seed(seed % (2**63)))
