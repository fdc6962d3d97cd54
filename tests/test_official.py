"""load_official / convert_official against the authors' reference weights and outputs.

Needs ``../shared/reference`` (the reference state dict, inputs and outputs computed with the
authors' code, and the key layout of their 7-Scenes checkpoints); skipped without it.
"""

import json
import math
from pathlib import Path

import pytest
import torch
from conftest import absent_shared

from c2f.clustering import Centroids
from c2f.errors import C2FError
from c2f.official import convert_official, load_official
from c2f.predictor import Predictor

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference"
SMALL = REFERENCE / "official_c2f_small.pt"
LAYOUT = REFERENCE / "official_c2f_7scenes_state_dict_layout.json"


@pytest.fixture(scope="module")
def reference():
    if not SMALL.exists():
        absent_shared("reference")
    return torch.load(SMALL, weights_only=True)


@pytest.fixture(scope="module")
def reference_model(reference):
    return load_official(
        reference["state_dict"],
        position_centroids=reference["inputs"]["position_centroids"],
        orientation_centroids=reference["inputs"]["orientation_centroids"],
    )


@pytest.fixture(scope="module")
def reference_run(reference, reference_model):
    with torch.no_grad():
        return reference_model(reference["inputs"]["img"]), reference_model.backbone(reference["inputs"]["img"])


@pytest.fixture(scope="module")
def layout():
    if not LAYOUT.exists():
        absent_shared("reference")
    return json.loads(LAYOUT.read_text())


def max_abs_diff(a, b):
    return (a - b).abs().max().item()


def test_reproduces_the_authors_outputs_within_1e_4(reference, reference_run):
    outputs, endpoints = reference_run
    expected = reference["outputs"]
    for ours, theirs in (
        ("pose", "pose"),
        ("scene_log_probs", "scene_log_distr"),
        ("position_cluster_log_probs", "position_cluster_log_distr"),
        ("orientation_cluster_log_probs", "orientation_cluster_log_distr"),
    ):
        assert outputs[ours].shape == expected[theirs].shape
        assert max_abs_diff(outputs[ours], expected[theirs]) < 1e-4, ours
    for name in ("reduction_3", "reduction_4"):
        assert max_abs_diff(endpoints[name], expected[name]) < 1e-4, name


def test_reference_config_is_read_off_the_shapes(reference, reference_model):
    config, theirs = reference_model.config, reference["config"]
    assert config.num_scenes == theirs["num_scenes"] == 3
    assert config.position_clusters == theirs["nclusters_position"]
    assert config.orientation_clusters == theirs["nclusters_orientation"]
    assert config.d_model == theirs["hidden_dim"] and config.feedforward == theirs["dim_feedforward"]
    assert config.position_encoder_layers == theirs["num_t_encoder_layers"] == 1
    assert config.orientation_decoder_layers == theirs["num_rot_decoder_layers"] == 1
    assert config.heads == reference["nhead_actually_used"] == 8
    assert not reference_model.training


def test_the_returned_quaternion_is_not_normalised_like_the_authors(reference, reference_run):
    outputs, _ = reference_run
    norms = outputs["pose"][:, 3:].norm(dim=1)
    torch.testing.assert_close(norms, reference["outputs"]["pose"][:, 3:].norm(dim=1), atol=1e-4, rtol=0)
    assert (norms - 1).abs().min() > 0.1


def test_four_heads_would_not_reproduce_the_reference(reference):
    # The paper says 4 heads; the released models ran 8. With 4 the same weights compute other poses.
    model = load_official(
        reference["state_dict"],
        reference["inputs"]["position_centroids"],
        reference["inputs"]["orientation_centroids"],
        heads=4,
    )
    endpoints = {name: reference["outputs"][name] for name in ("reduction_3", "reduction_4")}
    with torch.no_grad():
        outputs = model.select_and_regress(model.embed(endpoints))
    assert max_abs_diff(outputs["scene_log_probs"], reference["outputs"]["scene_log_distr"]) > 1e-2


