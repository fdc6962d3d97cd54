"""What the writer puts on disk: files in the 7-Scenes layout, labels, and images whose geometry
holds when read back.

The geometric tests read the written files back (colour, depth, pose, camera.json) and reproject
pixels between frames with their own pinhole math, so they check the renderer and the file
formats together.
"""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from c2f.data.labels import read_labels
from c2f.data.sevenscenes import prepare_7scenes
from c2f.data.synthetic import (
    SYNTH_PRESETS,
    Camera,
    build_scene,
    depth_to_millimetres,
    render_dataset,
    render_view,
    to_uint8,
)
from c2f.errors import C2FError
from c2f.geometry import matrix_to_quaternion, quaternion_to_matrix

SMALL = dict(preset="tiny", num_scenes=2, sequences=2, frames=4, width=64, height=48, photometric=False)


@pytest.fixture(scope="module")
def small_render(tmp_path_factory) -> Path:
    """2 scenes (office_a, courtyard_b) × 2 sequences × 4 frames at 64×48, photometric effects off,
    every step of the walk kept (frame_stride 1) so that neighbouring frames overlap."""
    return render_dataset(tmp_path_factory.mktemp("synth") / "data", seed=3, frame_stride=1, **SMALL)


def _scenes(root: Path) -> list[dict]:
    return json.loads((root / "scenes.json").read_text())["scenes"]


def _frame(root: Path, scene: str, seq: str, frame: int):
    stem = root / scene / seq / f"frame-{frame:06d}"
    colour = cv2.imread(f"{stem}.color.png", cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(f"{stem}.depth.png", cv2.IMREAD_UNCHANGED)
    pose = np.loadtxt(f"{stem}.pose.txt")
    return colour[..., ::-1].astype(np.float64), depth, pose


def _intrinsics(root: Path) -> np.ndarray:
    camera = json.loads((root / "camera.json").read_text())
    return np.array([[camera["fx"], 0, camera["cx"]], [0, camera["fy"], camera["cy"]], [0, 0, 1.0]])


def test_layout_files_camera_and_splits(small_render):
    root = small_render
    scenes = _scenes(root)
    assert [s["name"] for s in scenes] == ["office_a", "courtyard_b"]
    camera = json.loads((root / "camera.json").read_text())
    assert set(camera) == {"width", "height", "fx", "fy", "cx", "cy"}
    assert (camera["width"], camera["height"]) == (64, 48)
    assert camera["fx"] == pytest.approx(585 / 640 * 64) and camera["fy"] == camera["fx"]
    horizontal_fov = math.degrees(2 * math.atan(camera["width"] / 2 / camera["fx"]))
    assert 55 < horizontal_fov < 60
    for scene in scenes:
        train = (root / scene["name"] / "TrainSplit.txt").read_text().split()
        test = (root / scene["name"] / "TestSplit.txt").read_text().split()
        assert train and test and not set(train) & set(test)
        assert sorted(train + test) == ["sequence1", "sequence2"]
        for seq in ("seq-01", "seq-02"):
            names = sorted(p.name for p in (root / scene["name"] / seq).iterdir())
            expected = sorted(
                f"frame-{f:06d}.{kind}" for f in range(4) for kind in ("color.png", "depth.png", "pose.txt")
            )
            assert names == expected
        colour = cv2.imread(str(root / scene["name"] / "seq-01" / "frame-000000.color.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(root / scene["name"] / "seq-01" / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED)
        assert colour.shape == (48, 64, 3) and colour.dtype == np.uint8
        assert depth.shape == (48, 64) and depth.dtype == np.uint16
        assert scene["frames"] == 8 and scene["test_sequences"] == [f"seq-{int(t[8:]):02d}" for t in test]
    manifest = json.loads((root / "synthetic.json").read_text())
    assert manifest["seed"] == 3 and manifest["settings"]["frames"] == 4


def test_labels_agree_with_pose_files_and_the_7scenes_reader(small_render):
    root = small_render
    train, test = read_labels(root / "train.csv"), read_labels(root / "test.csv")
    assert len(train) + len(test) == 2 * 2 * 4
    for labels, split_file in ((train, "TrainSplit.txt"), (test, "TestSplit.txt")):
        for i in range(len(labels)):
            listed = (root / labels.scene[i] / split_file).read_text().split()
            assert f"sequence{int(labels.seq[i][4:])}" in listed  # whole sequences per split
            image = root / labels.img_path[i]
            assert image.is_file() and image.name.endswith(".color.png")
            matrix = np.loadtxt(str(image).replace(".color.png", ".pose.txt"))
            rotation = matrix[:3, :3]
            np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-8)
            assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-8)
            np.testing.assert_allclose(matrix[3], [0, 0, 0, 1])
            np.testing.assert_allclose(labels.position[i], matrix[:3, 3], atol=1e-12)
            q = labels.orientation[i]
            assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12) and q[0] >= 0
            np.testing.assert_allclose(quaternion_to_matrix(q), rotation, atol=1e-8)
            np.testing.assert_allclose(q, matrix_to_quaternion(rotation), atol=1e-8)
    # the shipped labels are exactly what the 7-Scenes reader makes of the folder
    prepared = prepare_7scenes(root)
    for labels, split in ((train, "train"), (test, "test")):
        mine = prepared.select(split=split)
        assert mine.img_path == labels.img_path and mine.seq == labels.seq and mine.scene == labels.scene
        np.testing.assert_array_equal(mine.position, labels.position)
        np.testing.assert_allclose(mine.orientation, labels.orientation, rtol=0, atol=1e-15)  # read_labels renormalises


