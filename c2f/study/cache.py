"""The cache of trained runs that notebooks, tests and the studies share.

:func:`ensure_trained` trains a preset on its synthetic data once and hands back the checkpoint
ever after, so that each notebook stands on its own: the first to need a model trains it, the
others load it. A run's folder is keyed by the preset, the seeds, a hash of the settings
(:meth:`c2f.config.TrainConfig.settings_key`) and a hash of the code that training runs
(:func:`c2f.study.code_version.code_key` of :mod:`c2f.train`: the model, the loss, the data
pipeline, the engine; not this module, the deployment runtimes or the studies). The rendered
data are keyed by the renderer's own settings and version (:mod:`c2f.data.synthetic.cache`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from filelock import FileLock

from c2f.checkpoint import read_checkpoint
from c2f.config import apply_overrides, load_preset
from c2f.data.synthetic import ensure_rendered
from c2f.errors import C2FError
from c2f.study.code_version import code_key
from c2f.train import train


def cached_run(preset: str, seed: int = 0, overrides: list[str] | tuple = (), cache_root=None, data_seed=None):
    """(config, rendered data folder, run folder, finished) of the cached run that
    :func:`ensure_trained` would train or reuse; ``finished``: its ``last.pt`` has every step."""
    config = apply_overrides(load_preset(preset), [f"seed={seed}", *overrides])
    if not config.synthetic:
        raise C2FError(f"preset '{preset}' names no synthetic data set; train it with `python -m c2f train`")
    data_seed = seed if data_seed is None else int(data_seed)
    data = ensure_rendered(config.synthetic, seed=data_seed, cache_root=cache_root)
    # the settings and the code that trains: a change to either trains again
    key = hashlib.sha256(f"{config.settings_key()}:{code_key('c2f.train')}".encode()).hexdigest()[:10]
    data_part = "" if data_seed == seed else f"-data{data_seed}"
    run = data.parent / "runs" / f"{preset}{data_part}-seed{seed}-{key}"
    finished = False
    if (run / "last.pt").is_file():
        state = read_checkpoint(run / "last.pt")["resume"]
        finished = state["epoch"] >= config.epochs or bool(config.max_steps and state["step"] >= config.max_steps)
    return config, data, run, finished


def ensure_trained(
    preset: str = "tiny",
    seed: int = 0,
    overrides: list[str] | tuple = (),
    cache_root=None,
    log=print,
    data_seed: int | None = None,
) -> Path:
    """A finished run of ``preset`` on its synthetic data, trained once and then reused.

    Notebooks call this so each one stands on its own: the first to need a model trains it (a
    few minutes for ``tiny``), the others load it. Runs are cached beside the rendered data,
    keyed by preset, seed, a hash of the settings and a hash of the code that trains
    (:func:`cached_run`, :func:`c2f.study.code_version.code_key`); an unfinished run is resumed. A file
    lock makes processes that ask for the same run at once (``pytest -n``, two notebooks) train
    it once: the others wait and load it. ``data_seed``: the seed of the rendered data (None:
    ``seed``), so repeated runs with other training seeds can share one data set.
    """
    log = log or (lambda *_: None)
    config, data, run, finished = cached_run(preset, seed, overrides, cache_root, data_seed)
    if finished:
        return run / "last.pt"
    run.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(run) + ".lock"):
        config, data, run, finished = cached_run(preset, seed, overrides, cache_root, data_seed)
        if finished:  # another process trained it while this one waited
            return run / "last.pt"
        if (run / "last.pt").is_file():
            log(f"resuming the unfinished cached run {run.name}")
            return train(config, data, data / "train.csv", run, resume=True, log=log)
        log(f"training {preset} (seed {seed}) into the cache: {run.name}")
        return train(config, data, data / "train.csv", run, log=log)
