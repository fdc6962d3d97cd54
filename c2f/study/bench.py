"""Benchmarks: numbers printed and saved, never asserted (machines are shared and noisy).

``latency_study`` re-measures the paper's scalability table on this machine: forward time at
batch 1, 224×224, and model size for 1 … 1000 scenes with 2 and 6 layers per encoder and
decoder, next to the FLOPs of each forward pass and the share of this machine's measured
matrix-multiply rate it reaches. Sizes are set beside the paper's (``PAPER_SIZE_MB``), which
count backbone parts the authors compute and never use (we do not build those); the paper gives
no runtime we could set beside ours on this hardware, so none is printed.

Each row times the model as built (``eager_ms``), as ``c2f.deploy.inference.prepare_for_inference``
leaves it (``ms``: BatchNorm folded, channels-last) and, where the processor (or GPU) has native
bf16 matrix units (``bf16_supported``), prepared with bf16 Transformers (``bf16_ms``);
``pose_difference`` says how far that moves the pose. ``train_throughput`` times full optimiser
steps (forward, C2F loss, backward, Adam) on random images at a preset's crop size.

On a shared machine multi-threaded timings swing by large factors when other processes hold the
cores (each parallel region waits for its slowest thread): note the load (``os.getloadavg``,
stored in the study) beside any number you quote.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from c2f.config import ModelConfig, TrainConfig, load_preset
from c2f.deploy.inference import prepare_for_inference
from c2f.engine.devices import bf16_supported, resolve_device, synchronize
from c2f.engine.optim import freeze, frozen_modules_to_eval, make_optimizer
from c2f.evaluate import pose_errors
from c2f.files import write_json
from c2f.loss import C2FLoss
from c2f.model import C2FMSTransformer, model_size
from c2f.study.flops import count_flops, forward_flops

PAPER_SIZE_MB = {2: 40.8, 6: 74.6}
SCENE_COUNTS = (1, 4, 7, 10, 100, 500, 1000)
# A latency study small enough for a test or a smoke run: every field, none of the waiting.
QUICK_LATENCY = {"scene_counts": (1, 7), "layer_counts": (2,), "repeats": 2, "warmup": 1, "image_size": 64}
LATENCY_ROW_FIELDS = (
    "layers",
    "scenes",
    "parameters",
    "size_mb",
    "paper_size_mb",
    "gflops",
    "eager_ms",
    "ms",
    "floor_ms",
    "fraction_of_fp32_rate",
    "bf16_ms",
    "bf16_speedup",
    "fraction_of_bf16_rate",
)
# Scenes of the data each preset is meant for (the presets leave num_scenes to the data).
PRESET_SCENES = {"tiny": 4, "7scenes": 7, "cambridge": 4, "all": 11, "bench": 7}


def pose_difference(model, images, dtype=torch.bfloat16) -> dict:
    """How far the pose of ``prepare_for_inference(model, dtype)`` moves from the fp32 model's
    (:func:`output_difference`)."""
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            reference = model(images)
            reduced = prepare_for_inference(model, dtype)(images)
    finally:
        model.train(was_training)
    return output_difference(reference, reduced)


def output_difference(reference: dict, other: dict) -> dict:
    """How far ``other``'s outputs move from ``reference``'s (two outputs dicts of the same images).

    Returns ``max_position_m``, ``median_position_m``, ``max_orientation_deg``,
    ``median_orientation_deg`` (quaternions normalised first: the model's are not unit length),
    ``selection_changes`` (images whose arg-max scene or cluster differs: such an image jumps to
    another centroid, as it would in deployment) and the same four statistics over the images
    whose selection did not change (``*_unchanged``; NaN-free: 0 when none).
    """
    expected, got = reference["pose"].double().cpu().numpy(), other["pose"].double().cpu().numpy()
    position, orientation = pose_errors(got, expected)
    changed = np.zeros(len(position), dtype=bool)
    for name in ("scene", "position_cluster", "orientation_cluster"):
        if name in reference and name in other and reference[name].numel():
            changed |= (reference[name].cpu() != other[name].cpu()).numpy()
    result = {"images": int(len(position)), "selection_changes": int(changed.sum())}
    for suffix, keep in (("", np.ones_like(changed)), ("_unchanged", ~changed)):
        for name, values in (("position_m", position), ("orientation_deg", orientation)):
            chosen = values[keep]
            result[f"max_{name}{suffix}"] = float(chosen.max()) if chosen.size else 0.0
            result[f"median_{name}{suffix}"] = float(np.median(chosen)) if chosen.size else 0.0
    return result


def machine_info(rates) -> dict:
    return {
        "processor": platform.processor() or platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        **rates,
    }


def matmul_rate(dtype=torch.float32, size: int = 1024, seconds: float = 0.5) -> float:
    """Measured dense matrix-multiply rate in GFLOP/s for ``dtype`` on the current threads: products
    for ``seconds`` after up to three warm-up products. The warm-up stops after the first one that
    takes longer than a fifth of ``seconds``: on a CPU that emulates bf16 one product takes about
    2.5 s, and three of them were most of the runtime tests' time."""
    a = torch.randn(size, size).to(dtype)
    b = torch.randn(size, size).to(dtype)
    for _ in range(3):
        start = time.perf_counter()
        a @ b
        if time.perf_counter() - start > seconds / 5:
            break
    runs, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        runs += 1
    return 2 * size**3 * runs / (time.perf_counter() - start) / 1e9


def median_forward_seconds(model, images, repeats: int = 10, warmup: int = 3) -> float:
    """Median wall time of ``model(images)`` in inference mode."""

    def once():
        with torch.inference_mode():
            model(images)
        synchronize(images.device)

    for _ in range(warmup):
        once()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        once()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def latency_study(
    scene_counts=SCENE_COUNTS,
    layer_counts=(2, 6),
    repeats: int = 10,
    image_size: int = 224,
    backbone: str = "efficientnet-b0",
    log=print,
    bf16=None,
    threads=None,
    warmup: int = 3,
) -> dict:
    """Time, size and FLOPs of the paper's model for each number of scenes and layers.

    ``bf16``: also time bf16 autocast (None: where :func:`bf16_supported`). The result is a
    JSON-serialisable dict; every row has every field of ``LATENCY_ROW_FIELDS`` (the bf16 ones
    None when bf16 is not timed). ``floor_ms`` is the FLOP count at the measured fp32
    matrix-multiply rate: no forward pass on this machine can be faster than that.
    ``threads``: torch's intra-op threads for the study (None: leave as is). On a busy machine
    use fewer threads than cores: one core taken by another process slows a 2-thread forward
    pass down several-fold, below the speed of 1 thread.
    """
    if threads is not None:
        previous = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            return latency_study(scene_counts, layer_counts, repeats, image_size, backbone, log, bf16, None, warmup)
        finally:
            torch.set_num_threads(previous)
    if bf16 is None:
        bf16 = bf16_supported("cpu")
    torch.manual_seed(0)
    rates = {"fp32_gflops": matmul_rate(torch.float32), "bf16_gflops": matmul_rate(torch.bfloat16) if bf16 else None}
    images = torch.randn(1, 3, image_size, image_size)
    rows = []
    for layers in layer_counts:
        for scenes in scene_counts:
            rows.append(_latency_row(layers, scenes, backbone, images, rates, bf16, repeats, warmup))
            if log:
                log(_latency_line(rows[-1]))
    return {
        "machine": machine_info(rates),
        "image_size": image_size,
        "batch_size": 1,
        "repeats": repeats,
        "backbone": backbone,
        "rows": rows,
    }


def paper_model(layers: int, scenes: int, backbone: str = "efficientnet-b0") -> C2FMSTransformer:
    """The paper's model with ``layers`` layers in every encoder and decoder, for ``scenes`` scenes
    (random weights, eval mode; Kx = 1, Kq = 2 clusters, as in Table X's last row)."""
    config = ModelConfig(
        num_scenes=scenes,
        position_clusters=1,
        orientation_clusters=2,
        position_encoder_layers=layers,
        position_decoder_layers=layers,
        orientation_encoder_layers=layers,
        orientation_decoder_layers=layers,
        backbone=backbone,
    )
    return C2FMSTransformer(config).eval()


def _latency_row(layers, scenes, backbone, images, rates, bf16, repeats, warmup) -> dict:
    """One row of :func:`latency_study`: the paper's model with ``layers`` layers per stack."""
    model = paper_model(layers, scenes, backbone)
    parameters, megabytes = model_size(model)
    flops = forward_flops(model, images)
    eager_seconds = median_forward_seconds(model, images, repeats=repeats, warmup=warmup)
    seconds = median_forward_seconds(prepare_for_inference(model), images, repeats=repeats, warmup=warmup)
    row = {
        "layers": layers,
        "scenes": scenes,
        "parameters": parameters,
        "size_mb": megabytes,
        "paper_size_mb": PAPER_SIZE_MB.get(layers),
        "gflops": flops / 1e9,
        "eager_ms": 1000 * eager_seconds,
        "ms": 1000 * seconds,
        "floor_ms": 1000 * flops / 1e9 / rates["fp32_gflops"],
        "fraction_of_fp32_rate": flops / seconds / 1e9 / rates["fp32_gflops"],
        "bf16_ms": None,
        "bf16_speedup": None,
        "fraction_of_bf16_rate": None,
    }
    if bf16:
        bf16_seconds = median_forward_seconds(
            prepare_for_inference(model, torch.bfloat16), images, repeats=repeats, warmup=warmup
        )
        row.update(
            bf16_ms=1000 * bf16_seconds,
            bf16_speedup=seconds / bf16_seconds,
            fraction_of_bf16_rate=flops / bf16_seconds / 1e9 / rates["bf16_gflops"],
        )
    return row


def _latency_line(row: dict) -> str:
    text = (
        f"layers {row['layers']} scenes {row['scenes']:>5}: {row['ms']:8.1f} ms (eager {row['eager_ms']:6.1f}, "
        f"floor {row['floor_ms']:6.1f})  "
        f"{row['gflops']:6.2f} GFLOP  {row['size_mb']:6.1f} MB  "
        f"{100 * row['fraction_of_fp32_rate']:5.1f}% of fp32 peak"
    )
    if row["bf16_ms"] is not None:
        text += f"  bf16 {row['bf16_ms']:8.1f} ms ({100 * row['fraction_of_bf16_rate']:5.1f}% of bf16 peak)"
    return text


def run_latency(out=None, quick: bool = False, threads=None, log=print) -> dict:
    """``bench latency``: the full study (or ``QUICK_LATENCY`` with ``quick``), saved as JSON to ``out``."""
    settings = dict(QUICK_LATENCY) if quick else {}
    study = latency_study(log=log, threads=threads, **settings)
    study["quick"] = bool(quick)
    if out is not None:
        write_json(out, study, indent=2)
    return study


def format_latency(study: dict) -> str:
    """The latency study as a text table (paper sizes beside ours; bf16 columns when timed)."""
    machine = study["machine"]
    with_bf16 = machine.get("bf16_gflops") is not None
    bf16_rate = f", bf16 {machine['bf16_gflops']:.0f} GFLOP/s" if with_bf16 else " (bf16 not timed)"
    load = machine.get("load_average")
    lines = [
        f"forward pass, batch 1, {study['image_size']}×{study['image_size']}, {machine['threads']} thread(s); "
        f"matmul rate fp32 {machine['fp32_gflops']:.0f} GFLOP/s{bf16_rate}"
        + (f"; load average {load[0]:.2f}" if load else ""),
        f"{'layers':>6}{'scenes':>8}{'eager ms':>10}{'ms':>9}{'floor ms':>10}{'GFLOP':>8}{'MB':>8}{'paper MB':>10}"
        f"{'% fp32 peak':>13}" + (f"{'bf16 ms':>10}{'speed-up':>10}{'% bf16 peak':>13}" if with_bf16 else ""),
    ]
    for row in study["rows"]:
        paper = f"{row['paper_size_mb']:.1f}" if row["paper_size_mb"] else "-"
        line = (
            f"{row['layers']:>6}{row['scenes']:>8}{row.get('eager_ms', float('nan')):>10.1f}{row['ms']:>9.1f}"
            f"{row.get('floor_ms', float('nan')):>10.1f}"
            f"{row['gflops']:>8.2f}{row['size_mb']:>8.1f}{paper:>10}{100 * row['fraction_of_fp32_rate']:>13.1f}"
        )
        if with_bf16 and row.get("bf16_ms") is not None:
            line += f"{row['bf16_ms']:>10.1f}{row['bf16_speedup']:>9.2f}×{100 * row['fraction_of_bf16_rate']:>13.1f}"
        lines.append(line)
    return "\n".join(lines)


# ---------------------------------------------------------------------- training throughput


def _train_config(preset) -> TrainConfig:
    return preset if isinstance(preset, TrainConfig) else load_preset(preset)


def _training_step(preset, batch_size: int, dtype=None, num_scenes=None, model_overrides=None, device="cpu"):
    """``(step, batches, name)`` for timing a preset's training: ``step(images, pose, ids)`` runs
    forward (ground-truth scene and clusters), the C2F loss, backward and one Adam step on a model
    with the preset's frozen parameters frozen; ``batches(n)`` draws ``n`` random batches."""
    config = _train_config(preset)
    name = preset if isinstance(preset, str) else ""
    values = {**config.model.to_dict(), **(model_overrides or {}), "pretrained_backbone": False}
    values["num_scenes"] = num_scenes or values["num_scenes"] or PRESET_SCENES.get(Path(name).stem, 7)
    model_config = ModelConfig.from_dict(values, source=f"preset {name or 'config'}, model")
    device = torch.device(device)
    torch.manual_seed(0)
    model = C2FMSTransformer(model_config).to(device).train()
    freeze(model, config.freeze)
    frozen_modules_to_eval(model)
    loss_fn = C2FLoss(config.s_x, config.s_q, learnable=config.learnable_loss_weights).to(device)
    optimizer = make_optimizer([model, loss_fn], config)
    generator = torch.Generator().manual_seed(0)
    side = config.crop
    scenes, kx, kq = model_config.num_scenes, model_config.position_clusters, model_config.orientation_clusters

    def batches(count):
        drawn = []
        for _ in range(count):
            images = torch.randn(batch_size, 3, side, side, generator=generator)
            pose = torch.randn(batch_size, 7, generator=generator)
            ids = [torch.randint(0, max(n, 1), (batch_size,), generator=generator) for n in (scenes, kx, kq)]
            drawn.append((images.to(device), pose.to(device), [i.to(device) for i in ids]))
        return drawn

    def step(images, pose, ids):
        scene, position_cluster, orientation_cluster = ids
        position_cluster = position_cluster if kx else None
        orientation_cluster = orientation_cluster if kq else None
        with torch.autocast(
            device.type, dtype=dtype or torch.bfloat16, enabled=dtype is not None and dtype != torch.float32
        ):
            outputs = model(images, scene, position_cluster, orientation_cluster)
            loss = loss_fn(outputs, pose, scene, position_cluster, orientation_cluster)["total"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        synchronize(device)
        return loss

    return step, batches, name


def train_throughput(
    preset="tiny",
    steps: int = 3,
    batch_size: int = 8,
    dtype=None,
    warmup: int = 1,
    num_scenes=None,
    model_overrides=None,
    device="cpu",
) -> float:
    """Images per second of full training steps for a preset's model at its crop size.

    Each step: forward in training mode with ground-truth scene and cluster ids, the C2F loss
    (preset's s_x, s_q), backward, one Adam step, with the preset's frozen parameters frozen.
    ``dtype``: None/float32, or torch.bfloat16 for bf16 autocast of forward and loss (the
    weights and the optimiser stay fp32). Random images and poses: the speed of a step does not
    depend on what the pixels show. ``warmup`` untimed steps first. ``model_overrides`` replaces
    model settings (e.g. a smaller width for a test); the backbone is never pretrained here.
    """
    step, batches, name = _training_step(preset, batch_size, dtype, num_scenes, model_overrides, device)
    drawn = batches(warmup + steps)
    for index in range(warmup):
        step(*drawn[index])
    start = time.perf_counter()
    for index in range(warmup, warmup + steps):
        loss = step(*drawn[index])
    elapsed = time.perf_counter() - start
    if not torch.isfinite(loss):
        raise RuntimeError(f"training loss became {loss.item()} while timing {name or 'a config'}")
    return steps * batch_size / elapsed


def training_step_flops(preset="tiny", batch_size: int = 8, model_overrides=None) -> dict:
    """FLOPs of one training step of a preset (:func:`train_throughput`'s step): ``flops``, counted
    right (:mod:`c2f.study.flops`), and ``torch_counter_flops``, torch's own count, which counts
    depthwise convolutions' weight gradients as dense ones."""
    step, batches, _ = _training_step(preset, batch_size, model_overrides=model_overrides)
    (batch,) = batches(1)
    return {
        "flops": count_flops(lambda: step(*batch)),
        "torch_counter_flops": count_flops(lambda: step(*batch), corrected=False),
    }


def train_study(
    presets=("tiny", "7scenes"),
    steps: int = 3,
    batch_size: int = 8,
    bf16=None,
    warmup: int = 1,
    model_overrides=None,
    attention_dropouts=(None, 0.0),
    log=print,
    device="cpu",
) -> dict:
    """Training throughput (images/s, seconds per step) in fp32 and, where supported, bf16
    autocast, per preset and per attention-dropout setting (None: the preset's, i.e. the
    paper's; 0.0: off, which lets the fused attention kernel run in training), on ``device``."""
    if bf16 is None:
        bf16 = bf16_supported(device)
    rows = []
    for preset in presets:
        config = _train_config(preset)
        for attention_dropout in attention_dropouts:
            overrides = dict(model_overrides or {})
            if attention_dropout is not None:
                overrides["attention_dropout"] = attention_dropout
            fp32 = train_throughput(preset, steps, batch_size, None, warmup, model_overrides=overrides, device=device)
            row = {
                "preset": str(preset),
                "attention_dropout": attention_dropout,
                "crop": config.crop,
                "batch_size": batch_size,
                "steps": steps,
                "fp32_images_per_s": fp32,
                "fp32_step_s": batch_size / fp32,
                "bf16_images_per_s": None,
                "bf16_step_s": None,
                "bf16_speedup": None,
            }
            if bf16:
                reduced = train_throughput(
                    preset, steps, batch_size, torch.bfloat16, warmup, model_overrides=overrides, device=device
                )
                row.update(bf16_images_per_s=reduced, bf16_step_s=batch_size / reduced, bf16_speedup=reduced / fp32)
            counted = training_step_flops(preset, batch_size, overrides)
            row.update(
                step_gflop=counted["flops"] / 1e9,
                step_gflop_torch_counter=counted["torch_counter_flops"] / 1e9,
                fp32_gflop_per_s=counted["flops"] / 1e9 / row["fp32_step_s"],
            )
            row["device"] = str(device)
            rows.append(row)
            if log:
                log(format_train_row(row))
    device = torch.device(device)
    rate = max(matmul_rate(torch.float32) for _ in range(3)) if device.type == "cpu" else None
    for row in rows:  # how much of the machine's dense matmul rate a step reaches
        row["fp32_share_of_matmul_rate"] = None if rate is None else row["fp32_gflop_per_s"] / rate
    return {"machine": machine_info({"fp32_gflops": rate} if rate else {}), "rows": rows}


def run_train(out=None, quick: bool = False, log=print, device="cpu") -> dict:
    """``bench train``: both presets (``quick``: the tiny preset, batch 2, one step), saved as JSON."""
    settings = (
        {"presets": ("tiny",), "steps": 1, "batch_size": 2, "warmup": 1, "attention_dropouts": (None,)} if quick else {}
    )
    study = train_study(log=log, device=resolve_device(device), **settings)
    study["quick"] = bool(quick)
    if out is not None:
        write_json(out, study, indent=2)
    return study


def format_train_row(row: dict) -> str:
    dropout = row.get("attention_dropout")
    setting = "attention dropout as preset" if dropout is None else f"attention dropout {dropout:g}"
    text = (
        f"{row['preset']:>10}  {row['crop']}px  batch {row['batch_size']}, {setting}: "
        f"fp32 {row['fp32_images_per_s']:7.2f} images/s ({row['batch_size'] / row['fp32_images_per_s']:.2f} s/step)"
    )
    if row.get("step_gflop") is not None:
        share = row.get("fp32_share_of_matmul_rate")
        text += (
            f", {row['step_gflop']:.2f} GFLOP a step (torch's counter: {row['step_gflop_torch_counter']:.1f}), "
            f"{row['fp32_gflop_per_s']:.1f} GFLOP/s" + (f" = {share:.0%} of the matmul rate" if share else "")
        )
    if row.get("bf16_images_per_s") is not None:
        text += (
            f"  bf16 {row['bf16_images_per_s']:7.2f} images/s "
            f"({row['batch_size'] / row['bf16_images_per_s']:.2f} s/step, {row['bf16_speedup']:.2f}×)"
        )
    return text


def format_train(study: dict) -> str:
    """The training study as text, one line per preset."""
    return "\n".join(
        ["training steps (forward, loss, backward, Adam) on random images"]
        + [format_train_row(row) for row in study["rows"]]
    )
