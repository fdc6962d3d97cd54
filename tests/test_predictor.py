"""Predictor: a checkpoint (of any version) is read once and serves evaluate, predict and export."""

import numpy as np
import pytest
import torch
from conftest import model_with_batch_statistics, need_extra, old_checkpoint_files

import c2f.checkpoint
import c2f.predictor
from c2f.checkpoint import make_checkpoint
from c2f.cli.main import main
from c2f.config import TrainConfig
from c2f.data.labels import Labels, read_labels
from c2f.deploy.export import export_onnx
from c2f.engine.devices import resolve_device
from c2f.errors import C2FError
from c2f.evaluate import evaluate_predictor
from c2f.model import C2FMSTransformer
from c2f.predictor import Predictor, runtime_device

SIZE = 48  # the mini data's images are 64×48


@pytest.fixture
def model_and_scenes(mini_data):
    scene_names = read_labels(mini_data / "test.csv").scene_names
    return model_with_batch_statistics("efficientnet-lite0", num_scenes=len(scene_names)), scene_names


@pytest.fixture
def reads(monkeypatch):
    """The files c2f.checkpoint.load_file opens (every checkpoint read goes through it)."""
    opened = []
    load_file = c2f.checkpoint.load_file

    def counting(path, *args, **kwargs):
        opened.append(str(path))
        return load_file(path, *args, **kwargs)

    monkeypatch.setattr(c2f.checkpoint, "load_file", counting)
    return opened