def test_seven_scenes_layout_gives_the_used_parameter_count(layout):
    # Arithmetic of the authors' 7-Scenes model, from their key layout:
    total = sum(math.prod(shape) for key, shape in layout.items() if not key.endswith("num_batches_tracked"))
    assert total == 18_585_999  # their count: parameters + BatchNorm running means/variances
    torch.manual_seed(0)
    state_dict = {
        key: torch.zeros(shape, dtype=torch.long) if key.endswith("num_batches_tracked") else torch.randn(shape)
        for key, shape in layout.items()
    }
    model = load_official(state_dict, labels=REFERENCE / "labels" / "7scenes_all_scenes.csv")
    config = model.config
    assert (config.num_scenes, config.position_clusters, config.orientation_clusters) == (7, 1, 2)
    assert (
        config.position_encoder_layers,
        config.position_decoder_layers,
        config.orientation_encoder_layers,
        config.orientation_decoder_layers,
    ) == (6, 6, 6, 6)
    assert (config.d_model, config.feedforward, config.head_hidden, config.heads) == (256, 256, 1024, 8)
    # 18,585,999 - 4,462,596 (blocks 11-15, _conv_head, _bn1, _fc: never used, not built) =
    # 14,123,403 floats that matter, of which 16,160 are the used BatchNorm layers' running
    # means and variances: buffers, not parameters. That leaves 14,107,243 parameters.
    parameters = sum(parameter.numel() for parameter in model.parameters())
    running = sum(buffer.numel() for name, buffer in model.named_buffers() if "running_" in name)
    assert parameters == 14_107_243
    assert parameters + running == 14_123_403
    # ... and every value came across: each of their used tensors sits somewhere in our state dict.
    ours = model.state_dict()
    assert torch.equal(
        ours["position_transformer.decoder.layers.5.cross_attn.in_proj_weight"],
        state_dict["transformer_t.decoder.layers.5.multihead_attn.in_proj_weight"],
    )
    assert torch.equal(
        ours["orientation_transformer.encoder.layers.3.feedforward_norm.bias"],
        state_dict["transformer_rot.encoder.layers.3.norm2.bias"],
    )
    assert torch.equal(
        ours["backbone._blocks.10._bn2.running_var"], state_dict["backbone.0.body._blocks.10._bn2.running_var"]
    )
    assert torch.equal(ours["position_head.output.weight"], state_dict["regressor_head_t.fc_o.weight"])
    assert torch.equal(ours["positional_encoding.col_embed.weight"], state_dict["backbone.1.col_embed.weight"])
    ours_floats = sorted(
        float(value.double().sum())
        for key, value in ours.items()
        if value.is_floating_point() and "centroids" not in key
    )
    theirs_floats = sorted(
        float(value.double().sum())
        for key, value in state_dict.items()
        if value.is_floating_point()
        and not any(
            part in key for part in ("_conv_head", "body._bn1.", "_fc.", *[f"_blocks.{n}." for n in range(11, 16)])
        )
    )
    assert ours_floats == theirs_floats


def test_ms_transformer_weights_give_a_cluster_free_model(reference, reference_run):
    # MS-Transformer checkpoints are c2f ones without the two cluster classifiers.
    state_dict = {key: value for key, value in reference["state_dict"].items() if "cluster_embed" not in key}
    model = load_official(state_dict)
    assert (model.config.position_clusters, model.config.orientation_clusters) == (0, 0)
    endpoints = {name: reference["outputs"][name] for name in ("reduction_3", "reduction_4")}
    with torch.no_grad():
        outputs = model.select_and_regress(model.embed(endpoints))
    c2f_outputs, _ = reference_run
    # Same scene classifier; the pose is now the heads' output alone, i.e. the reference pose
    # minus the centroid of the cluster the reference selected (cluster 0 for both images).
    assert max_abs_diff(outputs["scene_log_probs"], reference["outputs"]["scene_log_distr"]) < 1e-4
    assert c2f_outputs["position_cluster"].tolist() == [0, 0] and c2f_outputs["orientation_cluster"].tolist() == [0, 0]
    centroids = torch.cat(
        [reference["inputs"]["position_centroids"][0], reference["inputs"]["orientation_centroids"][0]]
    )
    assert max_abs_diff(outputs["pose"], reference["outputs"]["pose"] - centroids) < 1e-4


def test_centroids_per_scene_or_shared(reference):
    state_dict = reference["state_dict"]
    shared = reference["inputs"]["position_centroids"]  # (2, 3): every scene gets it
    per_scene = torch.randn(3, 2, 4).numpy()
    model = load_official(state_dict, position_centroids=shared, orientation_centroids=per_scene)
    assert model.position_centroids.shape == (3, 2, 3)
    for scene in range(3):
        assert torch.equal(model.position_centroids[scene], shared)
    assert torch.equal(model.orientation_centroids, torch.from_numpy(per_scene))
    assert model.clustering == "authors"
    with pytest.raises(C2FError, match="'orientation_centroids'"):
        load_official(state_dict, position_centroids=shared, orientation_centroids=torch.zeros(3, 5, 4))


def test_a_c2f_file_without_centroids_is_refused_with_the_way_to_give_them(reference):
    state_dict = reference["state_dict"]
    with pytest.raises(C2FError, match=r"Kx=2, Kq=2\) carries no position or orientation centroids.*--labels"):
        load_official(state_dict)
    # half of them is no better: the other half would be zeros
    with pytest.raises(C2FError, match="carries no orientation centroids"):
        load_official(state_dict, position_centroids=reference["inputs"]["position_centroids"])


