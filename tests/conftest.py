"""Shared test fixtures: where the reference material lives."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
REFERENCE = REPO_ROOT.parent / "shared" / "reference"


@pytest.fixture
def reference_dir() -> Path:
    """``../shared/reference`` beside the repository; tests that need it skip when it is absent."""
    if not REFERENCE.is_dir():
        pytest.skip("../shared/reference is not present")
    return REFERENCE


@pytest.fixture(scope="session")
def mini_data(tmp_path_factory) -> Path:
    """A very small rendered data set (2 scenes × 2 sequences × 8 frames, 64×48), shared by the
    training and evaluation tests. One sequence per scene is held out for test."""
    from c2f.data.synthetic import render_dataset

    out = tmp_path_factory.mktemp("mini") / "data"
    return render_dataset(out, preset="tiny", seed=3, num_scenes=2, sequences=2, frames=8,
                          width=64, height=48, photometric=False)


def tiny_overrides(**extra) -> list[str]:
    """``--set`` overrides that make the tiny preset fit the mini data and run in seconds."""
    values = {"resize": 48, "crop": 48, "batch_size": 2, "epochs": 2, "log_every": 1, "progress": False,
              "model.pretrained_backbone": False, "model.d_model": 32, "model.feedforward": 32,
              "model.head_hidden": 32, "model.position_clusters": 2, "model.orientation_clusters": 2}
    values.update(extra)
    return [f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in values.items()]
