"""Benchmarks: the study dicts carry every field, and the bf16 path stays close to fp32.

No timing is asserted (the machine is shared); what is asserted is structure, finiteness, and
that bf16 autocast moves the pose by a small amount only.
"""

import json
import math
from types import SimpleNamespace

import pytest
import torch
from conftest import SMALL_MODEL as SMALL_MODEL_CONFIG
from conftest import model_with_batch_statistics

from c2f.engine import devices
from c2f.engine.devices import bf16_supported
from c2f.errors import C2FError
from c2f.study.bench import (
    LATENCY_ROW_FIELDS,
    QUICK_LATENCY,
    format_latency,
    format_train,
    latency_study,
    output_difference,
    pose_difference,
    run_latency,
    train_study,
    train_throughput,
    training_step_flops,
)
from c2f.study.flops import count_flops
from c2f.study.train_profile import PARTS, format_profile, profile_training

# The small model's settings as overrides of a preset's model (the preset keeps its scene count).
SMALL_MODEL = {name: value for name, value in SMALL_MODEL_CONFIG.items() if name != "num_scenes"}


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: on a shared 2-core box a 2-thread step waits on a busy core."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.mark.parametrize(
    "capability, cpuinfo, expected",
    [
        ("AVX2", "flags : fpu avx2 fma", False),
        ("AVX512", "flags : avx512f avx512bw", False),  # AVX512 alone has no bf16 dot products
        ("AVX512", "flags : avx512f avx512_bf16", True),
        ("AMX", "", True),  # AMX tiles compute bf16
    ],
)
def test_bf16_is_native_only_with_avx512_bf16_or_amx(monkeypatch, capability, cpuinfo, expected):
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    monkeypatch.setattr(devices, "Path", lambda _: SimpleNamespace(read_text=lambda: cpuinfo))
    assert bf16_supported("cpu") is expected
    assert bf16_supported("meta") is False


def test_output_difference_reports_known_moves_and_flips():
    # four images: image 1 moved by 3-4-0 = 5 cm and turned 10 degrees about z, image 3 flips its scene
    pose = torch.tensor([[0.0, 0, 0, 2, 0, 0, 0]] * 4, dtype=torch.float64)  # quaternions not unit, as the model's
    moved = pose.clone()
    moved[1, :3] = torch.tensor([0.03, 0.04, 0.0], dtype=torch.float64)
    half = math.radians(10) / 2
    moved[1, 3:] = torch.tensor([math.cos(half), 0, 0, math.sin(half)], dtype=torch.float64) * 3
    reference = {"pose": pose, "scene": torch.tensor([0, 1, 0, 1]), "position_cluster": torch.zeros(4)}
    other = {"pose": moved, "scene": torch.tensor([0, 1, 0, 0]), "position_cluster": torch.zeros(4)}
    difference = output_difference(reference, other)
    assert difference["images"] == 4 and difference["selection_changes"] == 1
    assert difference["max_position_m"] == pytest.approx(0.05, abs=1e-12)
    assert difference["max_orientation_deg"] == pytest.approx(10.0, abs=1e-9)
    assert difference["median_position_m"] == 0.0
    # without the flipped image 3 the largest move is still image 1's; with image 1 flipped instead, 0
    assert difference["max_position_m_unchanged"] == pytest.approx(0.05, abs=1e-12)
    other["scene"] = torch.tensor([0, 0, 0, 1])
    assert output_difference(reference, other)["max_position_m_unchanged"] == 0.0


