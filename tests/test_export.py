"""ONNX export: the exported graph computes what the PyTorch model computes, at any batch size."""

import numpy as np
import pytest
import torch
from conftest import model_with_batch_statistics

from c2f.checkpoint import make_checkpoint
from c2f.config import TrainConfig
from c2f.errors import C2FError
from c2f.export import check_onnx, export_onnx, onnx_predict
from c2f.predictor import Predictor

pytest.importorskip("onnx")
onnxruntime = pytest.importorskip("onnxruntime")

IMAGE_SIZE = 64


def small_model(position_clusters=2, orientation_clusters=2):
    """A tiny model with BatchNorm statistics from a real batch, so eval-mode features are not ~0."""
    return model_with_batch_statistics(
        "efficientnet-lite0", position_clusters=position_clusters, orientation_clusters=orientation_clusters
    )


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    model = small_model()
    path = export_onnx(model, tmp_path_factory.mktemp("onnx") / "model.onnx", image_size=IMAGE_SIZE)
    return model, path


@pytest.mark.parametrize("batch", [1, 2, 5])
def test_onnx_matches_pytorch_at_any_batch_size(exported, batch):
    model, path = exported
    images = torch.randn(batch, 3, IMAGE_SIZE, IMAGE_SIZE, generator=torch.Generator().manual_seed(batch))
    with torch.inference_mode():
        expected = model(images)
    # The features must be far from zero, or agreement would prove nothing.
    assert expected["pose"].abs().max() > 0.1
    got = onnx_predict(path, images.numpy())
    assert got["pose"].shape == (batch, 7)
    for name in ("pose", "scene_log_probs", "position_cluster_log_probs", "orientation_cluster_log_probs"):
        np.testing.assert_allclose(got[name], expected[name].numpy(), atol=1e-4, rtol=0, err_msg=name)
    np.testing.assert_array_equal(got["scene"], expected["scene"].numpy())
    assert check_onnx(model, path, images) < 1e-4


@pytest.mark.slow
def test_export_of_a_checkpoint_reads_its_crop(tmp_path):
    model = small_model(position_clusters=0, orientation_clusters=3)
    # a training checkpoint keeps its settings, the crop among them, under "train_config"
    checkpoint = make_checkpoint(model, train_config=TrainConfig(resize=IMAGE_SIZE, crop=IMAGE_SIZE).to_dict())
    torch.save(checkpoint, tmp_path / "model.pt")
    path = export_onnx(tmp_path / "model.pt", tmp_path / "out" / "model.onnx")
    images = torch.randn(2, 3, IMAGE_SIZE, IMAGE_SIZE)
    got = onnx_predict(path, images)
    # No position clusters: no (B, 0) output.
    assert set(got) == {"pose", "scene", "scene_log_probs", "orientation_cluster_log_probs"}
    assert check_onnx(model, path, images) < 1e-4
    # the graph is traced at the checkpoint's 64 px, not another side
    with pytest.raises(onnxruntime.capi.onnxruntime_pybind11_state.InvalidArgument):
        onnx_predict(path, torch.randn(1, 3, 2 * IMAGE_SIZE, 2 * IMAGE_SIZE))


def test_missing_files_are_user_errors(tmp_path):
    with pytest.raises(C2FError, match="checkpoint not found"):
        export_onnx(tmp_path / "absent.pt", tmp_path / "x.onnx")
    with pytest.raises(C2FError, match="ONNX file not found"):
        onnx_predict(tmp_path / "absent.onnx", np.zeros((1, 3, 8, 8), np.float32))
    (tmp_path / "bad.onnx").write_bytes(b"not a model")
    with pytest.raises(C2FError, match="bad.onnx"):
        onnx_predict(tmp_path / "bad.onnx", np.zeros((1, 3, 8, 8), np.float32))


@pytest.mark.slow
def test_export_of_a_predictor_uses_its_model_and_crop(tmp_path):
    model = small_model()
    checkpoint = make_checkpoint(model, train_config=TrainConfig(resize=IMAGE_SIZE, crop=IMAGE_SIZE).to_dict())
    predictor = Predictor.from_checkpoint(checkpoint)
    path = export_onnx(predictor, tmp_path / "model.onnx")
    images = torch.randn(3, 3, IMAGE_SIZE, IMAGE_SIZE)
    assert check_onnx(model, path, images) < 1e-4
    assert check_onnx(predictor.model, path, images) < 1e-4
