"""Runtime × precision benchmark: every deployment path of :mod:`c2f.deploy.runtime` side by side.

Each row times one runtime and precision on the paper's model (random weights: timing does not
depend on them) at batch 1, and sets the time beside the two FLOP floors: the forward pass's FLOPs
at the fp32 and at the bf16 matrix-multiply rate, both measured in the same run (on a CPU without
native bf16 the bf16 rate is emulated and low; the study records ``bf16_native``). Accuracy is
measured on a *trained* model (the tiny preset's, from the run cache): how far each path moves the
pose from PyTorch fp32 on its test images (median and max position and orientation change, and
arg-max flips of the scene or a cluster). The fastest path whose pose change stays within
``POSE_TARGET`` then gets the scalability rows (1 … 1000 scenes).

Nothing here is asserted; the numbers are printed and saved (``bench latency``).
"""

from __future__ import annotations

import statistics
import time

import torch

from c2f.data.dataset import PoseDataset
from c2f.deploy.runtime import PRECISIONS, RUNTIMES, calibration_images, compile_model
from c2f.engine.devices import bf16_supported
from c2f.errors import C2FError
from c2f.predictor import Predictor
from c2f.study.bench import (
    machine_info,
    matmul_rate,
    output_difference,
    paper_model,
)
from c2f.study.cache import cached_run, ensure_trained
from c2f.study.flops import forward_flops

# The bar for a reduced-precision path: median change and share of flipped selections.
POSE_TARGET = {"median_position_m": 0.01, "median_orientation_deg": 0.5, "selection_change_share": 0.02}
SCALING_SCENES = (1, 7, 100, 1000)
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}
TIMING_MODEL = {"layers": 6, "scenes": 7, "image_size": 224}
QUICK_RUNTIMES = {"layers": 1, "scenes": 7, "image_size": 64, "repeats": 2, "warmup": 1, "scene_counts": (1, 7)}
RUNTIME_ROW_FIELDS = (
    "runtime",
    "precision",
    "offered",
    "reason",
    "ms",
    "x_fp32_floor",
    "x_bf16_floor",
    "speedup_vs_torch_fp32",
    "pose_change",
    "within_pose_target",
)


def reference_set(preset: str = "tiny", count: int = 64, log=None):
    """(trained model, ``count`` of its test images, calibration images from its training rows)
    of the cached ``preset`` run (trained into the cache when missing)."""
    predictor = Predictor.from_checkpoint(ensure_trained(preset, log=log))
    data = cached_run(preset)[1]
    test_set = PoseDataset(
        data / "test.csv",
        data,
        train=False,
        scene_names=predictor.scene_names,
        resize=predictor.transform.resize,
        crop=predictor.transform.crop,
    )
    calibration = predictor.calibration_images(data, data / "train.csv")
    return predictor.model.eval(), calibration_images(test_set, count), calibration


def within_target(change: dict) -> bool:
    share = change["selection_changes"] / max(change["images"], 1)
    return (
        change["median_position_m"] < POSE_TARGET["median_position_m"]
        and change["median_orientation_deg"] < POSE_TARGET["median_orientation_deg"]
        and share <= POSE_TARGET["selection_change_share"]
    )


def runtime_study(
    reference,
    layers: int = TIMING_MODEL["layers"],
    scenes: int = TIMING_MODEL["scenes"],
    image_size: int = TIMING_MODEL["image_size"],
    repeats: int = 10,
    warmup: int = 3,
    scene_counts=SCALING_SCENES,
    runtimes=RUNTIMES,
    precisions=PRECISIONS,
    threads=None,
    log=print,
) -> dict:
    """Every runtime × precision (module docstring); ``reference``: :func:`reference_set`'s triple.

    ``threads``: each runtime's intra-op threads and torch's (None: leave as is). Rows that a
    runtime does not offer are kept, with ``offered`` False and the reason.
    """
    previous = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        return _runtime_study(
            reference, layers, scenes, image_size, repeats, warmup, scene_counts, runtimes, precisions, threads, log
        )
    finally:
        torch.set_num_threads(previous)


