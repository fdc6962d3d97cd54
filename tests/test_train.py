"""Training engine: loss goes down, exact resume after SIGKILL, checkpoint errors (several processes:
test_distributed.py)."""

import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from conftest import REFERENCE, REPO_ROOT, tiny_overrides

from c2f.checkpoint import read_checkpoint as load_checkpoint
from c2f.data.labels import read_labels, write_labels
from c2f.errors import C2FError
from c2f.evaluate import evaluate_predictor
from c2f.model import model_from_checkpoint
from c2f.official import official_state_dict
from c2f.predictor import Predictor
from c2f.train import apply_overrides, load_preset, read_metrics, train


def config_for_tests(**extra):
    return apply_overrides(load_preset("tiny"), tiny_overrides(**extra))


def test_overrides_parse_and_reject_unknown_fields():
    config = apply_overrides(
        load_preset("tiny"), ["epochs=3", "model.d_model=48", "lr=1e-3", 'freeze=["backbone.*"]', "heads=2"]
    )
    assert config.epochs == 3 and config.model.d_model == 48 and config.lr == 1e-3
    assert config.freeze == ["backbone.*"] and config.model.heads == 2
    with pytest.raises(C2FError, match="unknown setting 'epoch'"):
        apply_overrides(config, ["epoch=3"])
    with pytest.raises(C2FError, match="expected FIELD=VALUE"):
        apply_overrides(config, ["epochs"])
    with pytest.raises(C2FError, match="unknown preset 'nope'"):
        load_preset("nope")


def test_paper_presets_hold_the_papers_hyper_parameters():
    seven, cambridge = load_preset("7scenes"), load_preset("cambridge")
    for config in (seven, cambridge):
        assert config.batch_size == 8 and config.lr == 1e-4 and config.adam_eps == 1e-10
        assert config.adam_betas == [0.9, 0.999] and config.weight_decay == 1e-4
        assert config.model.backbone == "efficientnet-b0" and config.model.d_model == 256
    assert (seven.s_x, seven.s_q, seven.lr_step) == (0.0, -3.0, 10)
    assert (seven.model.position_clusters, seven.model.orientation_clusters) == (1, 2)
    assert (cambridge.s_x, cambridge.s_q, cambridge.lr_step) == (-3.0, -6.5, 200)
    assert (cambridge.model.position_clusters, cambridge.model.orientation_clusters) == (4, 4)


def test_short_training_lowers_the_loss(mini_data, tmp_path):
    config = config_for_tests(epochs=6, lr=3e-3, lr_step=100)
    last = train(config, mini_data, mini_data / "train.csv", tmp_path / "run", log=lambda *_: None)
    metrics = read_metrics(tmp_path / "run")
    losses = [m["total"] for m in metrics if "total" in m]
    assert all(np.isfinite(losses))
    assert np.mean(losses[-4:]) < np.mean(losses[:4]) - 0.5
    for key in (
        "step",
        "epoch",
        "pose",
        "position",
        "orientation",
        "scene_nll",
        "position_cluster_nll",
        "orientation_cluster_nll",
        "s_x",
        "s_q",
        "lr",
        "images_per_s",
    ):
        assert key in metrics[-1]
    checkpoint = load_checkpoint(last)
    assert set(checkpoint) == {"format", "model", "model_config", "train_config", "scene_names", "clustering", "resume"}
    assert checkpoint["clustering"] == "ours"
    assert set(checkpoint["resume"]) == {
        "optimizer",
        "scheduler",
        "loss",
        "epoch",
        "step",
        "rng",
        "world_size",
        "global_batch",
    }
    assert checkpoint["resume"]["step"] == len(losses) and checkpoint["model"]["position_centroids"].shape == (2, 2, 3)
    with pytest.raises(C2FError, match="exists: pass --resume"):
        train(config, mini_data, mini_data / "train.csv", tmp_path / "run", log=lambda *_: None)


RUN_SCRIPT = textwrap.dedent("""
    import os, signal, sys
    import torch
    torch.set_num_threads(1)
    from c2f.train import apply_overrides, load_preset, train
    data, out, kill_at, resume = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4] == "resume"
    config = apply_overrides(load_preset("tiny"), sys.argv[5:])
    def on_step(step, terms):
        if step == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)   # no clean-up of any kind: as a killed job
    train(config, data, os.path.join(data, "train.csv"), out, resume=resume, on_step=on_step, log=lambda *a: None)
""")


