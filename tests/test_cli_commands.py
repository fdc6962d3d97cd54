"""The commands of ``python -m c2f`` run for real, in this process: evaluate and predict on a
chosen device, demo, export and convert-official, each checked on what it writes and prints.

(``bench latency --quick`` is run in tests/test_runtime.py, ``train`` in tests/test_train.py.)
"""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
import torch
from conftest import REFERENCE, absent_shared, model_with_batch_statistics, run_cli, tiny_overrides

import c2f.cli.commands
from c2f.checkpoint import make_checkpoint, read_checkpoint
from c2f.cli.main import EXPORT_TOLERANCE_M
from c2f.clustering import fit_centroids
from c2f.config import TrainConfig
from c2f.data.labels import Labels, read_labels, write_labels
from c2f.data.synthetic import SYNTH_PRESETS, render_dataset
from c2f.official import load_official
from c2f.predictor import Predictor

SIZE = 48  # the mini data's images are 64×48
OFFICIAL = REFERENCE / "official_c2f_small.pt"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def one_line_error(result, message: str) -> None:
    """The command failed as a user error: exit code 2, one ``c2f: error:`` line holding ``message``."""
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("c2f: error:") and message in lines[0], result.stderr


@pytest.fixture(scope="module")
def checkpoint(mini_data, tmp_path_factory):
    """A small model for the mini data's scenes, with the mini data's sizes, saved as a checkpoint."""
    scene_names = read_labels(mini_data / "test.csv").scene_names
    model = model_with_batch_statistics("efficientnet-lite0", num_scenes=len(scene_names))
    path = tmp_path_factory.mktemp("checkpoint") / "model.pt"
    torch.save(make_checkpoint(model, scene_names, train_config=TrainConfig(resize=SIZE, crop=SIZE).to_dict()), path)
    return path


# ---------------------------------------------------------------------- devices


def test_evaluate_and_predict_on_the_cpu_give_the_default_numbers(checkpoint, mini_data, tmp_path):
    common = ["--checkpoint", checkpoint, "--data", mini_data, "--labels", mini_data / "test.csv", "--no-progress"]
    reports = {}
    for name, device in (("default", []), ("cpu", ["--device", "cpu"])):
        result = run_cli("evaluate", *common, "--out", tmp_path / f"{name}.json", *device)
        assert result.returncode == 0, result.stderr
        reports[name] = json.loads((tmp_path / f"{name}.json").read_text())
        assert f"(batch 32, {reports[name]['device']})" in result.stdout
    # auto: the GPU where there is one, else the CPU
    assert reports["default"]["device"] == ("cuda:0" if torch.cuda.is_available() else "cpu")
    assert reports["cpu"]["device"] == "cpu"
    for report in reports.values():
        for measured in ("device", "ms_per_image"):
            report.pop(measured)
    image = mini_data / read_labels(mini_data / "test.csv").img_path[0]
    default, cpu = (
        run_cli("predict", "--checkpoint", checkpoint, image, *device) for device in ([], ["--device", "cpu"])
    )
    assert default.returncode == cpu.returncode == 0 and json.loads(cpu.stdout)["image"] == str(image)
    if torch.cuda.is_available():  # another device rounds differently
        for scene, values in reports["cpu"]["scenes"].items():
            assert reports["default"]["scenes"][scene]["median_position_m"] == pytest.approx(
                values["median_position_m"], abs=1e-4
            )
        assert json.loads(default.stdout)["t"] == pytest.approx(json.loads(cpu.stdout)["t"], abs=1e-4)
    else:
        assert reports["default"] == reports["cpu"]
        assert (tmp_path / "default.predictions.csv").read_text() == (tmp_path / "cpu.predictions.csv").read_text()
        assert default.stdout == cpu.stdout


@pytest.mark.parametrize("command", ["evaluate", "predict", "bench"])
@pytest.mark.parametrize("device", ["cuda", "cuda:99", "gpu"])
def test_a_device_this_machine_lacks_is_a_one_line_error(command, device, checkpoint, mini_data):
    if device == "cuda" and torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    if command == "evaluate":
        args = ["--checkpoint", checkpoint, "--data", mini_data, "--labels", mini_data / "test.csv", "--no-progress"]
    elif command == "predict":
        args = ["--checkpoint", checkpoint, mini_data / read_labels(mini_data / "test.csv").img_path[0]]
    else:
        args = ["train", "--quick"]  # the device is checked before any model is built
    result = run_cli(command, *args, "--device", device)
    one_line_error(result, f"device '{device}'")
    assert result.stdout == ""


# ---------------------------------------------------------------------- demo


