"""C2FMSTransformer: shapes, scene/cluster selection, centroids, gradients, MS-Transformer mode."""

import pytest
import torch
from conftest import model_with_batch_statistics

from c2f.checkpoint import make_checkpoint
from c2f.errors import C2FError
from c2f.loss import C2FLoss
from c2f.model import C2FMSTransformer, ModelConfig
from c2f.predictor import Predictor

SCENES, KX, KQ = 3, 2, 3


def small_config(**changes):
    values = dict(
        num_scenes=SCENES,
        position_clusters=KX,
        orientation_clusters=KQ,
        d_model=32,
        position_encoder_layers=1,
        position_decoder_layers=1,
        orientation_encoder_layers=1,
        orientation_decoder_layers=1,
        heads=4,
        feedforward=32,
        dropout=0.0,
        head_hidden=64,
    )
    values.update(changes)
    return ModelConfig(**values)


def distinct_centroids(scenes=SCENES, kx=KX, kq=KQ):
    """Centroids that differ between every scene and cluster (scene s, cluster k -> 10s + k)."""
    position = torch.arange(scenes * kx * 3, dtype=torch.float32).reshape(scenes, kx, 3)
    orientation = torch.arange(scenes * kq * 4, dtype=torch.float32).reshape(scenes, kq, 4) + 100
    return position, orientation


def images(batch=2, height=64, width=64, seed=0):
    return torch.randn(batch, 3, height, width, generator=torch.Generator().manual_seed(seed))


def small_model(**changes):
    """``small_config`` with real BatchNorm statistics (see conftest) and distinct centroids."""
    model = model_with_batch_statistics(**small_config(**changes).to_dict())
    kx, kq = model.config.position_clusters, model.config.orientation_clusters
    model.set_centroids(*distinct_centroids(SCENES, kx, kq))
    return model.eval()