def test_files_hold_exactly_what_the_renderer_computes(small_render):
    """Colour is RGB on disk (7-Scenes' order), depth is millimetres of z-depth."""
    root = small_render
    camera = Camera.like_7scenes(64, 48)
    for index, name in enumerate(["office_a", "courtyard_b"]):
        scene = build_scene(name.split("_")[0], index, seed=3)
        colour, depth, pose = _frame(root, name, "seq-02", 2)
        view = render_view(scene, camera, pose)
        np.testing.assert_array_equal(colour, to_uint8(view.rgb))
        np.testing.assert_array_equal(depth, depth_to_millimetres(view.depth))
    _, room_depth, _ = _frame(root, "office_a", "seq-01", 0)
    assert np.all(room_depth < 65535)  # a closed room: every ray hits something


def _reproject(root, scene, seq, a, b, pose_b=None):
    """Back-project frame a's valid pixels with their depth and pose, project into frame b.

    Returns (fraction of a's valid pixels that land inside b, mask of those whose depth agrees
    with b's depth map within 1 %, colour differences of the agreeing ones). b's inverse depth
    is interpolated bilinearly (exact on planes), its colour bilinearly.
    """
    K = _intrinsics(root)
    colour_a, depth_a, pose_a = _frame(root, scene, seq, a)
    colour_b, depth_b, pose_b_file = _frame(root, scene, seq, b)
    pose_b = pose_b_file if pose_b is None else pose_b
    height, width = depth_a.shape
    v, u = np.nonzero(depth_a < 65535)
    z = depth_a[v, u] / 1000.0
    points = np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64) * z
    world = pose_a[:3, :3] @ points + pose_a[:3, 3:4]
    in_b = pose_b[:3, :3].T @ (world - pose_b[:3, 3:4])
    pixel = K @ in_b
    ub, vb = pixel[0] / pixel[2], pixel[1] / pixel[2]
    u0, v0 = np.floor(ub).astype(int), np.floor(vb).astype(int)
    inside = (in_b[2] > 0.05) & (u0 >= 0) & (u0 < width - 1) & (v0 >= 0) & (v0 < height - 1)
    u0, v0, zb = u0[inside], v0[inside], in_b[2][inside]
    fu, fv = (ub - np.floor(ub))[inside], (vb - np.floor(vb))[inside]
    weights = [(0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)]
    inverse_depth = np.where(depth_b < 65535, 1000.0 / np.maximum(depth_b, 1), np.nan)
    sampled = sum(w * inverse_depth[v0 + dv, u0 + du] for du, dv, w in weights)
    agrees = np.abs(1.0 / sampled - zb) < 0.01 * zb  # NaN (an invalid neighbour) compares False
    colour = sum(w[:, None] * colour_b[v0 + dv, u0 + du] for du, dv, w in weights)
    difference = np.abs(colour - colour_a[v[inside], u[inside]]).max(axis=1)
    return inside.mean(), agrees, difference


