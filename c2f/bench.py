"""Benchmarks: numbers printed and saved, never asserted (machines are shared and noisy).

``latency_study`` re-measures the paper's scalability table on this machine: forward time at
batch 1, 224×224, and model size for 1 … 1000 scenes with 2 and 6 layers per encoder and
decoder, next to the FLOPs of each forward pass and the share of this machine's measured
matrix-multiply rate that the forward pass reaches.

Paper facts used for comparison: 74.6 MB for the 6-layer model and 40.8 MB for the 2+2-layer
model (the authors' code really holds 74.3 MB, 4.46 M floats of it in backbone parts that are
computed and never used; we do not build those).
"""

from __future__ import annotations

import platform
import statistics
import time

import torch

PAPER_SIZE_MB = {2: 40.8, 6: 74.6}
SCENE_COUNTS = (1, 4, 7, 10, 100, 500, 1000)


def matmul_rate(dtype=torch.float32, size: int = 1024, seconds: float = 0.5) -> float:
    """Measured dense matrix-multiply rate in GFLOP/s for ``dtype`` on the current threads."""
    a = torch.randn(size, size).to(dtype)
    b = torch.randn(size, size).to(dtype)
    for _ in range(3):
        a @ b
    runs, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        runs += 1
    return 2 * size**3 * runs / (time.perf_counter() - start) / 1e9


def forward_flops(model, images) -> int:
    """FLOPs of one forward pass, counted by torch's FlopCounterMode (a multiply-add is 2 FLOPs)."""
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    requires_grad = [p.requires_grad for p in model.parameters()]
    model.requires_grad_(False)
    # FlopCounterMode has no formula for the CPU fused attention kernel and would silently skip
    # the attention products; the math kernel computes the same thing and is counted. Autograd
    # stays on: the counter's module tracker fails under no_grad / inference_mode.
    try:
        with sdpa_kernel(SDPBackend.MATH), counter:
            model(images)
    finally:
        for parameter, flag in zip(model.parameters(), requires_grad):
            parameter.requires_grad_(flag)
    return int(counter.get_total_flops())


def median_forward_seconds(model, images, repeats: int = 10, warmup: int = 3, autocast_dtype=None) -> float:
    """Median wall time of ``model(images)`` in inference mode (optionally under CPU/GPU autocast)."""
    device_type = images.device.type

    def once():
        with torch.inference_mode(), torch.autocast(device_type, dtype=autocast_dtype or torch.bfloat16,
                                                    enabled=autocast_dtype is not None):
            model(images)
        if device_type == "cuda":
            torch.cuda.synchronize()

    for _ in range(warmup):
        once()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        once()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def model_size(model) -> tuple[int, float]:
    """(parameters, megabytes of parameters and buffers as stored, in 10^6 bytes)."""
    parameters = sum(p.numel() for p in model.parameters())
    stored = sum(t.numel() * t.element_size() for t in list(model.parameters()) + list(model.buffers()))
    return parameters, stored / 1e6


def latency_study(scene_counts=SCENE_COUNTS, layer_counts=(2, 6), repeats: int = 10, image_size: int = 224,
                  backbone: str = "efficientnet-b0", log=print) -> dict:
    """Time, size and FLOPs of the paper's model for each number of scenes and layers."""
    from c2f.model import C2FMSTransformer, ModelConfig

    torch.manual_seed(0)
    rates = {"fp32_gflops": matmul_rate(torch.float32), "bf16_gflops": matmul_rate(torch.bfloat16)}
    images = torch.randn(1, 3, image_size, image_size)
    rows = []
    for layers in layer_counts:
        for scenes in scene_counts:
            config = ModelConfig(num_scenes=scenes, position_clusters=1, orientation_clusters=2,
                                 position_encoder_layers=layers, position_decoder_layers=layers,
                                 orientation_encoder_layers=layers, orientation_decoder_layers=layers,
                                 backbone=backbone)
            model = C2FMSTransformer(config).eval()
            parameters, megabytes = model_size(model)
            flops = forward_flops(model, images)
            seconds = median_forward_seconds(model, images, repeats=repeats)
            row = {"layers": layers, "scenes": scenes, "parameters": parameters, "size_mb": megabytes,
                   "paper_size_mb": PAPER_SIZE_MB.get(layers), "gflops": flops / 1e9, "ms": 1000 * seconds,
                   "fraction_of_fp32_rate": flops / seconds / 1e9 / rates["fp32_gflops"]}
            rows.append(row)
            if log:
                log(f"layers {layers} scenes {scenes:>5}: {row['ms']:8.1f} ms  {row['gflops']:6.2f} GFLOP  "
                    f"{row['size_mb']:6.1f} MB  {100 * row['fraction_of_fp32_rate']:5.1f}% of fp32 peak")
    return {"machine": {"processor": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
                        "torch": torch.__version__, **rates},
            "image_size": image_size, "batch_size": 1, "repeats": repeats, "rows": rows}


def format_latency(study: dict) -> str:
    machine = study["machine"]
    lines = [f"forward pass, batch 1, {study['image_size']}×{study['image_size']}, {machine['threads']} thread(s); "
             f"matmul rate fp32 {machine['fp32_gflops']:.0f} GFLOP/s, bf16 {machine['bf16_gflops']:.0f} GFLOP/s",
             f"{'layers':>6}{'scenes':>8}{'ms':>9}{'GFLOP':>8}{'MB':>8}{'paper MB':>10}{'% fp32 peak':>13}"]
    for row in study["rows"]:
        paper = f"{row['paper_size_mb']:.1f}" if row["paper_size_mb"] else "-"
        lines.append(f"{row['layers']:>6}{row['scenes']:>8}{row['ms']:>9.1f}{row['gflops']:>8.2f}"
                     f"{row['size_mb']:>8.1f}{paper:>10}{100 * row['fraction_of_fp32_rate']:>13.1f}")
    return "\n".join(lines)
