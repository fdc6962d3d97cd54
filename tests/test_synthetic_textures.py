"""The procedural textures' box filter, against a numeric average of the sharp pattern."""

import numpy as np

from c2f.data.synthetic.textures import pulse


def test_filtered_pulse_is_the_box_average_of_the_sharp_pulse():
    rng = np.random.default_rng(0)
    x, duty, width = rng.uniform(-50, 50, 20), rng.uniform(0.05, 0.95, 20), rng.uniform(0.01, 3.0, 20)
    samples = x[:, None] + width[:, None] * np.linspace(-0.5, 0.5, 40001)[None]
    numeric = ((samples - np.floor(samples)) < duty[:, None]).mean(axis=1)
    np.testing.assert_allclose(pulse(x, duty, width), numeric, atol=2e-3)
