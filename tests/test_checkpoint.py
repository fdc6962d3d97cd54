"""One checkpoint format: what it holds, files of earlier versions upgrade, bad files are clear errors."""

import pytest
import torch
from conftest import model_with_batch_statistics, old_checkpoint_files

from c2f.checkpoint import FORMAT, make_checkpoint, read_checkpoint, save_atomic
from c2f.errors import C2FError
from c2f.model import model_from_checkpoint


def test_a_checkpoint_holds_the_model_its_settings_and_scene_names(tmp_path):
    model = model_with_batch_statistics("efficientnet-lite0", num_scenes=2, orientation_clusters=1)
    path = save_atomic(
        make_checkpoint(model, ["a", "b"], train_config={"crop": 64}, resume={"step": 3}), tmp_path / "run" / "last.pt"
    )
    assert not list(path.parent.glob(".*.tmp"))  # the temporary file was renamed, not left behind
    checkpoint = read_checkpoint(path)
    assert set(checkpoint) == {"format", "model", "model_config", "scene_names", "clustering", "train_config", "resume"}
    assert checkpoint["format"] == FORMAT and checkpoint["scene_names"] == ["a", "b"]
    assert checkpoint["clustering"] == "ours"  # our training's recipe (c2f.clustering)
    rebuilt = model_from_checkpoint(checkpoint)
    for key, value in model.state_dict().items():
        assert torch.equal(rebuilt.state_dict()[key], value), key
    with pytest.raises(C2FError, match="3 names for a model of 2 scenes"):
        make_checkpoint(model, ["a", "b", "c"])


def test_checkpoints_of_earlier_versions_are_upgraded_when_read(tmp_path):
    model = model_with_batch_statistics("efficientnet-lite0", num_scenes=2, orientation_clusters=1)
    model_only, training = old_checkpoint_files(model, ["a", "b"], {"crop": 64, "epochs": 2})
    torch.save(model_only, tmp_path / "model_only.pt")
    torch.save(training, tmp_path / "training.pt")
    upgraded = read_checkpoint(tmp_path / "model_only.pt")
    assert set(upgraded) == {"format", "model", "model_config", "scene_names"}
    upgraded = read_checkpoint(tmp_path / "training.pt")
    assert upgraded["train_config"] == {"crop": 64, "epochs": 2}
    assert upgraded["resume"]["step"] == 10 and upgraded["resume"]["epoch"] == 2
    assert "config" not in upgraded and "position_centroids" not in upgraded
    rebuilt = model_from_checkpoint(upgraded)
    assert torch.equal(rebuilt.position_centroids, model.position_centroids)


def test_bad_checkpoint_files_are_clear_errors(tmp_path):
    with pytest.raises(C2FError, match="missing.pt: checkpoint not found"):
        read_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a zip")
    with pytest.raises(C2FError, match="garbage.pt: not a readable checkpoint"):
        read_checkpoint(tmp_path / "garbage.pt")
    torch.save({"format": FORMAT + 1, "model": {}}, tmp_path / "future.pt")
    with pytest.raises(C2FError, match="newer than this c2f reads"):
        read_checkpoint(tmp_path / "future.pt")
    torch.save({"state_dict": {"w": torch.zeros(1)}}, tmp_path / "authors.pt")
    with pytest.raises(C2FError, match="use load_official"):
        read_checkpoint(tmp_path / "authors.pt")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(C2FError, match="expected a checkpoint dict"):
        read_checkpoint(tmp_path / "list.pt")
