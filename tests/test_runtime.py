"""Deployment runtimes: every runtime computes the PyTorch model in fp32, reduced precision stays
within its stated tolerance on a trained model, and what a runtime does not offer is a clear error."""

import json
import os

import numpy as np
import pytest
import torch
from conftest import CHILD_PROCESS, REPO_ROOT, model_with_batch_statistics, need_extra, run_cli

from c2f.deploy.export import export_onnx
from c2f.deploy.runtime import CALIBRATION_IMAGES, NOT_OFFERED, RUNTIMES, compile_model, export_openvino
from c2f.engine.devices import bf16_supported
from c2f.errors import C2FError
from c2f.study.bench import output_difference
from c2f.study.cache import cached_run, ensure_trained
from c2f.study.runtimes import QUICK_RUNTIMES, RUNTIME_ROW_FIELDS, reference_set, runtime_study, runtimes_markdown

# OpenVINO and NNCF bring native thread pools of their own (TBB) beside PyTorch's OpenMP; after
# these tests ran inside the long pytest process, a later test once died of a segmentation fault.
# So this module runs in a process of its own, started by tests/test_runtime_process.py.
if os.environ.get(CHILD_PROCESS) != "1":
    pytest.skip("runs in a process of its own (tests/test_runtime_process.py)", allow_module_level=True)
need_extra("onnxruntime", "deploy")
openvino = need_extra("openvino", "deploy")
need_extra("nncf", "deploy")

IMAGE_SIZE = 64
# What reduced precision may move the trained tiny model's pose (median over its test images) and
# how many arg-max selections it may flip. bf16: 2 cm, 0.5°, 4 %; measured on the 34-epoch tiny
# model trained on a 2-core AVX2 machine, OpenVINO's bf16 moved it 1.1 cm and 0.29° and flipped 5
# of 192 selections (a model trained on another machine had stayed under 1 cm and 2 %: the trained
# weights differ slightly by machine, so the bar leaves room; a broken path moves metres). int8 does
# not reach it on this model (measured: 3.4 cm, 0.66°, 27 of 192 images flip a near-tie choice
# among its 8 + 8 clusters), so its stated tolerance is looser; it still catches a broken
# quantisation (the backbone quantised too: 18.6 cm; a lost scale: metres).
REDUCED_TOLERANCE = {
    "bf16": {"median_position_m": 0.02, "median_orientation_deg": 0.5, "flip_share": 0.04},
    "int8": {"median_position_m": 0.05, "median_orientation_deg": 1.0, "flip_share": 0.20},
}


