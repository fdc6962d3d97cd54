"""What a re-layout of the code must not change: the weights after one deterministic epoch of
the tiny preset, recorded in ``tests/data/one_epoch_weights.json`` before the move (issue 25),
and re-recorded since for deliberate changes: issue 26's CPU dropout masks (other random
draws, so another epoch; the weights' norms moved by a median 0.05 %), channels-last training,
the folded frozen beginning of the backbone, the fused Adam, the 5x5 depthwise weight gradients
in strips and the trained 1x1 convolutions as matrix products (each other rounding: medians of
0.0003 % and 0.0016 %).

The data are made here from a seeded random generator and written as PNG files, not rendered,
so that a deliberate change of the renderer does not touch the recording; what it pins is the
training path (reading, transforms, sampling, the model, the loss, the optimiser). Re-record
only for a deliberate change of training behaviour, and say so in the commit
(``python tests/test_unchanged_behaviour.py --record``).

The recording is per CPU family (``torch.backends.cpu.get_cpu_capability()``): oneDNN's
vectorised kernels round differently with AVX2 and AVX512, which moves one epoch's weights by
up to ~1e-2. On a family without a recording the test skips and says how to add one.
"""

import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from conftest import tiny_overrides

from c2f.checkpoint import read_checkpoint
from c2f.config import apply_overrides, load_preset
from c2f.data.labels import Labels, write_labels
from c2f.train import train

RECORDING = Path(__file__).parent / "data" / "one_epoch_weights.json"
CPU = torch.backends.cpu.get_cpu_capability()


def write_random_scenes(root: Path) -> Path:
    """Two scenes × two sequences × six 64×48 images of smooth seeded noise, with poses along a
    line per sequence; sequence 2 of each scene is held out. Returns ``root``."""
    rng = np.random.default_rng(25)
    rows = {name: [] for name in ("scene", "split", "seq", "img_path")}
    positions, orientations = [], []
    for scene in ("room_a", "yard_b"):
        for seq in ("seq-01", "seq-02"):
            folder = root / scene / seq
            folder.mkdir(parents=True)
            for frame in range(6):
                coarse = rng.integers(0, 256, size=(6, 8, 3), dtype=np.uint8)
                image = cv2.resize(coarse, (64, 48), interpolation=cv2.INTER_CUBIC)
                path = folder / f"frame-{frame:06d}.color.png"
                cv2.imwrite(str(path), image)
                rows["scene"].append(scene)
                rows["split"].append("train" if seq == "seq-01" else "test")
                rows["seq"].append(seq)
                rows["img_path"].append(str(path.relative_to(root)))
                positions.append(rng.normal(size=3) * (1.0 if scene == "room_a" else 20.0))
                quaternion = rng.normal(size=4)
                orientations.append(quaternion / np.linalg.norm(quaternion))
    labels = Labels(**rows, position=np.array(positions), orientation=np.array(orientations))
    write_labels(labels.select(split="train"), root / "train.csv")
    return root


def one_epoch_weights(out: Path) -> dict:
    data = write_random_scenes(out / "data")
    config = apply_overrides(load_preset("tiny"), tiny_overrides(epochs=1, deterministic=True))
    return read_checkpoint(train(config, data, data / "train.csv", out / "run", log=lambda *_: None))["model"]


def summary(weights: dict) -> dict:
    return {
        name: [float(t.double().sum()), float(torch.linalg.vector_norm(t.double()))]
        for name, t in weights.items()
        if t.is_floating_point()
    }


def test_one_deterministic_epoch_gives_the_recorded_weights(tmp_path):
    by_cpu = json.loads(RECORDING.read_text())["by_cpu"]
    if CPU not in by_cpu:
        pytest.skip(f"no behaviour recording for CPU family {CPU} (add one: python {Path(__file__).name} --record)")
    expected = by_cpu[CPU]
    got = summary(one_epoch_weights(tmp_path))
    assert set(got) == set(expected)
    for name, (total, norm) in expected.items():
        # tight enough that one changed sample, crop or dropout mask moves it; loose enough for
        # another machine's summation order within one CPU family
        np.testing.assert_allclose(got[name], [total, norm], rtol=0, atol=1e-5 * (1.0 + norm), err_msg=name)


def record() -> None:
    """Add (or replace) this CPU family's recording."""
    entry = summary(one_epoch_weights(Path(tempfile.mkdtemp())))
    saved = json.loads(RECORDING.read_text()) if RECORDING.exists() else {"by_cpu": {}}
    saved["by_cpu"][CPU] = entry
    RECORDING.write_text(json.dumps(saved, indent=1) + "\n")
    print(f"recorded {len(entry)} tensors for {CPU}")


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    record()