@pytest.mark.slow
def test_demo_trains_evaluates_and_plots_once_per_run_folder(tmp_path, monkeypatch):
    # A smaller synthetic preset than 'tiny', rendered into this test's cache: the demo's steps in seconds.
    monkeypatch.setitem(
        SYNTH_PRESETS,
        "demo-test",
        {"scenes": ["office", "courtyard"], "sequences": 2, "test_sequences": 1, "frames": 8, "width": 64}
        | {"height": 48, "photometric": False, "frame_stride": 1},
    )
    monkeypatch.setenv("C2F_DATA_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "demo"
    settings = [item for value in ["synthetic=demo-test", *tiny_overrides(epochs=1)] for item in ("--set", value)]
    result = run_cli("demo", "--out", out, "--seed", 1, *settings)
    assert result.returncode == 0, result.stderr
    test_rows = read_labels(tmp_path / "cache" / "synthetic-demo-test-seed1" / "test.csv")  # the demo's cached render
    report = json.loads((out / "report.json").read_text())
    assert sorted(report["scenes"]) == test_rows.scene_names and report["average"]["images"] == len(test_rows) == 16
    for values in [*report["scenes"].values(), report["average"]]:
        for key in ("median_position_m", "median_orientation_deg", "mean_position_m", "scene_accuracy"):
            assert math.isfinite(values[key]), (key, values)
    assert report["device"] == ("cuda:0" if torch.cuda.is_available() else "cpu")
    # the per-scene table, one row per scene and the average, as format_report prints it
    table = {line.split()[0]: line.split()[1:] for line in result.stdout.splitlines() if line.split()}
    for name, values in [*report["scenes"].items(), ("average", report["average"])]:
        assert table[name][:2] == [str(values["images"]), f"{values['median_position_m']:.3f}"], name
    for name in ("trajectories.png", "error_cdf.png", "loss_curves.png"):
        assert (out / name).read_bytes()[:8] == PNG_SIGNATURE, name
        image = cv2.imread(str(out / name))
        assert image is not None and min(image.shape[:2]) > 100, name
    again = run_cli("demo", "--out", out, *settings)  # seed 0 this time: refused before anything is rendered
    one_line_error(again, f"{out / 'last.pt'} exists")
    # seed 1's render and its lock file (c2f.data.synthetic.cache); nothing of seed 0's, not even a lock
    cached = sorted(path.name for path in (tmp_path / "cache").iterdir())
    assert cached == [".synthetic-demo-test-seed1.lock", "synthetic-demo-test-seed1"]


# ---------------------------------------------------------------------- export


def test_export_writes_the_asked_size_and_opset_and_agrees_with_pytorch(checkpoint, tmp_path):
    args = ["--checkpoint", checkpoint, "--onnx", tmp_path / "m.onnx", "--image-size", 64, "--opset", 14]
    result = run_cli("export", *args)
    assert result.returncode == 0, result.stderr
    graph = onnx.load(tmp_path / "m.onnx")
    assert [dim.dim_value for dim in graph.graph.input[0].type.tensor_type.shape.dim[1:]] == [3, 64, 64]
    assert [entry.version for entry in graph.opset_import if entry.domain == ""] == [14]
    # the difference onnxruntime showed against PyTorch (the command fails beyond the tolerance)
    assert 0 <= float(result.stdout.split("max pose difference ")[1].split()[0]) <= EXPORT_TOLERANCE_M


def test_export_fails_when_onnxruntime_disagrees_beyond_the_tolerance(checkpoint, tmp_path, monkeypatch):
    # a graph that computes something else: stand in for it by the difference check_onnx would report
    monkeypatch.setattr(c2f.cli.commands, "check_onnx", lambda model, path, images: 10 * EXPORT_TOLERANCE_M)
    result = run_cli("export", "--checkpoint", checkpoint, "--onnx", tmp_path / "m.onnx")
    one_line_error(result, "onnxruntime's pose differs from PyTorch's by 1.00e-02 (tolerance 0.001)")
    # NaN compares false with everything: it must fail too (the graph written above serves again)
    monkeypatch.setattr(c2f.cli.commands, "export_onnx", lambda model, path, **options: Path(path))
    monkeypatch.setattr(c2f.cli.commands, "check_onnx", lambda model, path, images: float("nan"))
    one_line_error(
        run_cli("export", "--checkpoint", checkpoint, "--onnx", tmp_path / "m.onnx"), "differs from PyTorch's by nan"
    )


# ---------------------------------------------------------------------- convert-official


@pytest.fixture(scope="module")
def official():
    """The authors' reference file (state dict and inputs) from ../shared/reference."""
    if not OFFICIAL.is_file():
        absent_shared("reference/official_c2f_small.pt")
    return torch.load(OFFICIAL, weights_only=True)


def poses(model, images) -> torch.Tensor:
    with torch.inference_mode():
        return model(images)["pose"]


def test_convert_official_refuses_a_c2f_file_without_labels_and_converts_ms_transformer(official, tmp_path):
    # a c2f file (K > 0) has no centroids of its own: its poses would be residuals added to zeros
    refused = run_cli("convert-official", OFFICIAL, "--out", tmp_path / "c2f.pt")
    one_line_error(refused, "carries no position or orientation centroids: give the training labels")
    assert "--labels TRAIN.csv" in refused.stderr and not (tmp_path / "c2f.pt").exists()
    one_line_error(
        run_cli("convert-official", OFFICIAL, "--out", tmp_path / "k.pt", "--kx", 2), "--kx / --kq need --labels"
    )
    assert not (tmp_path / "k.pt").exists()
    # an MS-Transformer file (no cluster classifiers) needs none
    ms_transformer = {key: value for key, value in official["state_dict"].items() if "cluster_embed" not in key}
    torch.save(ms_transformer, tmp_path / "ms.pth")
    result = run_cli("convert-official", tmp_path / "ms.pth", "--out", tmp_path / "ms.pt")
    assert result.returncode == 0, result.stderr
    images = official["inputs"]["img"][:1]  # the authors' first test image (one: a 224 px forward takes a second)
    expected = poses(load_official(ms_transformer), images)
    assert torch.equal(poses(Predictor.from_checkpoint(tmp_path / "ms.pt").model, images), expected)


@pytest.mark.slow
def test_convert_official_with_labels_fits_their_centroids(official, tmp_path):
    folder = REFERENCE / "labels"
    if not folder.is_dir():
        absent_shared("reference/labels")
    # three scenes of the authors' 7-Scenes labels, as the reference model has; every 10th row keeps k-means quick
    tables = [read_labels(folder / f"7scenes_{scene}_train.csv") for scene in ("chess", "fire", "heads")]
    labels = Labels.concatenate([table.subset(range(0, len(table), 10)) for table in tables], source="train.csv")
    write_labels(labels, tmp_path / "train.csv")
    result = run_cli("convert-official", OFFICIAL, "--out", tmp_path / "c2f.pt", "--labels", tmp_path / "train.csv")
    assert result.returncode == 0, result.stderr
    checkpoint = read_checkpoint(tmp_path / "c2f.pt")
    assert checkpoint["scene_names"] == ["chess", "fire", "heads"]
    centroids = fit_centroids(read_labels(tmp_path / "train.csv"), 2, 2, clustering="authors")
    expected_model = load_official(OFFICIAL, centroids.position, centroids.orientation)
    assert checkpoint["clustering"] == "authors"
    images = official["inputs"]["img"][:1]
    got = poses(Predictor.from_checkpoint(checkpoint).model, images)
    torch.testing.assert_close(got, poses(expected_model, images), rtol=0, atol=1e-6)
    torch.testing.assert_close(checkpoint["model"]["position_centroids"], torch.from_numpy(centroids.position).float())
    mismatch = run_cli(
        "convert-official", OFFICIAL, "--out", tmp_path / "k.pt", "--labels", tmp_path / "train.csv", "--kx", 3
    )
    one_line_error(mismatch, "the checkpoint has Kx=2, Kq=2; --kx 3 --kq 2 do not fit it")


@pytest.mark.slow
def test_reconstruct_then_prepare_colmap_give_labels_that_name_every_image(tmp_path):
    """The two commands of 'your own scene', chained as a user would: a rendered walk stands in
    for the photos; every frame ends up in the labels or in the list of unregistered ones."""
    data = render_dataset(tmp_path / "data", preset="tiny", seed=0, num_scenes=1, sequences=2, frames=20)
    scene = next(path for path in sorted(data.iterdir()) if path.is_dir())
    model = tmp_path / "model"
    made = run_cli(
        "reconstruct", scene, "--out", model, "--camera", data / "camera.json", "--matcher", "exhaustive",
        "--pattern", "*/*.color.png", "--min-inliers", "30", "15", "--quiet",
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    registered = int(made.stdout.split(" of ")[0].split()[-1])
    labels_csv = tmp_path / "labels.csv"
    prepared = run_cli(
        "prepare", "colmap", model, "--images", scene, "--scene", scene.name, "--test-every", "4",
        "--pattern", "*/*.color.png", "--out", labels_csv,
    )  # fmt: skip
    assert prepared.returncode == 0, prepared.stderr
    labels = read_labels(labels_csv)
    assert len(labels) == registered and labels.scene_names == [scene.name]
    assert labels.split.count("test") == -(-registered // 4)  # rows 0, 4, 8, ... of the name order
    assert f"{registered} of 40 images registered" in prepared.stdout
    if registered < 40:  # never silently dropped: counted and named
        assert f"{40 - registered} image(s) under {scene} not registered" in prepared.stdout
    assert "model units (up to scale)" in prepared.stdout
    assert all((data / path).is_file() for path in labels.img_path)  # train --data DATA finds every image


def test_frames_writes_every_nth_frame_of_a_video_and_names_a_bad_option(tmp_path):
    video = tmp_path / "walk.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(7):
        writer.write(np.full((48, 64, 3), 30 * i, np.uint8))
    writer.release()
    made = run_cli("frames", video, "--out", tmp_path / "seq-01", "--every", "3", "--max-side", "32")
    assert made.returncode == 0, made.stderr
    assert made.stdout.strip() == f"frames: 3 written to {tmp_path / 'seq-01'}"  # frames 0, 3 and 6
    written = sorted((tmp_path / "seq-01").glob("*.png"))
    assert [cv2.imread(str(path)).shape for path in written] == [(24, 32, 3)] * 3
    bad = run_cli("frames", video, "--out", tmp_path / "seq-02", "--every", "0")
    assert bad.returncode == 2 and "--every" in bad.stderr and not (tmp_path / "seq-02").exists()