def test_old_checkpoints_load_through_the_predictor_with_their_sizes(model_and_scenes, tmp_path):
    model, scene_names = model_and_scenes
    train_settings = TrainConfig(resize=SIZE, crop=SIZE, scenes=scene_names[:1]).to_dict()
    model_only, training = old_checkpoint_files(model, scene_names, train_settings)
    torch.save(model_only, tmp_path / "model_only.pt")
    torch.save(training, tmp_path / "training.pt")
    images = torch.randn(2, 3, SIZE, SIZE, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        expected = model(images)["pose"]
    for source in (tmp_path / "model_only.pt", tmp_path / "training.pt", training):
        predictor = Predictor.from_checkpoint(source)
        assert predictor.scene_names == scene_names
        assert predictor.model.config == model.config and not predictor.model.training
        assert "config" not in predictor.checkpoint
        pose = predictor.predict(images)["pose"]
        torch.testing.assert_close(pose[:, :3], expected[:, :3], rtol=0, atol=0)
        torch.testing.assert_close(pose[:, 3:].norm(dim=1), torch.ones(2))
    converted = Predictor.from_checkpoint(tmp_path / "model_only.pt")
    assert (converted.transform.resize, converted.transform.crop, converted.scenes) == (256, 224, [])
    trained = Predictor.from_checkpoint(tmp_path / "training.pt")
    assert (trained.transform.resize, trained.transform.crop, trained.scenes) == (SIZE, SIZE, scene_names[:1])
    assert trained.checkpoint["resume"]["step"] == 10


def test_a_prepared_predictor_gives_the_same_poses(model_and_scenes):
    model, scene_names = model_and_scenes
    checkpoint = make_checkpoint(model, scene_names)
    plain = Predictor.from_checkpoint(checkpoint, device="cpu")
    fast = Predictor.from_checkpoint(checkpoint, runtime="torch")
    # one wrapper: the Predictor keeps the model itself and, for a runtime, a runner beside it
    assert plain.runner is None and isinstance(fast.model, C2FMSTransformer)
    assert fast.runner is not None and not hasattr(fast.runner, "config")
    assert plain.device == fast.device == torch.device("cpu")
    images = torch.randn(3, 3, SIZE, SIZE, generator=torch.Generator().manual_seed(1))
    expected, got = plain.predict(images), fast.predict(images)
    torch.testing.assert_close(got["pose"], expected["pose"], atol=1e-5, rtol=1e-5)
    assert torch.equal(got["scene"], expected["scene"])


@pytest.mark.slow
def test_every_command_reads_the_checkpoint_once(model_and_scenes, mini_data, tmp_path, reads, capsys):
    model, scene_names = model_and_scenes
    path = tmp_path / "model.pt"
    torch.save(make_checkpoint(model, scene_names, train_config=TrainConfig(resize=SIZE, crop=SIZE).to_dict()), path)
    report = evaluate_predictor(Predictor.from_checkpoint(path), mini_data, mini_data / "test.csv", progress=False)
    assert reads == [str(path)] and report["average"]["images"] > 0
    reads.clear()
    image = mini_data / read_labels(mini_data / "test.csv").img_path[0]
    (predicted,) = Predictor.from_checkpoint(path).predict_files([image])
    assert reads == [str(path)] and predicted["scene"] in scene_names
    for command in (
        [
            "evaluate",
            "--checkpoint",
            str(path),
            "--data",
            str(mini_data),
            "--labels",
            str(mini_data / "test.csv"),
            "--no-progress",
            "--runtime",
            "torch",
        ],
        ["predict", "--checkpoint", str(path), str(image)],
    ):
        reads.clear()
        assert main(command) == 0
        assert reads == [str(path)], command
    capsys.readouterr()
    need_extra("onnx", "deploy")
    reads.clear()
    export_onnx(Predictor.from_checkpoint(path).model, tmp_path / "model.onnx", image_size=SIZE)
    assert reads == [str(path)]
    need_extra("onnxruntime", "deploy")
    reads.clear()
    assert main(["export", "--checkpoint", str(path), "--onnx", str(tmp_path / "cli.onnx")]) == 0
    assert reads == [str(path)]
    assert "max pose difference" in capsys.readouterr().out


def test_the_training_scenes_setting_leaves_other_rows_out(model_and_scenes, mini_data, tmp_path):
    model, scene_names = model_and_scenes
    _, training = old_checkpoint_files(
        model, scene_names, TrainConfig(resize=SIZE, crop=SIZE, scenes=scene_names[:1]).to_dict()
    )
    torch.save(training, tmp_path / "training.pt")
    predictor = Predictor.from_checkpoint(tmp_path / "training.pt")
    report = evaluate_predictor(predictor, mini_data, mini_data / "test.csv", progress=False)
    labels = read_labels(mini_data / "test.csv")
    assert set(report["scenes"]) == {scene_names[0]}
    assert report["left_out"] == {name: labels.scene.count(name) for name in scene_names[1:]}
    assert np.isfinite(report["average"]["median_position_m"])
    # with a split, only that split's rows are counted as left out
    both = Labels.concatenate([read_labels(mini_data / "train.csv"), labels], source="both.csv")
    report = evaluate_predictor(predictor, mini_data, both, split="test", progress=False)
    assert report["left_out"] == {name: labels.scene.count(name) for name in scene_names[1:]}
    only_other = labels.select(scenes=scene_names[1:])
    with pytest.raises(C2FError, match="every row is of a scene the model was not trained on"):
        evaluate_predictor(predictor, mini_data, only_other, progress=False)


def test_unreadable_images_are_user_errors(model_and_scenes, tmp_path):
    model, scene_names = model_and_scenes
    predictor = Predictor.from_checkpoint(make_checkpoint(model, scene_names))
    (tmp_path / "not_an_image.png").write_bytes(b"nothing")
    with pytest.raises(C2FError, match="not_an_image.png: missing or not a readable image"):
        predictor.predict_files([tmp_path / "not_an_image.png"])


def test_devices_resolve_and_a_missing_one_is_a_user_error(model_and_scenes, tmp_path):
    gpu = torch.cuda.is_available()
    expected = torch.device("cuda", torch.cuda.current_device()) if gpu else torch.device("cpu")
    assert resolve_device("auto") == resolve_device(None) == expected
    assert resolve_device("cpu") == resolve_device(torch.device("cpu")) == torch.device("cpu")
    for name, message in (("gpu", "unknown device 'gpu'"), ("cuda:x", "unknown device"), ("meta", "not supported")):
        with pytest.raises(C2FError, match=message):
            resolve_device(name)
    with pytest.raises(C2FError, match="device 'cuda:99': .*CUDA"):
        resolve_device("cuda:99")
    if not gpu:
        with pytest.raises(C2FError, match="CUDA is not available on this machine"):
            resolve_device("cuda")
    # the device is checked before the checkpoint is read
    with pytest.raises(C2FError, match="unknown device"):
        Predictor.from_checkpoint(tmp_path / "absent.pt", device="gpu")
    model, scene_names = model_and_scenes
    assert Predictor.from_checkpoint(make_checkpoint(model, scene_names), device="auto").device == expected


def test_a_compiled_runtime_runs_on_the_cpu(monkeypatch):
    assert runtime_device("openvino", "auto") == runtime_device("torch", "cpu") == torch.device("cpu")
    assert runtime_device("eager", None) == torch.device("cpu")  # the default keeps the model on the CPU
    # as on a machine with a GPU (what is tested is the choice made with the device resolve_device gives)
    monkeypatch.setattr(c2f.predictor, "resolve_device", lambda device: torch.device("cuda", 0))
    assert runtime_device("eager", "cuda") == runtime_device("torch", "cuda") == torch.device("cuda", 0)
    with pytest.raises(C2FError, match="--runtime onnxruntime runs on the CPU only.*--device cpu"):
        runtime_device("onnxruntime", "cuda")


@pytest.mark.parametrize(
    "runtime, precision, calibration, message",
    [
        ("tensorrt", "fp32", None, "unknown runtime 'tensorrt'"),
        ("eager", "bf16", None, "the eager runtime is the model as trained, in fp32"),
        ("openvino", "int8", None, "int8 needs calibration images"),
        ("torch", "fp16", None, "unknown precision 'fp16'"),
    ],
)
def test_a_runtime_choice_that_cannot_run_is_one_error_before_any_reading(runtime, precision, calibration, message):
    with pytest.raises(C2FError, match=message):
        Predictor.from_checkpoint("missing.pt", runtime=runtime, precision=precision, calibration=calibration)
