"""Shared test fixtures and helpers: where the reference material lives, small data and models."""

import contextlib
import importlib
import io
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from c2f.geometry import canonical_quaternion
from c2f.model import C2FMSTransformer, ModelConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
REFERENCE = REPO_ROOT.parent / "shared" / "reference"


def pytest_addoption(parser):
    parser.addoption(
        "--run-slow", action="store_true", help="also run the tests marked slow and the notebooks (CI does)"
    )


def pytest_collection_modifyitems(config, items):
    """The notebooks are slow tests; without ``--run-slow`` (or ``C2F_RUN_SLOW=1``) slow tests skip."""
    run_slow = config.getoption("--run-slow") or os.environ.get("C2F_RUN_SLOW") == "1"
    skip = pytest.mark.skip(reason="slow: pass --run-slow (CI runs every test)")
    for item in items:
        if str(item.path).endswith(".ipynb"):
            item.add_marker(pytest.mark.slow)
        if not run_slow and item.get_closest_marker("slow"):
            item.add_marker(skip)


def absent_shared(what: str):
    """``../shared`` material a test needs is missing: skip, or fail where ``C2F_REQUIRE_SHARED=1``
    (``.ci/run`` sets it: in CI a missing ``../shared`` must not pass as skipped tests)."""
    message = f"../shared/{what} is absent"
    if os.environ.get("C2F_REQUIRE_SHARED") == "1":
        pytest.fail(f"{message} (C2F_REQUIRE_SHARED=1: CI must have ../shared beside the repository)")
    pytest.skip(message)


CHILD_PROCESS = "C2F_RUNTIME_TESTS_CHILD"  # set where tests/test_runtime.py runs: its own process


def need_extra(module: str, extra: str):
    """The package ``module`` of pyproject's ``extra``, for a test: imported, or the test skips
    naming the extra; where ``C2F_REQUIRE_EXTRAS=1`` (``.ci/run``, which installs everything) it
    fails instead, so that a CI run cannot pass on skipped tests."""
    try:
        return importlib.import_module(module)
    except ImportError:
        message = f"the '{extra}' extra is not installed ({module}; pip install -e '.[{extra}]')"
        if os.environ.get("C2F_REQUIRE_EXTRAS") == "1":
            pytest.fail(f"{message}, and C2F_REQUIRE_EXTRAS=1: CI installs every extra")
        pytest.skip(message, allow_module_level=True)


def chromium_executable() -> str:
    """The system's Chromium (Debian's ``chromium``), else one a user installed for playwright; skip
    without either (no test downloads one)."""
    sync_api = need_extra("playwright.sync_api", "dev")
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if path := shutil.which(name):
            return path
    with sync_api.sync_playwright() as playwright:
        bundled = playwright.chromium.executable_path  # where `playwright install` would put it
    if Path(bundled).is_file():
        return bundled
    pytest.skip("no Chromium found (install the system package `chromium`); the browser tests need one")


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium driven by playwright, for the module's tests; closed after them."""
    executable = chromium_executable()
    sync_api = need_extra("playwright.sync_api", "dev")
    with sync_api.sync_playwright() as playwright:
        # small /dev/shm in containers crashes Chromium's renderer otherwise
        browser = playwright.chromium.launch(
            executable_path=executable, headless=True, args=["--disable-dev-shm-usage"]
        )
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture
def reference_dir() -> Path:
    """``../shared/reference`` beside the repository (see :func:`absent_shared` when it is absent)."""
    if not REFERENCE.is_dir():
        absent_shared("reference")
    return REFERENCE


@pytest.fixture(scope="session")
def mini_data(tmp_path_factory) -> Path:
    """A very small rendered data set (2 scenes × 2 sequences × 8 frames, 64×48), shared by the
    training and evaluation tests. One sequence per scene is held out for test."""
    from c2f.data.synthetic import render_dataset  # the renderer only when a test asks for data

    out = tmp_path_factory.mktemp("mini") / "data"
    return render_dataset(
        out, preset="tiny", seed=3, num_scenes=2, sequences=2, frames=8, width=64, height=48, photometric=False
    )


