"""Where a training step's time goes, on the real pipeline (``python -m c2f bench train --preset NAME``).

:func:`profile_training` starts a run of a preset on its synthetic data with the training
engine itself (:func:`c2f.engine.run.start_run`: the same loader, sampler, image cache, model,
loss and optimiser as ``python -m c2f train``) and times each step in four parts, the device
waited for at every boundary: loading the batch (decode or cache, crop, jitter, collate),
forward (model and loss), backward, and the optimiser step. It also counts the step's FLOPs
right (:mod:`c2f.study.flops`) and relates them to the machine's measured matrix-multiply rate.
The first ``warmup`` steps are not timed; the image cache fills during the first epoch, so
``epochs_before`` whole epochs can run untimed first to time what later epochs cost.
"""

from __future__ import annotations

import statistics
import tempfile
import time

import torch

from c2f.config import apply_overrides, load_preset
from c2f.data.synthetic import ensure_rendered
from c2f.engine.devices import synchronize
from c2f.engine.optim import frozen_modules_to_eval
from c2f.engine.run import start_run
from c2f.errors import C2FError
from c2f.study.bench import machine_info, matmul_rate
from c2f.study.flops import count_flops

PARTS = ("loading", "forward", "backward", "optimizer")


def profile_training(preset="tiny", steps: int = 20, warmup: int = 3, epochs_before: int = 1, overrides=()) -> dict:
    """Median seconds of each part of a training step of ``preset`` (module docstring), images
    per second, and the step's FLOPs against the measured fp32 matmul rate."""
    config = apply_overrides(load_preset(preset), list(overrides))
    if not config.synthetic:
        raise C2FError(f"preset '{preset}' names no synthetic data set to profile on")
    data = ensure_rendered(config.synthetic, seed=config.seed)
    with tempfile.TemporaryDirectory(prefix="c2f-profile-") as out:
        run = start_run(config, data, data / "train.csv", out, resume=False, log=None)
        run.module.train()
        frozen_modules_to_eval(run.module)
        seconds = {part: [] for part in PARTS}
        batches = _batches(run, epochs_before * len(run.loader) + warmup + steps)
        for index, timed in enumerate(batches):
            if index < epochs_before * len(run.loader) + warmup:
                continue
            for part, value in timed.items():
                seconds[part].append(value)
        batch = next(iter(run.loader))
        flops = count_flops(lambda: _step(run, batch))
    medians = {part: statistics.median(values) for part, values in seconds.items()}
    step_s = sum(medians.values())
    rate = max(matmul_rate(torch.float32) for _ in range(3))
    return {
        "preset": preset,
        "batch_size": config.batch_size,
        "crop": config.crop,
        "steps": steps,
        "seconds": medians,
        "step_s": step_s,
        "images_per_s": config.batch_size / step_s,
        "step_gflop": flops / 1e9,
        "gflop_per_s": flops / 1e9 / step_s,
        "share_of_matmul_rate": flops / 1e9 / step_s / rate,
        "machine": machine_info({"fp32_gflops": rate}),
    }


def _batches(run, count: int):
    """Yield ``count`` timed steps of ``run`` (epochs of its loader as needed): a dict of seconds per part."""
    done = 0
    while done < count:
        loader = iter(run.loader)
        for _ in range(len(run.loader)):
            if done >= count:
                return
            start = time.perf_counter()
            batch = next(loader)
            loaded = time.perf_counter()
            yield {"loading": loaded - start, **_step(run, batch)}
            done += 1


def _step(run, batch) -> dict:
    """One training step as :func:`c2f.train.train_one_epoch` takes it, timed part by part."""
    device = run.device
    batch = {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
    start = time.perf_counter()
    _, terms = run.trained(batch)
    synchronize(device)
    forward = time.perf_counter()
    run.optimizer.zero_grad(set_to_none=True)
    terms["total"].backward()
    synchronize(device)
    backward = time.perf_counter()
    run.optimizer.step()
    synchronize(device)
    end = time.perf_counter()
    return {"forward": forward - start, "backward": backward - forward, "optimizer": end - backward}


def format_profile(profile: dict) -> str:
    """The profile as text: each part's milliseconds and share, images/s, FLOPs and the matmul rate."""
    step_ms = 1000 * profile["step_s"]
    parts = ", ".join(
        f"{part} {1000 * seconds:.1f} ms ({seconds / profile['step_s']:.0%})"
        for part, seconds in profile["seconds"].items()
    )
    return (
        f"{profile['preset']}: batch {profile['batch_size']} at {profile['crop']} px, "
        f"median of {profile['steps']} steps: "
        f"{step_ms:.0f} ms a step = {parts}; {profile['images_per_s']:.0f} images/s; "
        f"{profile['step_gflop']:.2f} GFLOP a step, {profile['gflop_per_s']:.1f} GFLOP/s = "
        f"{profile['share_of_matmul_rate']:.0%} of the machine's fp32 matmul rate "
        f"({profile['machine']['fp32_gflops']:.0f} GFLOP/s, {profile['machine']['threads']} threads)"
    )