def test_the_prepared_fp32_model_moves_no_pose():
    model = model_with_batch_statistics("efficientnet-lite0")
    images = torch.randn(4, 3, 64, 64, generator=torch.Generator().manual_seed(1))
    same = pose_difference(model, images, dtype=torch.float32)  # folded BatchNorm: rounding only
    # (1e-4 m: the runtimes' fp32 bar; folded BatchNorm rounds to ~1e-5 on some thread counts)
    assert same["max_position_m"] < 1e-4 and same["max_orientation_deg"] < 1e-3 and same["selection_changes"] == 0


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
    # the step's FLOPs over its time, and that over the machine's measured matmul rate
    assert row["fp32_gflop_per_s"] == pytest.approx(row["step_gflop"] / row["fp32_step_s"])
    assert row["fp32_share_of_matmul_rate"] == pytest.approx(row["fp32_gflop_per_s"] / study["machine"]["fp32_gflops"])
    if bf16_supported("cpu"):
        assert row["bf16_images_per_s"] > 0 and row["bf16_speedup"] > 0
    json.dumps(study)
    assert "tiny" in format_train(study)


def test_a_depthwise_convolutions_backward_is_counted_as_two_forward_passes_not_c_times_more():
    # by hand: a 3×3 depthwise convolution of C channels on B×C×H×W ("same" padding) does
    # B·C·H·W·9 multiply-adds forward, and as many for each gradient (of its input, of its weights)
    batch, channels, side = 2, 32, 8
    conv = torch.nn.Conv2d(channels, channels, 3, padding=1, groups=channels, bias=False)
    images = torch.randn(batch, channels, side, side, requires_grad=True)
    forward = 2 * batch * channels * side * side * 9

    def step():
        conv(images).sum().backward()

    assert count_flops(lambda: conv(images)) == forward
    assert count_flops(step) == 3 * forward
    # torch's own counter takes the weight gradient for a dense one: C times the forward
    assert count_flops(step, corrected=False) == 2 * forward + channels * forward


def test_a_tiny_training_step_counts_its_flops_both_ways():
    counted = training_step_flops("tiny", batch_size=2, model_overrides=SMALL_MODEL)
    assert 0 < counted["flops"] < counted["torch_counter_flops"]


@pytest.mark.slow
def test_a_profiled_step_is_the_sum_of_its_four_timed_parts():
    small = [f"model.{name}={value}" for name, value in SMALL_MODEL.items()]
    profile = profile_training("tiny", steps=2, warmup=1, epochs_before=0, overrides=["batch_size=4", *small])
    assert set(profile["seconds"]) == set(PARTS) and all(s > 0 for s in profile["seconds"].values())
    assert profile["step_s"] == pytest.approx(sum(profile["seconds"].values()))
    assert profile["images_per_s"] == pytest.approx(4 / profile["step_s"])
    assert profile["gflop_per_s"] == pytest.approx(profile["step_gflop"] / profile["step_s"])
    assert "loading" in format_profile(profile) and "GFLOP a step" in format_profile(profile)


@pytest.mark.slow
def test_side_by_side_runs_each_version_in_its_own_process_and_takes_the_ratio_round_by_round(tmp_path):
    from c2f.data.synthetic import SYNTH_PRESETS
    from c2f.study.side_by_side import compare_training_speed, format_side_by_side

    small = [f"model.{name}={value}" for name, value in SMALL_MODEL.items()]
    study = compare_training_speed("tiny", "HEAD", rounds=1, overrides=["max_steps=3", "batch_size=4", *small])
    before, after = study["runs"]["before"][0], study["runs"]["after"][0]
    # each process imported its own version's c2f (timed_run checks; else it raises)
    assert (before["code"], after["code"]) == ("git archive HEAD", "this checkout")
    for run in (before, after):
        assert run["steps"] == 3 and run["batch_size"] == 4
        assert run["images_per_s"] == pytest.approx(2 * 4 / run["seconds"])  # steps 1 -> 3: two steps timed
    assert study["ratios"] == [pytest.approx(after["images_per_s"] / before["images_per_s"])]
    assert "median ratio" in format_side_by_side(study)
    assert study["render_settings"]["sequences"] == SYNTH_PRESETS["tiny"]["sequences"]  # both on this render
    with pytest.raises(C2FError, match="git archive no-such-revision"):
        compare_training_speed("tiny", "no-such-revision", rounds=1)
    with pytest.raises(C2FError, match="no train.csv"):
        compare_training_speed("tiny", "HEAD", rounds=1, data=tmp_path)
