"""Settings: presets store only what differs from the paper's defaults, overrides are checked."""

import json
from dataclasses import fields

import pytest

from c2f.config import PRESET_DIR, ModelConfig, TrainConfig, apply_overrides, available_presets, load_preset
from c2f.errors import C2FError


@pytest.mark.parametrize("name", available_presets())
def test_a_preset_stores_only_what_differs_from_the_defaults(name):
    stored = json.loads((PRESET_DIR / f"{name}.json").read_text())
    defaults = TrainConfig().to_dict()
    for key, value in stored.items():
        if key == "model":
            for model_key, model_value in value.items():
                assert model_value != defaults["model"][model_key], f"{name}: model.{model_key} is the default"
        else:
            assert value != defaults[key], f"{name}: {key} is the default"
    config = load_preset(name)
    assert isinstance(config.model, ModelConfig) and config.description


def test_the_defaults_are_the_papers_recipe():
    config = TrainConfig()
    assert (config.batch_size, config.lr, config.adam_eps, config.weight_decay) == (8, 1e-4, 1e-10, 1e-4)
    assert config.adam_betas == [0.9, 0.999] and (config.resize, config.crop) == (256, 224)
    model = config.model
    assert (model.backbone, model.d_model, model.heads, model.feedforward, model.head_hidden) == (
        "efficientnet-b0",
        256,
        4,
        256,
        1024,
    )
    assert {getattr(model, f.name) for f in fields(model) if f.name.endswith("_layers")} == {6}


def test_overrides_reach_typed_settings_and_unknown_names_are_errors():
    config = apply_overrides(
        load_preset("tiny"), ["epochs=3", "model.d_model=48", "heads=2", "lr=1", 'scenes=["a","b"]']
    )
    assert (config.epochs, config.model.d_model, config.model.heads, config.lr) == (3, 48, 2, 1.0)
    assert isinstance(config.lr, float) and config.scenes == ["a", "b"]
    assert TrainConfig.from_dict(config.to_dict()) == config
    with pytest.raises(C2FError, match="unknown model setting 'width'"):
        apply_overrides(config, ["model.width=3"])
    with pytest.raises(C2FError, match="'heads'"):
        apply_overrides(config, ["heads=5"])  # 48 is not divisible by 5
    with pytest.raises(C2FError, match="unknown setting"):
        TrainConfig.from_dict({"epoch": 3})


@pytest.mark.parametrize(
    "assignment, field",
    [
        ("batch_size=0", "batch_size"),
        ("epochs=-1", "epochs"),
        ("lr=-1e-4", "lr"),
        ("crop=300", "crop"),
        ("lr_step=0", "lr_step"),
        ("batch_size=2.5", "batch_size"),
        ("scenes=office_a", "scenes"),
        ("freeze=backbone.*", "freeze"),
        ("adam_betas=[0.9]", "adam_betas"),
        ("init_from=5", "init_from"),
        ("num_workers=-2", "num_workers"),
        ("precision=fp16", "precision"),
        ("validate_split=train", "validate_split"),
        ("dist_timeout_s=0", "dist_timeout_s"),
    ],
)
def test_settings_that_cannot_drive_a_run_are_clear_errors(assignment, field):
    with pytest.raises(C2FError, match=f"field '{field}'"):
        apply_overrides(load_preset("7scenes"), [assignment])


def test_the_settings_key_ignores_prose_and_runtime_settings_and_follows_every_other_setting():
    config = load_preset("bench")
    key = config.settings_key()
    unchanged = ["description=mended wording", "reproduces=a row", "num_workers=3", "progress=false", "log_every=7"]
    unchanged += ["checkpoint_every=5", "dist_timeout_s=60"]
    assert apply_overrides(config, unchanged).settings_key() == key
    for change in ("lr=0.001", "seed=1", "model.position_clusters=2", "epochs=11", "precision=bf16", "batch_size=8"):
        assert apply_overrides(config, [change]).settings_key() != key, change
