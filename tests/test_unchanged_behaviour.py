"""What the re-layout of the code (issue 12) must not change, recorded before it in
``tests/data/before_relayout.json``: the bytes of a small synthetic render, and the weights after
one deterministic epoch of the tiny preset on it. (Re-record only for a deliberate change of
behaviour, and say so in the commit.)"""

import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from conftest import tiny_overrides

from c2f.checkpoint import read_checkpoint
from c2f.train import apply_overrides, load_preset, train

RECORDED = json.loads((Path(__file__).parent / "data" / "before_relayout.json").read_text())


def test_the_renderer_writes_the_bytes_recorded_before_the_re_layout(mini_data):
    for name, digest in RECORDED["render_sha256"].items():
        assert hashlib.sha256((mini_data / name).read_bytes()).hexdigest() == digest, name


def test_one_deterministic_epoch_gives_the_weights_recorded_before_the_re_layout(mini_data, tmp_path):
    config = apply_overrides(load_preset("tiny"), tiny_overrides(epochs=1, deterministic=True))
    weights = read_checkpoint(train(config, mini_data, mini_data / "train.csv", tmp_path / "run", log=lambda *_: None))[
        "model"
    ]
    floating = {name for name, tensor in weights.items() if tensor.is_floating_point()}
    assert floating == set(RECORDED["weights"])
    for name, (total, norm) in RECORDED["weights"].items():
        tensor = weights[name].double()
        # tight enough that one changed sample, crop or dropout mask moves it; loose enough for
        # another CPU's summation order
        tolerance = 1e-5 * (1.0 + norm)
        np.testing.assert_allclose(
            [float(tensor.sum()), float(torch.linalg.vector_norm(tensor))],
            [total, norm],
            rtol=0,
            atol=tolerance,
            err_msg=name,
        )