def test_paths_and_wrapped_state_dicts_load(reference, tmp_path):
    state_dict = reference["state_dict"]
    torch.save({"model": state_dict}, tmp_path / "wrapped.pth")
    torch.save(state_dict, tmp_path / "plain.pth")
    for source in (tmp_path / "wrapped.pth", str(tmp_path / "plain.pth"), {"state_dict": state_dict}):
        inputs = reference["inputs"]
        model = load_official(source, inputs["position_centroids"], inputs["orientation_centroids"])
        assert torch.equal(model.scene_classifier.weight, state_dict["scene_embed.weight"])


def test_bad_input_names_the_file_and_the_key(reference, tmp_path):
    state_dict = dict(reference["state_dict"])
    with pytest.raises(C2FError, match="missing.pth"):
        load_official(tmp_path / "missing.pth")
    (tmp_path / "garbage.pth").write_text("not a checkpoint")
    with pytest.raises(C2FError, match="garbage.pth"):
        load_official(tmp_path / "garbage.pth")
    torch.save([1, 2, 3], tmp_path / "list.pth")
    with pytest.raises(C2FError, match="list.pth.*state dict"):
        load_official(tmp_path / "list.pth")
    without_scene_embed = {key: value for key, value in state_dict.items() if not key.startswith("scene_embed")}
    torch.save(without_scene_embed, tmp_path / "partial.pth")
    with pytest.raises(C2FError, match="partial.pth.*'scene_embed.weight'.*missing"):
        load_official(tmp_path / "partial.pth")
    inconsistent = {**state_dict, "query_embed_rot.weight": torch.zeros(4, 256)}
    with pytest.raises(C2FError, match="'query_embed_rot.weight'.*shape"):
        load_official(inconsistent)
    unknown = {**state_dict, "pose_token_embed.weight": torch.zeros(1, 256)}
    with pytest.raises(C2FError, match="'pose_token_embed.weight'"):
        load_official(unknown)
    with pytest.raises(C2FError, match="'query_embed_t.weight'"):
        load_official({"something.else": torch.zeros(3)})
    with pytest.raises(C2FError, match="'a'.*tensor"):
        load_official({"a": [1, 2]})


def test_convert_official_writes_a_weights_only_checkpoint(reference, reference_run, tmp_path):
    out = tmp_path / "converted.pt"
    torch.save(reference["state_dict"], tmp_path / "official.pth")
    written = convert_official(
        tmp_path / "official.pth",
        out,
        position_centroids=reference["inputs"]["position_centroids"],
        orientation_centroids=reference["inputs"]["orientation_centroids"],
        scene_names=["chess", "fire", "heads"],
    )
    assert written == out
    checkpoint = torch.load(out, weights_only=True)
    # The c2f.checkpoint format: the model settings under "model_config", the centroids in the weights.
    assert set(checkpoint) >= {"format", "model", "model_config", "scene_names"}
    assert "config" not in checkpoint and "train_config" not in checkpoint
    assert checkpoint["scene_names"] == ["chess", "fire", "heads"]
    assert checkpoint["model_config"]["heads"] == 8
    assert checkpoint["model"]["position_centroids"].shape == (3, 2, 3)
    model = Predictor.from_checkpoint(out).model
    with torch.no_grad():
        outputs = model(reference["inputs"]["img"])
    expected, _ = reference_run
    torch.testing.assert_close(outputs["pose"], expected["pose"], rtol=0, atol=0)
    assert checkpoint["clustering"] == "authors"
    with pytest.raises(C2FError, match="2 scene names"):
        convert_official(
            tmp_path / "official.pth",
            tmp_path / "bad.pt",
            reference["inputs"]["position_centroids"],
            reference["inputs"]["orientation_centroids"],
            scene_names=["a", "b"],
        )


def test_convert_official_takes_a_centroids_object(reference, tmp_path):
    torch.save(reference["state_dict"], tmp_path / "official.pth")
    position = torch.randn(3, 2, 3).double().numpy()
    orientation = torch.randn(3, 2, 4).double().numpy()
    with pytest.raises(C2FError, match="clustering='authors'"):  # our recipe's ids are not the ones they learned
        convert_official(
            tmp_path / "official.pth", tmp_path / "x.pt", centroids=Centroids(["a", "b", "c"], position, orientation)
        )
    centroids = Centroids(["a", "b", "c"], position, orientation, clustering="authors")
    out = convert_official(tmp_path / "official.pth", tmp_path / "converted.pt", centroids=centroids)
    checkpoint = torch.load(out, weights_only=True)
    assert checkpoint["scene_names"] == ["a", "b", "c"]
    torch.testing.assert_close(checkpoint["model"]["position_centroids"], torch.from_numpy(position).float())
    torch.testing.assert_close(checkpoint["model"]["orientation_centroids"], torch.from_numpy(orientation).float())