def _runtime_study(
    reference, layers, scenes, image_size, repeats, warmup, scene_counts, runtimes, precisions, threads, log
) -> dict:
    torch.manual_seed(0)
    # the best of three: a floor is what the machine can do at its best (single measurements of a
    # shared machine's rate were seen to swing 95-177 GFLOP/s); one of emulated bf16, whose product
    # takes seconds and whose rate only says how far that path is from a native one
    tries = {name: 3 if name == "fp32" or bf16_supported("cpu") else 1 for name in DTYPES}
    rates = {f"{name}_gflops": max(matmul_rate(dtype) for _ in range(tries[name])) for name, dtype in DTYPES.items()}
    model = paper_model(layers, scenes)
    images = torch.randn(1, 3, image_size, image_size)
    # int8 calibration of the timing model: its activation ranges, not its accuracy, matter here
    timing_calibration = torch.randn(16, 3, image_size, image_size)
    flops = forward_flops(model, images)
    trained, test_images, calibration = reference
    with torch.inference_mode():
        expected = trained(test_images)
    rows, timed = [], []
    for runtime in runtimes:
        for precision in precisions:
            row = dict.fromkeys(RUNTIME_ROW_FIELDS)
            row.update(runtime=runtime, precision=precision, offered=True)
            rows.append(row)
            try:
                compiled = compile_model(model, runtime, precision, threads, image_size, timing_calibration)
                checked = compile_model(trained, runtime, precision, threads, test_images.shape[-1], calibration)
            except C2FError as error:
                row.update(offered=False, reason=str(error))
                continue
            change = output_difference(expected, checked(test_images))
            row.update(pose_change=change, within_pose_target=within_target(change))
            timed.append((row, compiled))
    seconds_each = interleaved_seconds([compiled for _, compiled in timed], images, repeats, warmup)
    for (row, _), seconds in zip(timed, seconds_each, strict=True):
        row.update(
            ms=1000 * seconds,
            x_fp32_floor=seconds / (flops / 1e9 / rates["fp32_gflops"]),
            x_bf16_floor=seconds / (flops / 1e9 / rates["bf16_gflops"]),
        )
    base = next((r for r in rows if (r["runtime"], r["precision"]) == ("torch", "fp32") and r["offered"]), None)
    for row in rows:
        if row["offered"] and base is not None:
            row["speedup_vs_torch_fp32"] = base["ms"] / row["ms"]
    if log:
        for row in rows:
            log(_runtime_line(row))
    best = min((r for r in rows if r["offered"] and r["within_pose_target"]), key=lambda r: r["ms"], default=None)
    scaling = (
        []
        if best is None
        else _scaling_rows(best, layers, scene_counts, image_size, rates, repeats, warmup, threads, log)
    )
    return {
        "machine": {**machine_info(rates), "bf16_native": bf16_supported("cpu")},
        "model": {
            "layers": layers,
            "scenes": scenes,
            "image_size": image_size,
            "batch_size": 1,
            "gflops": flops / 1e9,
            "floor_ms": 1000 * flops / 1e9 / rates["fp32_gflops"],
        },
        "reference": {"images": int(len(test_images)), "image_size": int(test_images.shape[-1])},
        "pose_target": POSE_TARGET,
        "rows": rows,
        "best": None if best is None else {"runtime": best["runtime"], "precision": best["precision"]},
        "scaling": scaling,
    }


def interleaved_seconds(models, images, repeats: int, warmup: int) -> list[float]:
    """Median seconds of ``model(images)`` for each of ``models``, timed in turns (one call of each
    per round), so that a machine's slow and fast spells fall on every path alike: on a shared
    machine the paths' ratios are then fairer than from timing each path in one block."""
    for model in models:
        for _ in range(warmup):
            model(images)
    times = [[] for _ in models]
    with torch.inference_mode():
        for _ in range(repeats):
            for model, spent in zip(models, times, strict=True):
                start = time.perf_counter()
                model(images)
                spent.append(time.perf_counter() - start)
    return [statistics.median(spent) for spent in times]


