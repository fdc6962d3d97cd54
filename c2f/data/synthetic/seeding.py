"""Where the renderer's randomness comes from: one generator per purpose, keyed by numbers.

Every random draw comes from a ``numpy.random.SeedSequence`` keyed by the data set's seed and the
scene's index, then by numbers naming the purpose: (the kind's position in the kinds,
:data:`LAYOUT`, the attempt) for a scene's layout, :data:`TEST_SPLIT`, :data:`LOOK_TARGETS`,
(:data:`WALK`, sequence), (:data:`PHOTOMETRIC`, sequence) and (:data:`SENSOR_NOISE`, sequence,
frame). So scene ``i`` does not depend on how many scenes are rendered, nor a frame on how many
frames; with the same numpy and OpenCV builds the same settings and seed give the same bytes.
"""

import numpy as np

#: Numbers naming what a generator is for (see the module's docstring for the keys around them).
LAYOUT, TEST_SPLIT, WALK, PHOTOMETRIC, SENSOR_NOISE, LOOK_TARGETS = 1, 2, 3, 4, 5, 6


def keyed_rng(seed: int, *keys: int) -> np.random.Generator:
    """The generator of data set ``seed`` (taken modulo 2³²) for the purpose named by ``keys``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, *keys]))
