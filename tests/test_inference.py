"""Fast inference: folding BatchNorm and preparing a model change no result beyond rounding, and
the bf16 model stays within the issue's tolerance of the fp32 one on a trained model."""

import pytest
import torch
from conftest import model_with_batch_statistics
from torch import nn

from c2f.backbone import fold_backbone_batch_norms, fold_batch_norm
from c2f.data.dataset import PoseDataset
from c2f.data.labels import read_labels
from c2f.data.synthetic import ensure_rendered
from c2f.deploy.inference import PreparedModel, prepare_for_inference
from c2f.engine.devices import bf16_supported
from c2f.model import C2FMSTransformer
from c2f.predictor import Predictor
from c2f.study.bench import pose_difference
from c2f.study.cache import ensure_trained

SELECTIONS = ("scene", "position_cluster", "orientation_cluster")


def test_folded_convolution_equals_convolution_then_batch_norm():
    torch.manual_seed(1)
    conv = nn.Conv2d(6, 8, 3, padding=1, bias=True)
    batch_norm = nn.BatchNorm2d(8, eps=1e-3).eval()
    with torch.no_grad():
        batch_norm.running_mean.normal_()
        batch_norm.running_var.uniform_(0.1, 3.0)
        batch_norm.weight.normal_()
        batch_norm.bias.normal_()
    x = torch.randn(2, 6, 9, 7)
    expected = batch_norm(conv(x))
    # Independent arithmetic: the definition of eval-mode BatchNorm applied to the conv output.
    by_hand = (conv(x) - batch_norm.running_mean.view(1, -1, 1, 1)) / torch.sqrt(
        batch_norm.running_var.view(1, -1, 1, 1) + 1e-3
    ) * batch_norm.weight.view(1, -1, 1, 1) + batch_norm.bias.view(1, -1, 1, 1)
    torch.testing.assert_close(expected, by_hand, atol=1e-5, rtol=1e-5)
    fold_batch_norm(conv, batch_norm)
    torch.testing.assert_close(conv(x), expected, atol=1e-5, rtol=1e-5)


def test_a_bias_free_convolution_gains_the_folded_bias():
    conv = nn.Conv2d(3, 4, 1, bias=False)
    batch_norm = nn.BatchNorm2d(4).eval()
    with torch.no_grad():
        batch_norm.running_mean.fill_(2.0)
    fold_batch_norm(conv, batch_norm)
    assert conv.bias is not None
    torch.testing.assert_close(conv.bias.detach(), torch.full((4,), -2.0 / (1 + 1e-5) ** 0.5))