def _scaling_rows(best, layers, scene_counts, image_size, rates, repeats, warmup, threads, log) -> list[dict]:
    """The best path's time for each number of scenes (Table XI's setting, at this path)."""
    images = torch.randn(1, 3, image_size, image_size)
    rows = []
    for count in scene_counts:
        model = paper_model(layers, count)
        calibration = torch.randn(16, 3, image_size, image_size)
        compiled = compile_model(model, best["runtime"], best["precision"], threads, image_size, calibration)
        seconds = interleaved_seconds([compiled], images, repeats, warmup)[0]
        flops = forward_flops(model, images)
        rows.append(
            {
                "scenes": count,
                "ms": 1000 * seconds,
                "gflops": flops / 1e9,
                "x_fp32_floor": seconds / (flops / 1e9 / rates["fp32_gflops"]),
                "gflop_per_s": flops / seconds / 1e9,
            }
        )
        if log:
            log(f"  {best['runtime']} {best['precision']}, {count:>5} scenes: {rows[-1]['ms']:7.1f} ms")
    return rows


def _runtime_line(row: dict) -> str:
    if not row["offered"]:
        return f"{row['runtime']:12s} {row['precision']:5s} not offered"
    change = row["pose_change"]
    speedup = f"{row['speedup_vs_torch_fp32']:5.2f}×" if row["speedup_vs_torch_fp32"] else "    -"
    return (
        f"{row['runtime']:12s} {row['precision']:5s} {row['ms']:8.1f} ms  {row['x_fp32_floor']:5.2f}× fp32 floor  "
        f"{row['x_bf16_floor']:5.2f}× bf16 floor  {speedup} vs torch fp32  "
        f"pose change median {100 * change['median_position_m']:.2g} cm / {change['median_orientation_deg']:.2g}°, "
        f"max {100 * change['max_position_m']:.2g} cm / {change['max_orientation_deg']:.2g}°, "
        f"flips {change['selection_changes']}/{change['images']}"
    )


def format_runtimes(study: dict) -> str:
    model, machine = study["model"], study["machine"]
    lines = [
        f"runtimes: {model['layers']}+{model['layers']} layers, {model['scenes']} scenes, {model['image_size']}², "
        f"batch 1, {machine['threads']} thread(s); {model['gflops']:.2f} GFLOP; matmul fp32 "
        f"{machine['fp32_gflops']:.0f} GFLOP/s, bf16 {machine['bf16_gflops']:.0f} GFLOP/s"
        f"{'' if machine['bf16_native'] else ' (emulated: no native bf16 on this CPU)'}; "
        f"pose change on the trained tiny model ({study['reference']['images']} test images)",
    ]
    lines += [_runtime_line(row) for row in study["rows"]]
    lines += [f"  {row['runtime']} {row['precision']}: {row['reason']}" for row in study["rows"] if not row["offered"]]
    if study["best"]:
        best = study["best"]
        lines.append(f"scaling, {best['runtime']} {best['precision']} (fastest within the pose target):")
        lines += [
            f"  {row['scenes']:>5} scenes: {row['ms']:7.1f} ms  {row['x_fp32_floor']:5.2f}× fp32 floor  "
            f"{row['gflop_per_s']:6.1f} GFLOP/s"
            for row in study["scaling"]
        ]
    return "\n".join(lines)


def runtimes_markdown(study: dict) -> str:
    """The runtimes table as Markdown (the README's, generated from a saved study)."""
    lines = [
        "| runtime | precision | ms | × fp32 floor | vs PyTorch fp32 | pose change, median | max | arg-max flips |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in study["rows"]:
        if not row["offered"]:
            lines.append(f"| {row['runtime']} | {row['precision']} | not offered | | | | | |")
            continue
        change = row["pose_change"]
        lines.append(
            f"| {row['runtime']} | {row['precision']} | {row['ms']:.1f} | {row['x_fp32_floor']:.2f} | "
            f"{row['speedup_vs_torch_fp32']:.2f}× | {100 * change['median_position_m']:.2g} cm / "
            f"{change['median_orientation_deg']:.2g}° | {100 * change['max_position_m']:.2g} cm / "
            f"{change['max_orientation_deg']:.2g}° | {change['selection_changes']} / {change['images']} |"
        )
    return "\n".join(lines)