@pytest.mark.parametrize("scene", ["office_a", "courtyard_b"])
def test_back_projection_lands_on_the_same_surface_with_the_same_colour(small_render, scene):
    for seq in ("seq-01", "seq-02"):
        overlap, agrees, difference = _reproject(small_render, scene, seq, 0, 3)
        assert overlap > 0.4  # views three frames apart share most of the picture
        assert agrees.mean() > 0.7, f"{scene} {seq}: only {agrees.mean():.2f} of reprojected pixels agree in depth"
        same_surface = difference[agrees]
        assert np.median(same_surface) <= 4  # view-independent colour (8-bit levels)
        assert np.mean(same_surface <= 16) > 0.85
        consistent = np.mean(agrees & (difference <= 16))
        # the same check with frame b's pose slightly wrong must fail: it has teeth
        _, _, wrong_pose = _frame(small_render, scene, seq, 3)
        tilt = np.array([[1, 0, 0], [0, math.cos(0.08), -math.sin(0.08)], [0, math.sin(0.08), math.cos(0.08)]])
        wrong_pose = wrong_pose.copy()
        wrong_pose[:3, :3] = wrong_pose[:3, :3] @ tilt  # 4.6° about the camera's x axis
        _, wrong_agrees, wrong_difference = _reproject(small_render, scene, seq, 0, 3, pose_b=wrong_pose)
        assert np.mean(wrong_agrees & (wrong_difference <= 16)) < 0.6 * consistent


def test_scene_scales_differ_as_intended(small_render):
    described = {s["name"]: s for s in _scenes(small_render)}
    office, courtyard = described["office_a"], described["courtyard_b"]
    assert office["kind"] == "office" and not office["outdoor"]
    assert courtyard["kind"] == "courtyard" and courtyard["outdoor"]
    assert 2.5 <= max(office["extent_m"][:2]) <= 8
    assert 30 <= max(courtyard["walk_area_m"]) <= 80 and max(courtyard["extent_m"]) > 40
    # every camera lies inside its scene's bounds, at a handheld height
    labels = read_labels(small_render / "train.csv")
    for name, info in described.items():
        lo, hi = np.array(info["bounds_m"])
        rows = labels.select(scenes=[name]).position
        assert np.all(rows >= lo) and np.all(rows <= hi)
        assert np.all((rows[:, 2] > 1.0) & (rows[:, 2] < 2.0))
    # the tiny preset: two rooms of a few metres, a hall of 15-20 m, a courtyard of ~50 m
    sizes = {}
    for index, kind in enumerate(SYNTH_PRESETS["tiny"]["scenes"]):
        scene = build_scene(kind, index, seed=0)
        sizes[kind] = (max(scene.walk.hi - scene.walk.lo), scene.outdoor)
    assert 2.5 < sizes["office"][0] < 8 and 2.5 < sizes["lounge"][0] < 8
    assert 14 < sizes["hall"][0] < 21 and not sizes["hall"][1]
    assert 35 < sizes["courtyard"][0] < 70 and sizes["courtyard"][1]