@pytest.mark.parametrize("backbone", ["efficientnet-b0", "efficientnet-lite0"])
def test_prepared_fp32_model_gives_the_same_outputs(backbone):
    model = model_with_batch_statistics(backbone)
    before = {name: value.clone() for name, value in model.state_dict().items()}
    prepared = prepare_for_inference(model)
    images = torch.randn(3, 3, 64, 80, generator=torch.Generator().manual_seed(2))
    with torch.inference_mode():
        expected, got = model(images), prepared(images)
    torch.testing.assert_close(got["pose"], expected["pose"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got["scene_log_probs"], expected["scene_log_probs"], atol=1e-5, rtol=1e-5)
    for name in SELECTIONS:
        assert torch.equal(got[name], expected[name]), name
    # Every BatchNorm of the backbone is gone from the prepared copy, none from the original.
    assert not any(isinstance(m, nn.BatchNorm2d) for m in prepared.model.backbone.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.backbone.modules())
    assert all(torch.equal(before[name], value) for name, value in model.state_dict().items())
    assert prepared.model.backbone._conv_stem.weight.is_contiguous(memory_format=torch.channels_last)


def test_every_batch_norm_of_the_backbone_is_folded():
    model = model_with_batch_statistics()
    batch_norms = sum(isinstance(m, nn.BatchNorm2d) for m in model.backbone.modules())
    assert fold_backbone_batch_norms(model.backbone) == batch_norms
    assert not any(isinstance(m, nn.BatchNorm2d) for m in model.backbone.modules())


def test_prepared_model_refuses_training_bad_dtypes_and_a_second_preparation():
    original = model_with_batch_statistics()
    prepared = prepare_for_inference(original)
    with pytest.raises(RuntimeError, match="prepared for inference"):
        prepared.train()
    prepared.eval()  # eval stays allowed
    original.train()  # the original is still an ordinary, trainable model
    # The model class has no precision or layout switches: the wrapper holds the policy.
    flags = ("inference_only", "compute_dtype", "backbone_compute_dtype", "channels_last")
    assert not any(hasattr(model, flag) for model in (original, prepared.model) for flag in flags)
    with pytest.raises(ValueError, match="already prepared"):
        prepare_for_inference(prepared)
    with pytest.raises(ValueError, match="dtype"):
        prepare_for_inference(model_with_batch_statistics(), dtype=torch.float16)
    with pytest.raises(ValueError, match="backbone needs dtype"):
        prepare_for_inference(model_with_batch_statistics(), backbone_dtype=torch.bfloat16)


def test_the_model_does_not_switch_off_a_callers_autocast():
    # The model's own (absent) reduced-precision setting must not disable an outer autocast:
    # under CPU bf16 autocast the heads' linear layers return bf16 residuals.
    model = model_with_batch_statistics()
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        outputs = model(torch.randn(2, 3, 64, 64))
    assert outputs["position_residual"].dtype == torch.bfloat16


def test_bf16_weights_are_resident_and_the_heads_stay_fp32():
    prepared = prepare_for_inference(model_with_batch_statistics(), torch.bfloat16)
    model = prepared.model
    assert model.position_transformer.encoder.layers[0].self_attn.in_proj_weight.dtype == torch.bfloat16
    assert model.position_input_proj.weight.dtype == torch.bfloat16
    for module in (model.scene_classifier, model.position_head.output, model.orientation_head.output):
        assert module.weight.dtype == torch.float32
    assert prepared.model.position_centroids.dtype == torch.float32
    assert model.backbone._conv_stem.weight.dtype == torch.float32  # fp32 backbone by default
    # Both residual streams stay fp32: the encoders' (tokens cast up) and the decoders' (their
    # zeros take the dtype of the fp32 scene queries); only products' inputs are rounded.
    stream_dtypes = []
    for transformer in (model.position_transformer, model.orientation_transformer):
        for layer in list(transformer.encoder.layers) + list(transformer.decoder.layers):
            layer.register_forward_hook(lambda module, inputs, output: stream_dtypes.append(output[0].dtype))
    with torch.inference_mode():
        pose = prepared(torch.randn(2, 3, 64, 64))["pose"]
    assert pose.dtype == torch.float32 and torch.isfinite(pose).all()
    assert len(stream_dtypes) == 4 and set(stream_dtypes) == {torch.float32}


def test_a_bf16_backbone_runs_with_bf16_transformers():
    model = model_with_batch_statistics()
    prepared = prepare_for_inference(model, torch.bfloat16, backbone_dtype=torch.bfloat16)
    assert prepared.model.backbone._conv_stem.weight.dtype == torch.bfloat16
    images = torch.randn(2, 3, 64, 64, generator=torch.Generator().manual_seed(3))
    with torch.inference_mode():
        reduced, expected = prepared(images), model(images)
    assert reduced["pose"].dtype == torch.float32 and torch.isfinite(reduced["pose"]).all()
    # Rounded everywhere but the heads: close to fp32, not equal (an untrained backbone of 11
    # blocks amplifies bf16 rounding; unrelated outputs differ by about their own size).
    scale = expected["position_residual"].norm(dim=1).max()
    assert (reduced["position_residual"] - expected["position_residual"]).norm(dim=1).max() < 0.5 * scale


@pytest.mark.skipif(not bf16_supported("cpu"), reason="no native bf16 on this CPU")
def test_bf16_pose_is_within_a_centimetre_and_half_a_degree_on_the_trained_tiny_model():
    predictor = Predictor.from_checkpoint(ensure_trained("tiny", log=None))
    model, transform = predictor.model, predictor.transform
    root = ensure_rendered("tiny")
    dataset = PoseDataset(
        read_labels(root / "test.csv"),
        root,
        train=False,
        scene_names=predictor.scene_names,
        resize=transform.resize,
        crop=transform.crop,
    )
    images = torch.stack([dataset[i]["image"] for i in range(len(dataset))])
    difference = pose_difference(model, images)
    assert difference["images"] == len(dataset)
    # The tolerance for the typical image (measured: 0.23-0.47 cm, 0.05-0.08°).
    assert difference["median_position_m"] < 0.01
    assert difference["median_orientation_deg"] < 0.5
    # Arg-max near-ties may flip (measured 0-2 of 192 images); a broken path flips most.
    assert difference["selection_changes"] <= 0.05 * len(dataset)
    # Where nothing flipped, no image moves by more than a few centimetres or a degree
    # (measured at most 4.5 cm and 0.68°; unrelated poses differ by metres and tens of degrees).
    assert difference["max_position_m_unchanged"] < 0.10
    assert difference["max_orientation_deg_unchanged"] < 2.0
    fp32 = pose_difference(model, images[:8], dtype=torch.float32)
    assert fp32["max_position_m"] < 1e-5 and fp32["selection_changes"] == 0


@pytest.mark.slow
def test_the_wrapper_holds_the_policy_and_composes_the_models_stages():
    model = model_with_batch_statistics()
    prepared = prepare_for_inference(model, torch.bfloat16)
    assert isinstance(prepared, PreparedModel) and isinstance(prepared.model, C2FMSTransformer)
    assert (prepared.dtype, prepared.backbone_dtype, prepared.channels_last) == (torch.bfloat16, None, True)
    assert not prepared.training and not hasattr(prepared, "config")  # a runner, not an imitation of the model
    assert not any(parameter.requires_grad for parameter in prepared.parameters())
    # Every argument of the model's forward, and the same output keys.
    images = torch.randn(2, 3, 64, 64, generator=torch.Generator().manual_seed(4))
    given = {
        "scene": torch.tensor([2, 0]),
        "position_cluster": torch.tensor([1, 0]),
        "orientation_cluster": torch.tensor([0, 1]),
        "centroid_scene": torch.tensor([1, 1]),
    }
    with torch.inference_mode():
        expected = model(images, return_attention="per_head", **given)
        got = prepare_for_inference(model)(images, return_attention="per_head", **given)
    assert set(got) == set(expected)
    for name in ("scene", "position_cluster", "orientation_cluster"):
        assert torch.equal(got[name], expected[name]), name
    torch.testing.assert_close(got["pose"], expected["pose"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(
        got["attention"]["position"]["decoder_cross"],
        expected["attention"]["position"]["decoder_cross"],
        atol=1e-5,
        rtol=1e-5,
    )
    with pytest.raises(RuntimeError, match="prepared for inference"):
        prepared.train(True)
    assert not prepared.training