def tiny_overrides(**extra) -> list[str]:
    """``--set`` overrides that make the tiny preset fit the mini data and run in seconds."""
    values = {
        "resize": 48,
        "crop": 48,
        "batch_size": 2,
        "epochs": 2,
        "log_every": 1,
        "progress": False,
        "model.pretrained_backbone": False,
        "model.d_model": 32,
        "model.feedforward": 32,
        "model.head_hidden": 32,
        "model.position_clusters": 2,
        "model.orientation_clusters": 2,
    }
    values.update(extra)
    return [f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in values.items()]


SMALL_MODEL = {
    "num_scenes": 3,
    "position_clusters": 2,
    "orientation_clusters": 2,
    "d_model": 32,
    "heads": 4,
    "feedforward": 32,
    "head_hidden": 32,
    "position_encoder_layers": 1,
    "position_decoder_layers": 1,
    "orientation_encoder_layers": 1,
    "orientation_decoder_layers": 1,
}


def model_with_batch_statistics(backbone="efficientnet-b0", **config) -> C2FMSTransformer:
    """A small model (``SMALL_MODEL`` with ``config`` changes) in eval mode whose BatchNorms hold
    the running statistics of one real batch (γ and β random too), and random centroids.

    With the initial statistics (mean 0, variance 1) an untrained EfficientNet in eval mode
    shrinks its activations by orders of magnitude per block (reduction_4 ~ 1e-9): every cell,
    and so every scene embedding, would look alike, and a test comparing two computations of
    the outputs would prove nothing.
    """
    torch.manual_seed(0)
    model = C2FMSTransformer(ModelConfig(**{**SMALL_MODEL, "backbone": backbone, **config}))
    norms = [module for module in model.modules() if isinstance(module, nn.BatchNorm2d)]
    for norm in norms:
        norm.momentum = 1.0  # one training batch sets the running statistics
        with torch.no_grad():
            norm.weight.uniform_(0.5, 1.5)
            norm.bias.uniform_(-0.2, 0.2)
    scenes, kx, kq = model.config.num_scenes, model.config.position_clusters, model.config.orientation_clusters
    ids = torch.zeros(4, dtype=torch.long)
    with torch.no_grad():
        model.train()(
            torch.randn(4, 3, 64, 64) * 2 + 0.5,
            scene=ids,
            position_cluster=ids if kx else None,
            orientation_cluster=ids if kq else None,
        )
    for norm in norms:
        norm.momentum = 0.1  # PyTorch's default again
    model.set_centroids(torch.randn(scenes, kx, 3), torch.randn(scenes, kq, 4))
    return model.eval()


def old_checkpoint_files(model, scene_names, train_settings: dict) -> tuple[dict, dict]:
    """Checkpoints as c2f wrote them before format 2: model-only, and format-1 training."""
    config = {**model.config.to_dict(), "pretrained_backbone": False}
    centroids = {
        "position_centroids": model.position_centroids.clone(),
        "orientation_centroids": model.orientation_centroids.clone(),
    }
    model_only = {
        "model": model.state_dict(),
        "config": config,
        "model_config": dict(config),
        "scene_names": scene_names,
        **centroids,
    }
    training = {
        "format": 1,
        "model": model.state_dict(),
        "config": train_settings,
        "model_config": config,
        "scene_names": scene_names,
        "optimizer": {},
        "scheduler": {},
        "loss": {},
        "epoch": 2,
        "step": 10,
        "rng": {},
        **centroids,
    }
    return model_only, training


def run_cli(*args) -> SimpleNamespace:
    """``python -m c2f ARGS`` in this process (no interpreter start-up): ``returncode``,
    ``stdout``, ``stderr`` as from ``subprocess.run``."""
    from c2f.cli.main import main  # the CLI imports every command's module: only when a test asks

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(arg) for arg in args])
        except SystemExit as exit_:  # argparse's --help and usage errors
            code = exit_.code
    return SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


def random_quaternions(count: int, rng: np.random.Generator) -> np.ndarray:
    """Rotations drawn uniformly (Haar measure): normalised 4-D Gaussian samples, w >= 0."""
    return canonical_quaternion(rng.standard_normal((count, 4)))
