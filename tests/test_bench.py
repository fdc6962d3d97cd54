"""Benchmarks: the study dicts carry every field, and the bf16 path stays close to fp32.

No timing is asserted (the machine is shared); what is asserted is structure, finiteness, and
that bf16 autocast moves the pose by a small amount only.
"""

import json
import math

import pytest
import torch
from conftest import SMALL_MODEL as SMALL_MODEL_CONFIG
from conftest import model_with_batch_statistics

from c2f.bench import (
    LATENCY_ROW_FIELDS,
    QUICK_LATENCY,
    bf16_supported,
    format_latency,
    format_train,
    latency_study,
    pose_difference,
    run_latency,
    train_study,
    train_throughput,
)
from c2f.geometry import orientation_error_deg
from c2f.inference import prepare_for_inference

# The small model's settings as overrides of a preset's model (the preset keeps its scene count).
SMALL_MODEL = {name: value for name, value in SMALL_MODEL_CONFIG.items() if name != "num_scenes"}


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: on a shared 2-core box a 2-thread step waits on a busy core."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def test_bf16_supported_is_a_bool_and_false_for_unknown_devices():
    assert isinstance(bf16_supported("cpu"), bool)
    assert bf16_supported("meta") is False


def test_pose_difference_is_zero_for_float32_and_matches_its_own_definition():
    model = model_with_batch_statistics("efficientnet-lite0")
    images = torch.randn(4, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    # Same dtype: the prepared model differs only by rounding (folded BatchNorm).
    same = pose_difference(model, images, dtype=torch.float32)
    # (1e-4 m: the runtimes' fp32 bar; folded BatchNorm rounds to ~1e-5 on some thread counts)
    assert same["max_position_m"] < 1e-4 and same["max_orientation_deg"] < 1e-3 and same["selection_changes"] == 0
    if not bf16_supported("cpu"):
        pytest.skip("no native bf16 on this CPU")
    difference = pose_difference(model, images)
    with torch.inference_mode():
        expected = model(images)
        reduced = prepare_for_inference(model, torch.bfloat16)(images)
    # The reported numbers are the geometry module's errors of the bf16 pose against fp32.
    angles = orientation_error_deg(reduced["pose"][:, 3:].double().numpy(), expected["pose"][:, 3:].double().numpy())
    assert difference["max_orientation_deg"] == pytest.approx(angles.max(), abs=1e-9)
    flips = torch.zeros(4, dtype=torch.bool)
    for name in ("scene", "position_cluster", "orientation_cluster"):
        flips |= expected[name] != reduced[name]
    assert difference["selection_changes"] == int(flips.sum())
    assert difference["max_orientation_deg_unchanged"] <= difference["max_orientation_deg"]


@pytest.mark.slow
def test_quick_latency_study_has_every_field_for_every_row(tmp_path):
    study = run_latency(out=tmp_path / "latency.json", quick=True, threads=2, log=None)
    saved = json.loads((tmp_path / "latency.json").read_text())
    assert saved["rows"] == json.loads(json.dumps(study["rows"]))
    assert [(row["layers"], row["scenes"]) for row in saved["rows"]] == [
        (layers, scenes) for layers in QUICK_LATENCY["layer_counts"] for scenes in QUICK_LATENCY["scene_counts"]
    ]
    with_bf16 = saved["machine"]["bf16_gflops"] is not None
    assert with_bf16 == bf16_supported("cpu")
    for row in saved["rows"]:
        assert set(LATENCY_ROW_FIELDS) <= set(row)
        for name in ("eager_ms", "ms", "floor_ms", "gflops", "size_mb", "fraction_of_fp32_rate"):
            assert math.isfinite(row[name]) and row[name] > 0, name
        assert row["paper_size_mb"] == {2: 40.8, 6: 74.6}[row["layers"]]
        assert (row["bf16_ms"] is not None) == with_bf16
        # The floor is the FLOP count at the measured rate.
        assert row["floor_ms"] == pytest.approx(row["gflops"] / saved["machine"]["fp32_gflops"] * 1000)
    # More scenes: more decoder queries, more parameters and more FLOPs.
    one, seven = saved["rows"]
    assert seven["parameters"] - one["parameters"] == 6 * 2 * 256  # two scene-query tables of d=256
    assert seven["gflops"] > one["gflops"]
    assert "paper MB" in format_latency(study) and "40.8" in format_latency(study)


def test_latency_study_without_bf16_keeps_the_fields():
    study = latency_study(
        scene_counts=(2,), layer_counts=(1,), repeats=1, image_size=64, log=None, bf16=False, threads=2
    )
    (row,) = study["rows"]
    assert set(LATENCY_ROW_FIELDS) <= set(row) and row["bf16_ms"] is None and row["paper_size_mb"] is None
    assert torch.get_num_threads() == 1  # restored to the fixture's setting


def test_train_throughput_is_positive_and_finite():
    rate = train_throughput("tiny", steps=1, batch_size=2, warmup=1, model_overrides=SMALL_MODEL)
    assert math.isfinite(rate) and rate > 0
    study = train_study(
        presets=("tiny",),
        steps=1,
        batch_size=2,
        warmup=0,
        bf16=bf16_supported("cpu"),
        model_overrides=SMALL_MODEL,
        log=None,
    )
    assert [row["attention_dropout"] for row in study["rows"]] == [None, 0.0]
    row = study["rows"][0]
    assert row["crop"] == 96 and row["fp32_images_per_s"] > 0
    assert row["fp32_step_s"] == pytest.approx(2 / row["fp32_images_per_s"])
    if bf16_supported("cpu"):
        assert row["bf16_images_per_s"] > 0 and row["bf16_speedup"] > 0
    json.dumps(study)
    assert "tiny" in format_train(study)