def _all_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_bytes_in_any_number_of_processes_and_other_seeds_other_images(tmp_path):
    settings = dict(preset="tiny", num_scenes=2, sequences=2, frames=2, width=32, height=24)
    first = _all_files(render_dataset(tmp_path / "a", seed=5, workers=1, **settings))
    again = _all_files(render_dataset(tmp_path / "b", seed=5, workers=3, **settings))
    assert first.keys() == again.keys() and all(first[k] == again[k] for k in first)
    other = _all_files(render_dataset(tmp_path / "c", seed=6, **settings))
    colour = [k for k in first if k.endswith(".color.png")]
    assert all(other.get(k) != first[k] for k in colour)
    # photometric effects change colours only: geometry and poses stay byte-identical
    plain = _all_files(render_dataset(tmp_path / "d", seed=5, photometric=False, **settings))
    assert all(plain[k] == first[k] for k in first if k.endswith((".depth.png", ".pose.txt", ".csv")))
    assert all(plain[k] != first[k] for k in colour)


def test_more_training_walks_leave_the_held_out_walk_and_the_first_walks_as_they_were(tmp_path):
    # tiny draws its held-out walk among the first three: a render with more walks adds training
    # walks only, so its test set is the three-walk render's, byte for byte
    assert SYNTH_PRESETS["tiny"]["held_out_among"] == 3 < SYNTH_PRESETS["tiny"]["sequences"]
    settings = dict(preset="tiny", num_scenes=4, frames=2, width=32, height=24)
    three = render_dataset(tmp_path / "three", seed=0, sequences=3, **settings)
    six = render_dataset(tmp_path / "six", seed=0, sequences=6, **settings)
    old, new = _all_files(three), _all_files(six)
    walks = [k for k in old if "/seq-" in k]
    assert walks and all(new[k] == old[k] for k in walks)
    assert all(new[k] == old[k] for k in old if k.endswith("TestSplit.txt"))
    assert (six / "test.csv").read_bytes() == (three / "test.csv").read_bytes()
    train_old, train_new = read_labels(three / "train.csv"), read_labels(six / "train.csv")
    assert set(train_old.img_path) < set(train_new.img_path)
    assert len(train_new.img_path) == 4 * 5 * 2 and len(train_old.img_path) == 4 * 2 * 2
    for scene in _scenes(six):
        assert len(scene["train_sequences"]) == 5 and scene["test_sequences"][0] in ("seq-01", "seq-02", "seq-03")


def test_a_previous_render_is_replaced_and_a_foreign_folder_refused(tmp_path):
    settings = dict(preset="tiny", sequences=2, frames=2, width=32, height=24, photometric=False)
    out = render_dataset(tmp_path / "data", num_scenes=2, **settings)
    assert (out / "courtyard_b").is_dir()
    render_dataset(out, num_scenes=1, **settings)
    assert not (out / "courtyard_b").exists() and (out / "office_a").is_dir()
    assert set(read_labels(out / "train.csv").scene) == {"office_a"}
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(C2FError, match="not empty"):
        render_dataset(foreign, **settings)
    assert (foreign / "notes.txt").read_text() == "keep me"
    # a damaged manifest: the folder's scenes are unknown, so nothing is removed
    (out / "synthetic.json").write_text('{"settings": {}}')
    with pytest.raises(C2FError, match=r"synthetic\.json: not a readable synthetic render manifest.*remove .* by hand"):
        render_dataset(out, **settings)
    assert (out / "office_a").is_dir()


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(preset="huge"), "unknown synthetic preset"),
        (dict(sequences=1), "at least 2"),
        (dict(frames=1), "at least 2"),
        (dict(num_scenes=0), "at least 1"),
        (dict(width=4), "between 8 and 4096"),
    ],
)
def test_bad_settings_are_user_errors(tmp_path, overrides, message):
    with pytest.raises(C2FError, match=message):
        render_dataset(tmp_path / "out", **overrides)
