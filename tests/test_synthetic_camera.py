"""The camera frame: rotations built from heading, pitch and roll follow the documented axes."""

import math

import numpy as np
import pytest

from c2f.data.synthetic import look_rotation


def test_look_rotation_follows_the_documented_frames():
    rotation = look_rotation(0.0, 0.0, 0.0)  # columns: camera x (right), y (down), z (forward)
    np.testing.assert_allclose(rotation, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)
    turned = look_rotation(math.pi / 2, math.radians(10), math.radians(5))
    assert np.linalg.det(turned) == pytest.approx(1.0)
    np.testing.assert_allclose(turned[:, 2], [0, math.cos(math.radians(10)), math.sin(math.radians(10))], atol=1e-12)
