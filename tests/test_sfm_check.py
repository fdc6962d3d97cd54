"""The SfM check of the renderer (c2f.study.sfm_check): COLMAP, from pixels alone, must agree with the
poses the renderer says it rendered, on every tiny scene.

The thresholds are the issue's: at least 80 % of each scene's frames registered, a median
camera-centre error below 2 % of the scene's extent after a similarity alignment. A test of the
test gives the check a scene whose pose files were moved to the wrong frames: the same images,
so COLMAP builds the same model, but the truth no longer matches it, and the check must fail.
"""

import json
import shutil
from pathlib import Path

import pytest
from conftest import need_extra

from c2f.data.synthetic import MANIFEST_FILE, RENDERER_VERSION, SYNTH_PRESETS, ensure_rendered, resolve_settings
from c2f.errors import C2FError
from c2f.study.sfm_check import (
    FRAME_PATTERN,
    MAX_MEDIAN_ERROR,
    MIN_REGISTERED,
    check_scene,
    checked_frames,
    format_sfm_check,
    sfm_check,
)

need_extra("pycolmap", "sfm")

RESULTS = Path(__file__).resolve().parents[1] / "data" / "results"
COMMITTED = ("sfm_tiny_renderer3.json", "sfm_tiny.json", "sfm_bench.json")


@pytest.fixture(scope="module")
def tiny_check():
    return sfm_check("tiny", seed=0, log=None)


@pytest.mark.slow
def test_every_tiny_scene_registers_and_lands_on_its_rendered_poses(tiny_check):
    scenes = json.loads((ensure_rendered("tiny", 0) / "scenes.json").read_text())["scenes"]
    assert [row["scene"] for row in tiny_check["scenes"]] == [scene["name"] for scene in scenes]
    checked = SYNTH_PRESETS["tiny"]["held_out_among"]  # the first three of its walks, the held-out one among them
    for row, scene in zip(tiny_check["scenes"], scenes, strict=True):
        assert row["images"] == checked * scene["frames_per_sequence"] == row["registered"] + row["unregistered"]
        # one COLMAP thread: the same numbers every run (with more, courtyard_b varied 0.5-2.8 %)
        assert row["registered"] >= MIN_REGISTERED * row["images"], row
        assert row["median_centre_error_m"] < MAX_MEDIAN_ERROR * max(scene["extent_m"]), row
        assert row["median_orientation_error_deg"] < 3.0, row
        assert row["passes"]
    assert tiny_check["passes"]


@pytest.mark.slow
def test_the_reconstruction_used_the_rendered_camera_held_fixed(tiny_check):
    camera = json.loads((ensure_rendered("tiny", 0) / "camera.json").read_text())
    expected = [camera["fx"], camera["fy"], camera["cx"] + 0.5, camera["cy"] + 0.5]  # COLMAP's pixel centres
    for row in tiny_check["scenes"]:
        assert row["camera"] == {"model": "PINHOLE", "params": expected}
        assert row["points3D"] > 10 * row["registered"] and row["mean_reprojection_error_px"] < 1.0


@pytest.mark.slow
def test_the_table_shows_every_scene_with_its_verdict(tiny_check):
    table = format_sfm_check(tiny_check).splitlines()
    assert table[0].startswith(
        f"SfM check of the tiny render (seed 0, renderer {RENDERER_VERSION}): at least 80% registered"
    )
    for row, line in zip(tiny_check["scenes"], table[4:], strict=True):
        assert line.startswith(f"| {row['scene']} | {row['registered']} / {row['images']} (")
        assert line.endswith("| yes |")


@pytest.mark.slow
def test_the_check_fails_a_scene_whose_poses_do_not_belong_to_its_images(tmp_path):
    source = ensure_rendered("tiny", 0)
    data = tmp_path / "data"
    data.mkdir()
    for name in ("camera.json", "scenes.json", MANIFEST_FILE):
        shutil.copy(source / name, data / name)
    scene = json.loads((source / "scenes.json").read_text())["scenes"][0]["name"]
    shutil.copytree(source / scene, data / scene)
    for sequence in sorted((data / scene).glob("seq-*")):
        poses = sorted(sequence.glob("*.pose.txt"))
        texts = [path.read_text() for path in poses]
        half = len(texts) // 2
        for path, text in zip(poses, texts[half:] + texts[:half], strict=True):  # each frame gets another's pose
            path.write_text(text)
    row = check_scene(data, scene, tmp_path / "work")
    assert row["registered"] >= MIN_REGISTERED * row["images"]  # the images are as good as before
    assert row["median_centre_error_m"] > 5 * MAX_MEDIAN_ERROR * row["extent_m"]
    assert not row["passes"]
    with pytest.raises(C2FError, match="no scene 'lobby'"):
        check_scene(data, "lobby", tmp_path / "work")


def test_the_check_reconstructs_the_first_walks_the_held_out_walk_is_drawn_from(tmp_path):
    for number in range(1, 13):
        (tmp_path / f"seq-{number:02d}").mkdir()
        (tmp_path / f"seq-{number:02d}" / "frame-000000.color.png").touch()
    tiny, bench = resolve_settings("tiny"), resolve_settings("bench")
    assert sorted(p.parent.name for p in tmp_path.glob(checked_frames(tiny))) == ["seq-01", "seq-02", "seq-03"]
    assert checked_frames(bench) == FRAME_PATTERN and "held_out_among" not in bench  # every walk
    assert checked_frames(resolve_settings("tiny", sequences=2)) == FRAME_PATTERN
    with pytest.raises(C2FError, match="at most the first 9 walks"):
        checked_frames({**tiny, "held_out_among": 10})


def test_the_data_readmes_tables_are_the_committed_checks():
    readme = (RESULTS.parent / "README.md").read_text(encoding="utf-8")
    checks = [json.loads((RESULTS / name).read_text()) for name in COMMITTED]
    assert [(c["preset"], c["renderer_version"]) for c in checks] == [("tiny", 3), ("tiny", 4), ("bench", 4)]
    for check in checks:
        assert format_sfm_check(check) in readme
        assert check["passes"] == all(row["passes"] for row in check["scenes"])
    assert checks[1]["renderer_version"] == RENDERER_VERSION, "re-run the check for the current renderer"
    assert checks[1]["passes"] and checks[2]["passes"] and not checks[0]["passes"]
