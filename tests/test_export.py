"""ONNX export: the exported graph computes what the PyTorch model computes, at any batch size."""

import numpy as np
import pytest
import torch
from conftest import model_with_batch_statistics, need_extra

from c2f.deploy.export import check_onnx, export_onnx, onnx_predict
from c2f.errors import C2FError

need_extra("onnx", "deploy")
onnxruntime = need_extra("onnxruntime", "deploy")

IMAGE_SIZE = 64


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    model = model_with_batch_statistics("efficientnet-lite0")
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
def test_an_export_is_traced_at_its_image_side_and_leaves_out_empty_outputs(tmp_path):
    model = model_with_batch_statistics("efficientnet-lite0", position_clusters=0, orientation_clusters=3)
    path = export_onnx(model, tmp_path / "out" / "model.onnx", image_size=IMAGE_SIZE)
    images = torch.randn(2, 3, IMAGE_SIZE, IMAGE_SIZE)
    got = onnx_predict(path, images)
    # No position clusters: no (B, 0) output.
    assert set(got) == {"pose", "scene", "scene_log_probs", "orientation_cluster_log_probs"}
    assert check_onnx(model, path, images) < 1e-4
    # the graph is traced at the given 64 px, not another side
    with pytest.raises(onnxruntime.capi.onnxruntime_pybind11_state.InvalidArgument):
        onnx_predict(path, torch.randn(1, 3, 2 * IMAGE_SIZE, 2 * IMAGE_SIZE))


def test_missing_files_are_user_errors(tmp_path):
    with pytest.raises(C2FError, match="ONNX file not found"):
        onnx_predict(tmp_path / "absent.onnx", np.zeros((1, 3, 8, 8), np.float32))
    (tmp_path / "bad.onnx").write_bytes(b"not a model")
    with pytest.raises(C2FError, match="bad.onnx"):
        onnx_predict(tmp_path / "bad.onnx", np.zeros((1, 3, 8, 8), np.float32))