@pytest.fixture(scope="module")
def small():
    """A small model with real BatchNorm statistics (its features are far from zero) and images."""
    model = model_with_batch_statistics("efficientnet-lite0")
    images = torch.randn(6, 3, IMAGE_SIZE, IMAGE_SIZE, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        expected = model(images)
    assert expected["pose"].abs().max() > 0.1  # or agreement would prove nothing
    return model, images, expected


@pytest.fixture(scope="module")
def trained_tiny():
    """The tiny preset's trained run (from the cache), every test image, calibration images."""
    model, test_images, calibration = reference_set("tiny", count=10**6)
    with torch.inference_mode():
        expected = model(test_images)
    return model, test_images, expected, calibration


@pytest.mark.parametrize("runtime", RUNTIMES)
def test_every_runtime_in_fp32_computes_the_pytorch_model_with_the_same_selections(small, runtime):
    model, images, expected = small
    compiled = compile_model(model, runtime, "fp32", image_size=IMAGE_SIZE)
    got = compiled(images)
    change = output_difference(expected, got)
    assert change["max_position_m"] < 1e-4 and change["max_orientation_deg"] < 1e-3, change
    for name in ("scene", "position_cluster", "orientation_cluster"):
        assert torch.equal(got[name], expected[name]), name
    for name in ("scene_log_probs", "position_cluster_log_probs", "orientation_cluster_log_probs"):
        np.testing.assert_allclose(got[name].numpy(), expected[name].numpy(), atol=1e-4, rtol=0, err_msg=name)
    # an array goes in as well as a tensor, at any batch size
    assert torch.equal(compiled(images[:1].numpy())["scene"], expected["scene"][:1])


@pytest.mark.parametrize(("runtime", "precision"), sorted(NOT_OFFERED))
def test_a_combination_a_runtime_does_not_offer_is_a_clear_error(small, runtime, precision):
    with pytest.raises(C2FError, match=f"{runtime} does not offer {precision}: .*use --runtime"):
        compile_model(small[0], runtime, precision, image_size=IMAGE_SIZE, calibration=small[1])


def test_unknown_names_missing_calibration_and_wrong_inputs_are_clear_errors(small):
    model, images, _ = small
    with pytest.raises(C2FError, match="unknown runtime 'tensorrt'"):
        compile_model(model, "tensorrt")
    with pytest.raises(C2FError, match="unknown precision 'fp16'"):
        compile_model(model, "openvino", "fp16")
    with pytest.raises(C2FError, match="int8 needs calibration images"):
        compile_model(model, "openvino", "int8", image_size=IMAGE_SIZE)
    if not bf16_supported("cpu"):
        with pytest.raises(C2FError, match="no native bf16"):
            compile_model(model, "openvino", "bf16", image_size=IMAGE_SIZE)
    compiled = compile_model(model, "onnxruntime", image_size=IMAGE_SIZE)
    with pytest.raises(C2FError, match=r"expected images of shape \(B, 3, 64, 64\)"):
        compiled(torch.randn(1, 3, 2 * IMAGE_SIZE, 2 * IMAGE_SIZE))
    with pytest.raises(C2FError, match="authors' protocol .* needs --runtime torch"):
        compiled(images, scene=torch.zeros(len(images), dtype=torch.long))


def _reduced_paths():
    paths = [("torch", "bf16"), ("openvino", "int8")]
    if bf16_supported("cpu"):
        paths.append(("openvino", "bf16"))
    return paths


@pytest.mark.parametrize(("runtime", "precision"), _reduced_paths())
def test_reduced_precision_stays_within_its_tolerance_on_the_trained_tiny_model(trained_tiny, runtime, precision):
    model, test_images, expected, calibration = trained_tiny
    compiled = compile_model(model, runtime, precision, image_size=test_images.shape[-1], calibration=calibration)
    change = output_difference(expected, compiled(test_images))
    tolerance = REDUCED_TOLERANCE[precision]
    assert change["median_position_m"] < tolerance["median_position_m"], change
    assert change["median_orientation_deg"] < tolerance["median_orientation_deg"], change
    assert change["selection_changes"] <= tolerance["flip_share"] * change["images"], change
    # it is reduced precision: the pose does move (else the path would be fp32 under another name)
    assert change["max_position_m"] > 1e-5


def test_the_openvino_ir_export_reads_back_and_computes_the_model(small, tmp_path):
    model, images, expected = small
    onnx_path = export_onnx(model, tmp_path / "model.onnx", image_size=IMAGE_SIZE)
    xml = export_openvino(onnx_path, tmp_path / "ir")
    assert xml.is_file() and xml.with_suffix(".bin").is_file()
    compiled = openvino.Core().compile_model(str(xml), "CPU", {"INFERENCE_PRECISION_HINT": "f32"})
    pose = compiled({0: images.numpy()})[compiled.output("pose")]
    np.testing.assert_allclose(pose, expected["pose"].numpy(), atol=1e-4, rtol=0)


def test_the_runtime_bench_has_every_field_for_every_combination(small):
    model, images, _ = small
    settings = {**QUICK_RUNTIMES, "scene_counts": (1, 3)}
    study = runtime_study((model, images, images), log=None, **settings)
    assert len(study["rows"]) == 9
    for row in study["rows"]:
        assert set(row) == set(RUNTIME_ROW_FIELDS)
        if row["offered"]:
            assert row["ms"] > 0 and row["x_fp32_floor"] > 0 and row["x_bf16_floor"] > 0
            assert row["speedup_vs_torch_fp32"] > 0 and set(row["pose_change"]) >= {"median_position_m", "images"}
        else:
            assert row["reason"] and row["ms"] is None
    offered = {(r["runtime"], r["precision"]) for r in study["rows"] if r["offered"]}
    assert offered >= {("torch", "fp32"), ("torch", "bf16"), ("onnxruntime", "fp32"), ("openvino", "fp32")}
    assert [row["scenes"] for row in study["scaling"]] == [1, 3]
    assert study["best"] is not None and study["machine"]["fp32_gflops"] > 0
    json.dumps(study)  # the bench writes it as JSON


def test_evaluate_with_openvino_equals_evaluate(tmp_path):
    checkpoint = ensure_trained("tiny", log=None)
    data = cached_run("tiny")[1]
    common = ["evaluate", "--checkpoint", str(checkpoint), "--data", str(data), "--labels", str(data / "test.csv")]
    common += ["--no-progress"]
    reports = {}
    for name, extra in (("eager", []), ("openvino", ["--runtime", "openvino"])):
        result = run_cli(*common, "--out", str(tmp_path / f"{name}.json"), *extra)
        assert result.returncode == 0, result.stderr
        reports[name] = json.loads((tmp_path / f"{name}.json").read_text())
    assert reports["openvino"]["runtime"] == "openvino" and reports["openvino"]["precision"] == "fp32"
    assert reports["eager"]["runtime"] == "eager"  # the default: the model as trained
    for scene, values in reports["eager"]["scenes"].items():
        other = reports["openvino"]["scenes"][scene]
        assert other["median_position_m"] == pytest.approx(values["median_position_m"], abs=1e-4)
        assert other["median_orientation_deg"] == pytest.approx(values["median_orientation_deg"], abs=1e-3)
        assert other["scene_accuracy"] == values["scene_accuracy"]


def test_the_readme_runtimes_table_is_generated_from_the_committed_bench():
    committed = json.loads((REPO_ROOT / "data" / "results" / "runtimes_bench.json").read_text())
    readme = (REPO_ROOT / "README.md").read_text()
    start = readme.index("by c2f.study.runtimes.runtimes_markdown -->\n") + len(
        "by c2f.study.runtimes.runtimes_markdown -->\n"
    )
    assert readme[start : readme.index("\n<!-- end of runtimes table -->")] == runtimes_markdown(committed)
    assert f"calibrated on {CALIBRATION_IMAGES} training images" in readme
    for row in committed["rows"]:
        assert set(row) == set(RUNTIME_ROW_FIELDS)
    model = committed["model"]
    assert (model["layers"], model["scenes"], model["image_size"], committed["machine"]["threads"]) == (6, 7, 224, 2)
    machine = committed["machine"]
    assert machine["cpu_capability"] == "AVX2" and not machine["bf16_native"]  # "an AVX2 CPU without native bf16"
    assert f"{model['layers']}+{model['layers']} layers, {model['scenes']} scenes, 224², batch 1, 2 threads" in readme


def test_bench_latency_quick_saves_the_runtimes_table_and_its_filters(tmp_path):
    out = tmp_path / "latency.json"
    result = run_cli("bench", "latency", "--quick", "--threads", "1", "--runtime", "onnxruntime", "--out", out)
    assert result.returncode == 0, result.stderr
    saved = json.loads(out.read_text())
    assert saved["rows"] and saved["quick"]  # the scalability table is still there
    rows = saved["runtimes"]["rows"]
    assert [(row["runtime"], row["precision"]) for row in rows] == [
        ("onnxruntime", "fp32"),
        ("onnxruntime", "bf16"),
        ("onnxruntime", "int8"),
    ]
    assert rows[0]["offered"] and not rows[1]["offered"] and not rows[2]["offered"]
    assert rows[0]["pose_change"]["selection_changes"] == 0 and "onnxruntime  fp32" in result.stdout
