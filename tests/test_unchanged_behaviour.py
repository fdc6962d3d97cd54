"""What the re-layout of the code (issue 12) must not change, recorded before it in
``tests/data/before_relayout.json``: the bytes of a small synthetic render, and the weights after
one deterministic epoch of the tiny preset on it. (Re-record only for a deliberate change of
behaviour, and say so in the commit.)

The recording is per CPU family (``torch.backends.cpu.get_cpu_capability()``): numpy's and
oneDNN's vectorised kernels round differently with AVX2 and AVX512, which moves the labels'
last printed digits and, through one epoch of training, the weights by up to ~1e-2. The first
recording, made before the re-layout, is the AVX512 one; the AVX2 one was recorded later with
the same code on an AVX2 machine (``python tests/test_unchanged_behaviour.py --record``). Renderer
version 4 (issue 17) changed every image on purpose; it was re-recorded on AVX2 alone, so the
AVX512 recording was dropped. On a CPU family without a recording the tests skip and say how to
add one.
"""

import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import tiny_overrides

from c2f.checkpoint import read_checkpoint
from c2f.train import apply_overrides, load_preset, train

RECORDING = Path(__file__).parent / "data" / "before_relayout.json"
CPU = torch.backends.cpu.get_cpu_capability()


def recorded() -> dict:
    by_cpu = json.loads(RECORDING.read_text())["by_cpu"]
    if CPU not in by_cpu:
        pytest.skip(f"no behaviour recording for CPU family {CPU} (add one: python {Path(__file__).name} --record)")
    return by_cpu[CPU]


def one_epoch_weights(data: Path, out: Path) -> dict:
    config = apply_overrides(load_preset("tiny"), tiny_overrides(epochs=1, deterministic=True))
    return read_checkpoint(train(config, data, data / "train.csv", out, log=lambda *_: None))["model"]


def test_the_renderer_writes_the_bytes_recorded_before_the_re_layout(mini_data):
    for name, digest in recorded()["render_sha256"].items():
        assert hashlib.sha256((mini_data / name).read_bytes()).hexdigest() == digest, name


def test_one_deterministic_epoch_gives_the_weights_recorded_before_the_re_layout(mini_data, tmp_path):
    expected = recorded()["weights"]
    weights = one_epoch_weights(mini_data, tmp_path / "run")
    floating = {name for name, tensor in weights.items() if tensor.is_floating_point()}
    assert floating == set(expected)
    for name, (total, norm) in expected.items():
        tensor = weights[name].double()
        # tight enough that one changed sample, crop or dropout mask moves it; loose enough for
        # another machine's summation order within one CPU family
        tolerance = 1e-5 * (1.0 + norm)
        np.testing.assert_allclose(
            [float(tensor.sum()), float(torch.linalg.vector_norm(tensor))],
            [total, norm],
            rtol=0,
            atol=tolerance,
            err_msg=name,
        )


def test_the_cpu_families_differ_only_in_the_labels_last_digits():
    by_cpu = list(json.loads(RECORDING.read_text())["by_cpu"].values())
    first = by_cpu[0]
    for other in by_cpu[1:]:
        assert set(other["render_sha256"]) == set(first["render_sha256"])
        differing = {name for name, digest in other["render_sha256"].items() if digest != first["render_sha256"][name]}
        assert differing <= {"train.csv", "test.csv"}  # every image and split file byte for byte
        assert set(other["weights"]) == set(first["weights"])


def record() -> None:
    """Add (or replace) this CPU family's recording: the mini render's bytes and one epoch's weights."""
    from c2f.data.synthetic import render_dataset

    top = Path(tempfile.mkdtemp())
    # the same render as the mini_data fixture of conftest.py
    data = render_dataset(
        top / "data", preset="tiny", seed=3, num_scenes=2, sequences=2, frames=8, width=64, height=48, photometric=False
    )
    files = sorted(p for p in data.rglob("*") if p.is_file())
    entry = {
        "render_sha256": {str(p.relative_to(data)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files},
        "weights": {
            name: [float(t.double().sum()), float(torch.linalg.vector_norm(t.double()))]
            for name, t in one_epoch_weights(data, top / "run").items()
            if t.is_floating_point()
        },
    }
    saved = json.loads(RECORDING.read_text())
    saved["by_cpu"][CPU] = entry
    RECORDING.write_text(json.dumps(saved, indent=1) + "\n")
    print(f"recorded {len(entry['render_sha256'])} files and {len(entry['weights'])} tensors for {CPU}")


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    record()