def run_training(args, env=None):
    return subprocess.run(
        [sys.executable, "-c", RUN_SCRIPT, *map(str, args)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
        timeout=600,
    )


@pytest.mark.slow
def test_resume_after_sigkill_mid_epoch_gives_the_same_weights(mini_data, tmp_path):
    overrides = tiny_overrides(epochs=2, checkpoint_every=3, deterministic=True)
    whole = run_training([mini_data, tmp_path / "whole", -1, "fresh", *overrides])
    assert whole.returncode == 0, whole.stderr
    killed = run_training([mini_data, tmp_path / "killed", 5, "fresh", *overrides])
    assert killed.returncode == -signal.SIGKILL
    interrupted = load_checkpoint(tmp_path / "killed" / "last.pt")
    steps_per_epoch = load_checkpoint(tmp_path / "whole" / "last.pt")["resume"]["step"] // 2
    assert interrupted["resume"]["step"] == 3 and 0 < interrupted["resume"]["step"] < steps_per_epoch  # mid-epoch
    resumed = run_training([mini_data, tmp_path / "killed", -1, "resume", *overrides])
    assert resumed.returncode == 0, resumed.stderr
    a = load_checkpoint(tmp_path / "whole" / "last.pt")
    b = load_checkpoint(tmp_path / "killed" / "last.pt")
    assert a["resume"]["step"] == b["resume"]["step"]
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    assert torch.equal(a["resume"]["loss"]["s_x"], b["resume"]["loss"]["s_x"])
    # the metrics log has every step exactly once
    steps = [m["step"] for m in read_metrics(tmp_path / "killed") if "total" in m]
    assert steps == list(range(1, a["resume"]["step"] + 1))


def test_truncated_and_foreign_checkpoints_give_clear_errors(mini_data, tmp_path):
    config = config_for_tests(epochs=1, max_steps=2)
    last = train(config, mini_data, mini_data / "train.csv", tmp_path / "run", log=lambda *_: None)
    data = last.read_bytes()
    broken = tmp_path / "broken.pt"
    broken.write_bytes(data[: len(data) // 2])
    with pytest.raises(C2FError, match="broken.pt: not a readable checkpoint"):
        load_checkpoint(broken)
    checkpoint = load_checkpoint(last)
    other = dict(checkpoint, model_config=dict(checkpoint["model_config"], d_model=48))
    with pytest.raises(C2FError, match="does not fit the config"):
        model_from_checkpoint(other, "other.pt")
    # labels with a scene the checkpoint does not know
    labels = (mini_data / "test.csv").read_text().splitlines()
    scene = labels[1].split(",")[0]
    (tmp_path / "foreign.csv").write_text(
        "\n".join([labels[0]] + [line.replace(scene, "elsewhere", 1) for line in labels[1:]])
    )
    with pytest.raises(C2FError, match="scene 'elsewhere' is not one of the model's scenes"):
        evaluate_predictor(Predictor.from_checkpoint(last), mini_data, tmp_path / "foreign.csv", progress=False)


def test_predict_and_evaluate_agree(mini_data, tmp_path):
    last = train(config_for_tests(epochs=1), mini_data, mini_data / "train.csv", tmp_path / "run", log=lambda *_: None)
    predictor = Predictor.from_checkpoint(last)
    report = evaluate_predictor(predictor, mini_data, mini_data / "test.csv", tmp_path / "report.json", progress=False)
    saved = json.loads((tmp_path / "report.json").read_text())
    assert set(saved["scenes"]) <= set(saved["scene_names"]) and "average" in saved and "scene_accuracy" in saved
    for values in saved["scenes"].values():
        assert {"median_position_m", "median_orientation_deg"} <= set(values)
    rows = (tmp_path / "report.predictions.csv").read_text().splitlines()[1:]
    assert len(rows) == report["average"]["images"]
    first = rows[0].split(",")
    predicted = predictor.predict_files([mini_data / first[0]])[0]
    assert predicted["scene"] == first[2]
    np.testing.assert_allclose(predicted["t"] + predicted["q"], [float(v) for v in first[3:10]], atol=1e-5)
    result = subprocess.run(
        [sys.executable, "-m", "c2f", "predict", "--checkpoint", str(last), str(mini_data / first[0])],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    line = json.loads(result.stdout.strip().splitlines()[-1])
    assert set(line) == {"image", "scene", "t", "q"} and line["scene"] == first[2]
    # The prepared fp32 model (--runtime torch) reports the same errors; the report says which model ran.
    fast = evaluate_predictor(
        Predictor.from_checkpoint(last, runtime="torch"),
        mini_data,
        mini_data / "test.csv",
        tmp_path / "fast.json",
        progress=False,
    )
    assert json.loads((tmp_path / "fast.json").read_text())["runtime"] == "torch"
    assert saved["runtime"] == "eager" and saved["precision"] == "fp32"
    for name, values in report["scenes"].items():
        assert fast["scenes"][name]["median_position_m"] == pytest.approx(values["median_position_m"], abs=1e-5)
        assert fast["scenes"][name]["scene_accuracy"] == values["scene_accuracy"]
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "c2f",
            "predict",
            "--runtime",
            "torch",
            "--checkpoint",
            str(last),
            str(mini_data / first[0]),
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    fast_line = json.loads(result.stdout.strip().splitlines()[-1])
    np.testing.assert_allclose(fast_line["t"] + fast_line["q"], line["t"] + line["q"], atol=1e-5)


def test_initialise_from_ms_transformer_and_freeze_by_pattern(mini_data, tmp_path):
    """c2f starts from an MS-Transformer run (the paper's recipe); frozen parameters never move."""
    quiet = {"log": lambda *_: None}
    ms = train(
        config_for_tests(epochs=1, **{"model.position_clusters": 0, "model.orientation_clusters": 0}),
        mini_data,
        mini_data / "train.csv",
        tmp_path / "ms",
        **quiet,
    )
    ms_weights = load_checkpoint(ms)["model"]
    c2f = train(
        config_for_tests(epochs=1, init_from=str(ms), freeze='["backbone.*","position_transformer.*"]'),
        mini_data,
        mini_data / "train.csv",
        tmp_path / "c2f",
        **quiet,
    )
    weights = load_checkpoint(c2f)["model"]
    frozen = [
        k
        for k in weights
        if k.startswith(("backbone.", "position_transformer.")) and "running" not in k and "num_batches" not in k
    ]
    assert frozen and all(torch.equal(weights[k], ms_weights[k]) for k in frozen)
    moved = [k for k in weights if k.startswith("orientation_transformer.") and weights[k].is_floating_point()]
    assert any(not torch.equal(weights[k], ms_weights[k]) for k in moved)
    assert weights["position_cluster_classifier.weight"].shape[0] == 2  # the new heads exist and were trained
    with pytest.raises(C2FError, match="matches no parameter"):
        train(
            config_for_tests(epochs=1, freeze='["nothing.*"]'),
            mini_data,
            mini_data / "train.csv",
            tmp_path / "bad",
            **quiet,
        )


@pytest.mark.parametrize("clusters", [2, 0])
def test_negating_label_quaternions_changes_no_trained_weight(mini_data, tmp_path, clusters):
    labels = read_labels(mini_data / "train.csv")
    flipped = labels.subset(np.arange(len(labels)))
    flipped.orientation[::3] *= -1.0  # a third of the rows, the same rotations
    write_labels(flipped, tmp_path / "flipped.csv")
    assert not np.array_equal(read_labels(tmp_path / "flipped.csv").orientation, labels.orientation)
    config = config_for_tests(
        epochs=1, deterministic=True, **{"model.position_clusters": clusters, "model.orientation_clusters": clusters}
    )
    quiet = dict(log=lambda *_: None)
    a = load_checkpoint(train(config, mini_data, mini_data / "train.csv", tmp_path / "as_is", **quiet))
    b = load_checkpoint(train(config, mini_data, tmp_path / "flipped.csv", tmp_path / "flipped", **quiet))
    assert a["resume"]["step"] == b["resume"]["step"] > 0
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    assert torch.equal(a["resume"]["loss"]["s_q"], b["resume"]["loss"]["s_q"])


@pytest.fixture(scope="module")
def run_from_authors_weights(mini_data, tmp_path_factory):
    """One epoch from the authors' 8-head reference weights, their first two blocks frozen."""
    if not REFERENCE.is_dir():
        pytest.skip("../shared/reference is not present")
    reference = torch.load(REFERENCE / "official_c2f_small.pt", weights_only=True)
    folder = tmp_path_factory.mktemp("authors_init")
    torch.save(reference["state_dict"], folder / "authors.pth")
    sizes = {
        "model.backbone": "efficientnet-b0",
        "model.d_model": 256,
        "model.feedforward": 256,
        "model.head_hidden": 1024,
        **{
            f"model.{branch}_{stack}_layers": 1
            for branch in ("position", "orientation")
            for stack in ("encoder", "decoder")
        },
    }
    overrides = tiny_overrides(epochs=1, **sizes)
    overrides += [
        f"init_from={folder / 'authors.pth'}",
        'freeze=["backbone._conv_stem.*", "backbone._bn0.*", "backbone._blocks.0.*", "backbone._blocks.1.*"]',
    ]
    config = apply_overrides(load_preset("tiny"), overrides)
    assert config.model.heads == 4
    lines = []
    last = train(config, mini_data, mini_data / "train.csv", folder / "run", log=lines.append)
    return official_state_dict(reference["state_dict"])[1], load_checkpoint(last), lines


def test_initialising_from_the_authors_weights_keeps_their_8_heads(run_from_authors_weights):
    _, checkpoint, lines = run_from_authors_weights
    assert checkpoint["model_config"]["heads"] == 8
    assert model_from_checkpoint(checkpoint).position_transformer.encoder.layers[0].self_attn.heads == 8
    assert any("trained with 8 attention heads" in line for line in lines)


def test_frozen_batch_norm_statistics_do_not_move(run_from_authors_weights):
    initial, checkpoint, _ = run_from_authors_weights
    trained = checkpoint["model"]
    for name in (
        "backbone._bn0.running_mean",
        "backbone._blocks.1._bn1.running_var",
        "backbone._blocks.0._depthwise_conv.weight",
    ):
        assert torch.equal(trained[name], initial[name]), name
    # the trainable blocks' statistics did move, so the comparison can fail
    assert not torch.allclose(
        trained["backbone._blocks.3._bn1.running_mean"], initial["backbone._blocks.3._bn1.running_mean"]
    )


def test_paper_presets_name_their_row_and_warn_without_a_starting_model(mini_data, tmp_path):
    for name, table in (("7scenes", "Table III"), ("cambridge", "Table II"), ("all", "Table V")):
        preset = load_preset(name)
        assert preset.reproduces.startswith(table) and table in preset.description
    lines = []
    config = config_for_tests(epochs=1, reproduces="Table III (7Scenes), row c2f-MS-Transformer")
    train(config, mini_data, mini_data / "train.csv", tmp_path / "run", log=lines.append)
    warnings = [line for line in lines if line.startswith("warning: this recipe reproduces Table III")]
    assert len(warnings) == 1 and "no row of the paper" in warnings[0]


def test_validation_uses_the_held_out_rows_of_the_runs_scenes(mini_data, tmp_path):
    scene = read_labels(mini_data / "train.csv").scene_names[0]
    config = config_for_tests(epochs=1, validate_every=1, scenes=f'["{scene}"]')
    train(
        config,
        mini_data,
        mini_data / "train.csv",
        tmp_path / "run",
        val_labels_path=mini_data / "test.csv",
        log=lambda *_: None,
    )
    (validation,) = [m for m in read_metrics(tmp_path / "run") if "validation" in m]
    test_rows = read_labels(mini_data / "test.csv").select(scenes=[scene])
    assert validation["validation"]["images"] == len(test_rows) and validation["epoch"] == 0


def test_initialising_takes_each_scenes_own_query_by_name(mini_data, tmp_path):
    quiet = {"log": lambda *_: None}
    no_clusters = {"model.position_clusters": 0, "model.orientation_clusters": 0}
    ms = train(config_for_tests(epochs=1, **no_clusters), mini_data, mini_data / "train.csv", tmp_path / "ms", **quiet)
    ms_checkpoint = load_checkpoint(ms)
    second = ms_checkpoint["scene_names"][1]
    frozen = '["position_scene_queries.*", "orientation_scene_queries.*"]'
    run = train(
        config_for_tests(epochs=1, init_from=str(ms), scenes=f'["{second}"]', freeze=frozen),
        mini_data,
        mini_data / "train.csv",
        tmp_path / "one",
        **quiet,
    )
    checkpoint = load_checkpoint(run)
    assert checkpoint["scene_names"] == [second]
    for key in ("position_scene_queries.weight", "orientation_scene_queries.weight"):
        assert torch.equal(checkpoint["model"][key][0], ms_checkpoint["model"][key][1]), key


def test_runtime_only_settings_may_change_on_resume(mini_data, tmp_path):
    class Stop(Exception):
        pass

    def stop_at_two(step, terms):
        if step == 2:
            raise Stop  # as a run killed after its step-2 checkpoint

    with pytest.raises(Stop):
        train(
            config_for_tests(epochs=2, checkpoint_every=1),
            mini_data,
            mini_data / "train.csv",
            tmp_path / "run",
            log=lambda *_: None,
            on_step=stop_at_two,
        )
    lines = []
    resumed = config_for_tests(epochs=2, checkpoint_every=1, progress=True, log_every=3)
    last = train(resumed, mini_data, mini_data / "train.csv", tmp_path / "run", resume=True, log=lines.append)
    checkpoint = load_checkpoint(last)
    assert checkpoint["resume"]["step"] > 2 and checkpoint["train_config"]["log_every"] == 3
    assert not any("ignoring changed" in line for line in lines)


@pytest.mark.slow
def test_loader_workers_change_no_weight(mini_data, tmp_path):
    """Each sample's augmentation comes from its own seed, not from a worker's RNG."""
    runs = {}
    for workers in (0, 2):
        config = config_for_tests(epochs=1, deterministic=True, num_workers=workers)
        runs[workers] = load_checkpoint(
            train(config, mini_data, mini_data / "train.csv", tmp_path / f"w{workers}", log=None)
        )
    assert runs[0]["resume"]["step"] == runs[2]["resume"]["step"] > 0
    for key, value in runs[0]["model"].items():
        assert torch.equal(value, runs[2]["model"][key]), key


@pytest.mark.slow
def test_bf16_runs_the_model_under_autocast_and_the_loss_in_fp32(mini_data, tmp_path):
    from c2f.data.dataset import PoseDataset
    from c2f.engine.run import TrainingModule
    from c2f.loss import C2FLoss

    no_clusters = {"model.position_clusters": 0, "model.orientation_clusters": 0}
    first = train(
        config_for_tests(max_steps=1, **no_clusters), mini_data, mini_data / "train.csv", tmp_path / "r", log=None
    )
    model = model_from_checkpoint(load_checkpoint(first))
    seen = []
    model.position_head.register_forward_hook(lambda module, inputs, output: seen.append(output.dtype))
    dataset = PoseDataset(mini_data / "train.csv", mini_data, train=False, resize=48, crop=48)
    batch = torch.utils.data.default_collate([dataset[row] for row in range(2)])
    for autocast, expected in ((None, torch.float32), (torch.bfloat16, torch.bfloat16)):
        outputs, terms = TrainingModule(model, C2FLoss(), autocast=autocast).train()(batch)
        assert seen[-1] == expected
        assert outputs["pose"].dtype == terms["total"].dtype == torch.float32 and torch.isfinite(terms["total"])
    lines = []
    config = config_for_tests(epochs=1, precision="bf16")
    train(config, mini_data, mini_data / "train.csv", tmp_path / "bf16", log=lines.append)
    assert all(np.isfinite(m["total"]) for m in read_metrics(tmp_path / "bf16") if "total" in m)
    assert any("precision bf16" in line for line in lines)


def test_a_checkpoint_from_when_batch_size_was_per_process_resumes_at_its_global_batch(mini_data, tmp_path):
    class Stop(Exception):
        pass

    def stop_at_two(step, terms):
        if step == 2:
            raise Stop  # a run killed after its step-2 checkpoint

    with pytest.raises(Stop):
        config = config_for_tests(epochs=2, checkpoint_every=1)
        train(config, mini_data, mini_data / "train.csv", tmp_path / "run", log=None, on_step=stop_at_two)
    last = tmp_path / "run" / "last.pt"
    checkpoint = load_checkpoint(last)
    # as an older version wrote it for two processes of batch 1 each: no global_batch, batch_size per process
    checkpoint["resume"]["world_size"] = 2
    del checkpoint["resume"]["global_batch"]
    checkpoint["train_config"]["batch_size"] = 1
    torch.save(checkpoint, last)
    lines = []
    resumed = train(
        config_for_tests(epochs=2), mini_data, mini_data / "train.csv", tmp_path / "run", resume=True, log=lines.append
    )
    state = load_checkpoint(resumed)
    assert state["train_config"]["batch_size"] == state["resume"]["global_batch"] == 2
    assert any("resuming a run of 2 process(es) with 1: the same global batch (2)" in line for line in lines), lines
    whole = load_checkpoint(
        train(config_for_tests(epochs=2), mini_data, mini_data / "train.csv", tmp_path / "w", log=None)
    )
    assert state["resume"]["step"] == whole["resume"]["step"]  # the same steps per epoch as a run at batch 2


def test_training_puts_back_the_global_flags_it_turned(mini_data, tmp_path, monkeypatch):
    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    assert not torch.are_deterministic_algorithms_enabled()
    during = []

    def record(step, terms):
        during.append((torch.are_deterministic_algorithms_enabled(), os.environ.get("CUBLAS_WORKSPACE_CONFIG")))

    train(
        config_for_tests(epochs=1, deterministic=True),
        mini_data,
        mini_data / "train.csv",
        tmp_path / "run",
        log=lambda *_: None,
        on_step=record,
    )
    assert during and all(enabled and workspace for enabled, workspace in during)  # the run had them on
    assert not torch.are_deterministic_algorithms_enabled()  # ... and the caller has them off again
    assert "CUBLAS_WORKSPACE_CONFIG" not in os.environ


def test_channels_last_training_gives_the_contiguous_layouts_loss_and_gradients():
    """TrainingModule runs the model channels-last (oneDNN's native layout: faster, not bit for
    bit): one training step's loss and every gradient agree with the contiguous model's."""
    import copy

    from c2f.engine.run import TrainingModule
    from c2f.loss import C2FLoss
    from c2f.model import C2FMSTransformer, ModelConfig

    torch.manual_seed(0)
    config = ModelConfig(num_scenes=2, d_model=32, position_clusters=0, orientation_clusters=0, dropout=0.0)
    contiguous = C2FMSTransformer(config).train()
    channels_last = copy.deepcopy(contiguous)
    module = TrainingModule(channels_last, C2FLoss()).train()
    assert channels_last.backbone._conv_stem.weight.is_contiguous(memory_format=torch.channels_last)
    generator = torch.Generator().manual_seed(1)
    batch = {
        "image": torch.randn(4, 3, 64, 80, generator=generator),
        "scene": torch.tensor([0, 1, 1, 0]),
        "pose": torch.cat(
            [
                torch.randn(4, 3, generator=generator),
                torch.nn.functional.normalize(torch.randn(4, 4, generator=generator)),
            ],
            1,
        ),
    }
    torch.manual_seed(2)  # the same drop-connect draws in both
    expected = C2FLoss()(contiguous(batch["image"], scene=batch["scene"]), batch["pose"], batch["scene"])
    torch.manual_seed(2)
    _, got = module(batch)
    torch.testing.assert_close(got["total"], expected["total"], rtol=1e-5, atol=1e-6)
    expected["total"].backward()
    got["total"].backward()
    pairs = list(zip(contiguous.named_parameters(), channels_last.parameters(), strict=True))
    # gradients that vanish in exact arithmetic (a BatchNorm's bias before another BatchNorm) are
    # float noise in both layouts: an absolute floor at 1e-5 of the largest gradient anywhere
    floor = 1e-5 * max(want.grad.abs().max().item() for (_, want), _ in pairs if want.grad is not None)
    for (name, want), have in pairs:
        if want.grad is None:
            assert have.grad is None, name
            continue
        atol = floor + 1e-4 * want.grad.abs().max().item()
        torch.testing.assert_close(have.grad, want.grad, rtol=0, atol=atol, msg=name)
    # and the checkpoint stores the weights contiguous, as every reader expects
    from c2f.checkpoint import make_checkpoint

    weights = make_checkpoint(channels_last, ["a", "b"])["model"]
    assert all(tensor.is_contiguous() for tensor in weights.values())