@pytest.mark.parametrize("height,width", [(224, 224), (160, 160), (256, 192)])
def test_output_shapes_at_several_input_sizes(height, width):
    model = small_model()
    batch = 2
    with torch.no_grad():
        outputs = model(images(batch, height, width), return_attention=True)
    expected = {
        "pose": (batch, 7),
        "scene_log_probs": (batch, SCENES),
        "position_cluster_log_probs": (batch, KX),
        "orientation_cluster_log_probs": (batch, KQ),
        "scene": (batch,),
        "position_cluster": (batch,),
        "orientation_cluster": (batch,),
        "position_residual": (batch, 3),
        "orientation_residual": (batch, 4),
    }
    for name, shape in expected.items():
        assert outputs[name].shape == shape, name
    # Position reads stride 16, orientation stride 8.
    assert outputs["attention"]["position"]["grid"] == (height // 16, width // 16)
    assert outputs["attention"]["orientation"]["grid"] == (height // 8, width // 8)
    cells = (height // 8) * (width // 8)
    assert outputs["attention"]["orientation"]["encoder_self"].shape == (batch, 1, cells, cells)
    for name in ("scene_log_probs", "position_cluster_log_probs", "orientation_cluster_log_probs"):
        torch.testing.assert_close(outputs[name].exp().sum(1), torch.ones(batch))


def test_eval_selects_arg_max_scene_and_clusters_and_adds_the_centroid():
    model = small_model()
    with torch.no_grad():
        outputs = model(images(4))
    assert torch.equal(outputs["scene"], outputs["scene_log_probs"].argmax(1))
    assert torch.equal(outputs["position_cluster"], outputs["position_cluster_log_probs"].argmax(1))
    assert torch.equal(outputs["orientation_cluster"], outputs["orientation_cluster_log_probs"].argmax(1))
    position_centroids, orientation_centroids = distinct_centroids()
    for b in range(4):
        scene = outputs["scene"][b]
        expected_position = position_centroids[scene, outputs["position_cluster"][b]] + outputs["position_residual"][b]
        expected_orientation = (
            orientation_centroids[scene, outputs["orientation_cluster"][b]] + outputs["orientation_residual"][b]
        )
        torch.testing.assert_close(outputs["pose"][b, :3], expected_position)
        torch.testing.assert_close(outputs["pose"][b, 3:], expected_orientation)


@pytest.mark.parametrize("training", [False, True])
def test_ground_truth_scene_and_clusters_override_the_arg_max(training):
    model = small_model()
    batch_images = images(2)
    with torch.no_grad():
        free = model(batch_images)
        # A scene (and clusters) that are NOT the arg-max for each image.
        scene = (free["scene"] + 1) % SCENES
        position_cluster = (free["position_cluster"] + 1) % KX
        orientation_cluster = (free["orientation_cluster"] + 1) % KQ
        residual_of = {
            int(s): model(batch_images, scene=torch.full((2,), s))["position_residual"] for s in range(SCENES)
        }
        model.train(training)
        forced = model(batch_images, scene, position_cluster, orientation_cluster)
    assert torch.equal(forced["scene"], scene)
    assert torch.equal(forced["position_cluster"], position_cluster)
    assert torch.equal(forced["orientation_cluster"], orientation_cluster)
    position_centroids, orientation_centroids = distinct_centroids()
    for b in range(2):
        # The pose is built on the ground-truth scene's centroids, not the arg-max scene's.
        torch.testing.assert_close(
            forced["pose"][b, :3] - forced["position_residual"][b], position_centroids[scene[b], position_cluster[b]]
        )
        torch.testing.assert_close(
            forced["pose"][b, 3:] - forced["orientation_residual"][b],
            orientation_centroids[scene[b], orientation_cluster[b]],
        )
        if not training:  # (BatchNorm uses batch statistics in training: other residuals)
            # ... and on the ground-truth scene's embedding.
            torch.testing.assert_close(forced["position_residual"][b], residual_of[int(scene[b])][b])
            assert not torch.allclose(forced["position_residual"][b], residual_of[int(free["scene"][b])][b])
    # The scene distribution itself does not depend on which scene is selected.
    if not training:
        torch.testing.assert_close(forced["scene_log_probs"], free["scene_log_probs"])


def test_training_mode_without_ground_truth_raises():
    model = small_model().train()
    batch = images(2)
    scene, cluster = torch.tensor([0, 1]), torch.tensor([0, 1])
    with pytest.raises(ValueError, match="scene"):
        model(batch)
    with pytest.raises(ValueError, match="orientation_cluster"):
        model(batch, scene=scene, position_cluster=cluster)
    with pytest.raises(ValueError, match="position_cluster"):
        model(batch, scene=scene, orientation_cluster=cluster)
    with pytest.raises(ValueError, match="one id per image"):
        model.eval()(batch, scene=torch.tensor([0, 1, 2]))


def test_loss_gradients_reach_every_head_both_transformers_and_the_backbone():
    model = small_model().train()
    loss = C2FLoss()
    batch_images = images(2, 96, 96)
    scene, position_cluster, orientation_cluster = torch.tensor([0, 2]), torch.tensor([1, 0]), torch.tensor([2, 1])
    pose = torch.randn(2, 7)
    with torch.no_grad():  # move the zero-initialised biases off zero (see below)
        for name, parameter in model.named_parameters():
            if "transformer" in name and parameter.dim() == 1:
                parameter.add_(0.1 * torch.randn_like(parameter))
    outputs = model(batch_images, scene, position_cluster, orientation_cluster)
    loss(outputs, pose, scene, position_cluster, orientation_cluster)["total"].backward()
    d = model.config.d_model
    for name, parameter in model.named_parameters():
        gradient = parameter.grad
        assert gradient is not None, name
        if ".decoder.layers.0.self_attn" in name:
            # DETR's decoder starts from tgt = zeros: every scene slot enters the first
            # self-attention as the same vector (LayerNorm of a constant is its bias), so the
            # attention weights cannot matter (all values are equal) and neither can that norm's
            # scale. The query/key projections and the norm scale never get a gradient; the value
            # projection does once the biases are non-zero (they start at zero).
            if name.endswith("self_attn_norm.weight"):
                assert gradient.abs().max() == 0, name
                continue
            if name.endswith(("in_proj_weight", "in_proj_bias")):
                # (zero up to rounding: the equal scores are not bit-equal after the projections)
                assert gradient[: 2 * d].abs().max() <= 1e-4 * gradient[2 * d :].abs().max(), name
                gradient = gradient[2 * d :]
        if name == "scene_classifier.bias":
            # One bias shared by every scene's score cancels in the log-softmax over scenes: its
            # gradient is zero up to rounding (whether rounding leaves 0 or 1e-8 is luck).
            assert gradient.abs().max() <= 1e-6 * model.scene_classifier.weight.grad.abs().max(), name
            continue
        assert gradient.abs().max() > 0, name
    # Only the rows / columns of the positional tables that a 96x96 image uses (12 at stride 8).
    row_gradient = model.positional_encoding.row_embed.weight.grad.abs().sum(1)
    assert (row_gradient[:12] > 0).all() and (row_gradient[12:] == 0).all()
    assert loss.s_x.grad is not None and loss.s_q.grad is not None


def test_ms_transformer_mode_has_no_clusters_and_regresses_the_pose_directly():
    model = small_model(position_clusters=0, orientation_clusters=0)
    assert not any("cluster" in name for name, _ in model.named_parameters())
    assert model.position_centroids.shape == (SCENES, 0, 3)
    assert model.orientation_centroids.shape == (SCENES, 0, 4)
    with torch.no_grad():
        outputs = model(images(2))
    torch.testing.assert_close(
        outputs["pose"], torch.cat([outputs["position_residual"], outputs["orientation_residual"]], 1), rtol=0, atol=0
    )
    assert outputs["position_cluster_log_probs"].shape == (2, 0)
    assert outputs["orientation_cluster_log_probs"].shape == (2, 0)
    assert outputs["position_cluster"].tolist() == [-1, -1]
    # Training needs only the scene.
    model.train()
    outputs = model(images(2), scene=torch.tensor([0, 1]))
    terms = C2FLoss()(outputs, torch.randn(2, 7), torch.tensor([0, 1]))
    assert terms["position_cluster_nll"] == 0 and terms["orientation_cluster_nll"] == 0


def test_clusters_on_one_branch_only():
    model = small_model(position_clusters=0, orientation_clusters=2)
    with torch.no_grad():
        outputs = model(images(2))
    _, orientation_centroids = distinct_centroids(SCENES, 0, 2)
    torch.testing.assert_close(outputs["pose"][:, :3], outputs["position_residual"], rtol=0, atol=0)
    expected = orientation_centroids[outputs["scene"], outputs["orientation_cluster"]] + outputs["orientation_residual"]
    torch.testing.assert_close(outputs["pose"][:, 3:], expected)
    assert outputs["position_cluster_log_probs"].shape == (2, 0)
    assert outputs["orientation_cluster_log_probs"].shape == (2, 2)


@pytest.mark.parametrize("mode,head_axis", [(True, ()), ("per_head", (4,))])
def test_attention_weights_have_the_right_shape_sum_to_one_and_change_nothing(mode, head_axis):
    model = small_model(position_encoder_layers=2, orientation_decoder_layers=2)
    batch_images = images(2, 64, 96)
    with torch.no_grad():
        plain = model(batch_images)
        observed = model(batch_images, return_attention=mode)
    for name in plain:
        assert torch.equal(plain[name], observed[name]), name
    assert "attention" not in plain
    position, orientation = observed["attention"]["position"], observed["attention"]["orientation"]
    position_cells, orientation_cells = 4 * 6, 8 * 12
    assert position["encoder_self"].shape == (2, 2, *head_axis, position_cells, position_cells)
    assert position["decoder_cross"].shape == (2, 1, *head_axis, SCENES, position_cells)
    assert orientation["decoder_self"].shape == (2, 2, *head_axis, SCENES, SCENES)
    assert orientation["decoder_cross"].shape == (2, 2, *head_axis, SCENES, orientation_cells)
    for branch in (position, orientation):
        for name in ("encoder_self", "decoder_self", "decoder_cross"):
            torch.testing.assert_close(branch[name].sum(-1), torch.ones(branch[name].shape[:-1]))


def test_set_centroids_broadcasts_one_set_and_rejects_wrong_shapes():
    model = small_model()
    one_set = torch.randn(KX, 3)
    model.set_centroids(position_centroids=one_set)
    for scene in range(SCENES):
        torch.testing.assert_close(model.position_centroids[scene], one_set)
    with pytest.raises(ValueError, match="orientation_centroids"):
        model.set_centroids(orientation_centroids=torch.zeros(SCENES, KQ + 1, 4))
    assert "position_centroids" in model.state_dict() and "orientation_centroids" in model.state_dict()


def test_config_round_trip_and_errors():
    config = small_config(pretrained_backbone="weights.pth")
    assert ModelConfig.from_dict(config.to_dict()) == config
    assert ModelConfig.from_dict({"num_scenes": 7}) == ModelConfig(num_scenes=7)
    with pytest.raises(C2FError, match="'hidden_dim'"):
        ModelConfig.from_dict({"num_scenes": 7, "hidden_dim": 256})
    with pytest.raises(C2FError, match="'heads'"):
        ModelConfig(num_scenes=7, d_model=30, heads=4)
    with pytest.raises(C2FError, match="'num_scenes'"):  # 0, "not known yet", builds no model
        C2FMSTransformer(ModelConfig.from_dict({"d_model": 32}))
    with pytest.raises(C2FError, match="'position_clusters'"):
        ModelConfig(num_scenes=2, position_clusters=-1)
    with pytest.raises(C2FError, match="'attention_dropout'"):
        ModelConfig(num_scenes=2, attention_dropout=1.5)
    assert ModelConfig(num_scenes=2, attention_dropout=0.0).attention_dropout == 0.0


def test_checkpoint_round_trip_with_weights_only(tmp_path):
    model = small_model()
    path = tmp_path / "model.pt"
    torch.save(make_checkpoint(model, ["a", "b", "c"]), path)
    torch.load(path, weights_only=True)  # plain tensors, lists and dicts only
    predictor = Predictor.from_checkpoint(path)
    loaded, checkpoint = predictor.model, predictor.checkpoint
    assert checkpoint["scene_names"] == ["a", "b", "c"]
    assert loaded.config == model.config and not loaded.training
    with torch.no_grad():
        expected, got = model(images(2)), loaded(images(2))
    torch.testing.assert_close(got["pose"], expected["pose"], rtol=0, atol=0)
    torch.testing.assert_close(loaded.orientation_centroids, model.orientation_centroids)
    with pytest.raises(C2FError, match="scene_names"):
        make_checkpoint(model, ["a"])
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(C2FError, match="broken.pt"):
        Predictor.from_checkpoint(tmp_path / "broken.pt")
    # An old training checkpoint: "config" holds the training settings, "model_config" the model's.
    current = make_checkpoint(model)
    training_style = {
        "model": current["model"],
        "model_config": current["model_config"],
        "scene_names": current["scene_names"],
        "config": {"lr": 1e-4, "batch_size": 8},
    }
    torch.save(training_style, tmp_path / "training.pt")
    assert Predictor.from_checkpoint(tmp_path / "training.pt").model.config == model.config
    torch.save({"config": model.config.to_dict()}, tmp_path / "no_model.pt")
    with pytest.raises(C2FError, match="'model'"):
        Predictor.from_checkpoint(tmp_path / "no_model.pt")


def test_seven_scenes_configuration_has_the_authors_used_parameter_count():
    # The authors' 7-Scenes model holds 18,585,999 floats; 4,462,596 of them are backbone parts it
    # never uses (blocks 11-15, _conv_head, _bn1, _fc), which our backbone does not build. Of the
    # remaining 14,123,403, 16,160 are BatchNorm running means/variances (buffers, not
    # parameters), which leaves 14,107,243 trainable parameters. Heads do not change the count.
    config = ModelConfig(num_scenes=7, position_clusters=1, orientation_clusters=2, heads=4)
    model = C2FMSTransformer(config)
    assert sum(parameter.numel() for parameter in model.parameters()) == 14_107_243
    running_statistics = sum(buffer.numel() for name, buffer in model.named_buffers() if "running_" in name)
    assert running_statistics == 16_160
