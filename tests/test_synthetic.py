"""The synthetic renderer: geometry checked against independent math, files against the 7-Scenes layout.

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

from c2f.data import synthetic
from c2f.data.labels import read_labels
from c2f.data.sevenscenes import prepare_7scenes
from c2f.data.synthetic import (
    SYNTH_PRESETS, Camera, SceneBuilder, build_scene, camera_trajectory, depth_to_millimetres,
    ensure_rendered, look_rotation, render_dataset, render_view,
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


def _rotation_angle_deg(a, b) -> float:
    return math.degrees(math.acos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1)))


# ----------------------------------------------------------------------------- layout and labels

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
            expected = sorted(f"frame-{f:06d}.{kind}" for f in range(4) for kind in ("color.png", "depth.png",
                                                                                     "pose.txt"))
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
        np.testing.assert_array_equal(colour, synthetic.to_uint8(view.rgb))
        np.testing.assert_array_equal(depth, depth_to_millimetres(view.depth))
    _, room_depth, _ = _frame(root, "office_a", "seq-01", 0)
    assert np.all(room_depth < 65535)  # a closed room: every ray hits something


# ----------------------------------------------------------------------------- geometry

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


def _unit_room(extra_box=None):
    """A 6 × 4 × 3 m room, x ∈ [-3, 3], y ∈ [-2, 2], z ∈ [0, 3], optionally one more box."""
    builder = SceneBuilder("unit_room", "test", outdoor=False)
    grey = builder.material("plaster", [[0.6, 0.6, 0.6], [0.6, 0.6, 0.6]], (0.5, 0.5), grime=0.0)
    builder.add_box((0, 0, 1.5), (6.0, 4.0, 3.0), grey, inside=True)
    if extra_box is not None:
        centre, size, yaw = extra_box
        builder.add_box(centre, size, grey, yaw=yaw)
    return builder.build(shadow_resolution=256)


def _camera_pose(position, yaw=0.0, pitch=0.0, roll=0.0):
    pose = np.eye(4)
    pose[:3, :3] = look_rotation(yaw, pitch, roll)
    pose[:3, 3] = position
    return pose


def test_depth_of_a_wall_faced_along_its_normal_is_its_distance_everywhere():
    camera = Camera.like_7scenes(64, 48)
    view = render_view(_unit_room(), camera, _camera_pose((0.5, 0.3, 1.2)))  # facing +x, the wall at x = 3
    millimetres = depth_to_millimetres(view.depth).astype(int)
    # z-depth (not ray length): the same 2.5 m at the centre and in the corners
    assert abs(millimetres[24, 32] - 2500) <= 1
    assert np.all(np.abs(millimetres - 2500) <= 1)
    # facing -y, the wall at y = -2 from y = 0.3: 2.3 m
    view = render_view(_unit_room(), camera, _camera_pose((0.5, 0.3, 1.2), yaw=-math.pi / 2))
    assert np.all(np.abs(depth_to_millimetres(view.depth).astype(int) - 2300) <= 1)


def test_a_box_occludes_the_wall_at_its_own_depth_also_when_turned():
    camera = Camera.like_7scenes(64, 48)
    pose = _camera_pose((0.5, 0.3, 1.2))
    view = render_view(_unit_room(((2.0, 0.3, 1.2), (0.4, 0.6, 0.6), 0.0)), camera, pose)
    millimetres = depth_to_millimetres(view.depth).astype(int)
    assert abs(millimetres[24, 32] - 1300) <= 1  # front face at x = 1.8
    assert abs(millimetres[0, 0] - 2500) <= 1 and abs(millimetres[47, 63] - 2500) <= 1
    # turned by 30°: along the centre line the entry is min(hx / cos, hy / sin) before the centre
    yaw = math.radians(30)
    expected = 1.5 - min(0.2 / math.cos(yaw), 0.3 / math.sin(yaw))
    view = render_view(_unit_room(((2.0, 0.3, 1.2), (0.4, 0.6, 0.6), yaw)), camera, pose)
    ray = np.linalg.inv(camera.matrix) @ [32, 24, 1]
    # the pixel's ray is slightly off the centre line: intersect it with the turned face exactly
    direction = pose[:3, :3] @ ray
    normal = np.array([-math.cos(yaw), -math.sin(yaw), 0.0])  # the face the camera sees
    face_point = np.array([2.0, 0.3, 1.2]) + 0.2 * normal
    t = np.dot(face_point - pose[:3, 3], normal) / np.dot(direction, normal)
    assert abs(view.depth[24, 32] - t) < 1e-4 and abs(t - expected) < 0.02


def test_floor_depth_of_a_tilted_camera_matches_ray_plane_intersection():
    camera = Camera.like_7scenes(64, 48)
    pose = _camera_pose((-1.0, 0.2, 1.4), yaw=0.3, pitch=math.radians(-35), roll=math.radians(4))
    view = render_view(_unit_room(), camera, pose)
    v, u = np.mgrid[0:48, 0:64]
    rays = np.linalg.inv(camera.matrix) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    world = pose[:3, :3] @ rays
    t = -pose[2, 3] / world[2]  # camera-frame z of each ray is 1, so t is the z-depth
    hit = pose[:3, 3:4] + t * world
    on_floor = (world[2] < 0) & (np.abs(hit[0]) < 2.9) & (np.abs(hit[1]) < 1.9)
    assert on_floor.mean() > 0.3
    rendered = view.depth.ravel()[on_floor]
    np.testing.assert_allclose(rendered, t[on_floor], rtol=1e-5)


@pytest.mark.parametrize("textured", [False, True])
def test_a_surface_point_has_the_same_colour_from_very_different_viewpoints(textured):
    """Odd image sizes put the optical axis through the centre pixel; both cameras aim it at
    the wall point (3, 0, 1.5), one head-on from 3 m, one from 2.5 m at 37°."""
    builder = SceneBuilder("unit_room", "test", outdoor=False)
    if textured:
        wall = builder.material("plaster", [[0.8, 0.3, 0.2], [0.2, 0.5, 0.8]], (1.5, 1.0), grime=0.0)
    else:
        wall = builder.material("plaster", [[0.7, 0.5, 0.3], [0.7, 0.5, 0.3]], (1.0, 0.0), grime=0.0)
    builder.add_box((0, 0, 1.5), (6.0, 4.0, 3.0), wall, inside=True)
    builder.add_box((-1.0, 1.2, 0.4), (0.5, 0.5, 0.8), wall)  # a caster, so the light has shadows
    scene = builder.build(light=(-0.5, 0.2, 0.8), shadow_resolution=256)
    camera = Camera.like_7scenes(65, 49)
    head_on = render_view(scene, camera, _camera_pose((0.0, 0.0, 1.5)))
    slanted = render_view(scene, camera, _camera_pose((1.0, -1.5, 1.5), yaw=math.atan2(1.5, 2.0)))
    assert head_on.depth[24, 32] == pytest.approx(3.0) and slanted.depth[24, 32] == pytest.approx(2.5)
    a, b = head_on.rgb[24, 32], slanted.rgb[24, 32]
    if textured:  # texture filtering depends on the footprint, a little
        np.testing.assert_allclose(a, b, atol=0.02)
    else:
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_look_rotation_follows_the_documented_frames():
    rotation = look_rotation(0.0, 0.0, 0.0)  # columns: camera x (right), y (down), z (forward)
    np.testing.assert_allclose(rotation, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)
    turned = look_rotation(math.pi / 2, math.radians(10), math.radians(5))
    assert np.linalg.det(turned) == pytest.approx(1.0)
    np.testing.assert_allclose(turned[:, 2], [0, math.cos(math.radians(10)), math.sin(math.radians(10))], atol=1e-12)


def test_shadow_map_agrees_with_shadow_rays():
    """Ground points shadowed by one cube, against an explicit ray-box test towards the light."""
    builder = SceneBuilder("shadow", "test", outdoor=True)
    grey = builder.material("plaster", [[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]], (1.0, 0.0), grime=0.0)
    builder.add_box((0, 0, -0.5), (40, 40, 1.0), grey, casts_shadow=False)
    builder.add_box((1.0, -0.5, 1.0), (1.5, 1.0, 2.0), grey, yaw=0.4)
    light = np.array([0.6, 0.3, 0.74])
    scene = builder.build(light=light)
    light = scene.light
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-2.5, 3, 4000), rng.uniform(-3, 1.5, 4000), np.zeros(4000)])
    # exact: does the ray p + s·l (s > 0) enter the turned cube?
    c, s = math.cos(-0.4), math.sin(-0.4)
    rel = points - [1.0, -0.5, 1.0]
    local = np.column_stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1], rel[:, 2]])
    direction = np.array([c * light[0] - s * light[1], s * light[0] + c * light[1], light[2]])
    half = np.array([0.75, 0.5, 1.0])
    t1, t2 = (-half - local) / direction, (half - local) / direction
    near, far = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
    shadowed = (near <= far) & (far > 0)
    lit = scene.shadow_map.lit(points, np.full(len(points), light[2]))
    assert shadowed.sum() > 200 and (~shadowed).sum() > 200
    assert np.mean((lit < 0.5) == shadowed) > 0.98


def test_frustum_culling_never_removes_a_visible_box(monkeypatch):
    camera = Camera.like_7scenes(64, 48)
    scene = build_scene("courtyard", 1, seed=3)
    poses = camera_trajectory(scene, 6, np.random.default_rng(1))
    culled = [render_view(scene, camera, pose) for pose in poses]
    monkeypatch.setattr(synthetic, "_visible_boxes", lambda scene, camera, pose: np.ones(len(scene.centre), bool))
    for pose, view in zip(poses, culled):
        full = render_view(scene, camera, pose)
        np.testing.assert_array_equal(view.depth, full.depth)
        np.testing.assert_array_equal(view.rgb, full.rgb)


def test_filtered_pulse_is_the_box_average_of_the_sharp_pulse():
    rng = np.random.default_rng(0)
    x, duty, width = rng.uniform(-50, 50, 20), rng.uniform(0.05, 0.95, 20), rng.uniform(0.01, 3.0, 20)
    samples = x[:, None] + width[:, None] * np.linspace(-0.5, 0.5, 40001)[None]
    numeric = ((samples - np.floor(samples)) < duty[:, None]).mean(axis=1)
    np.testing.assert_allclose(synthetic._pulse(x, duty, width), numeric, atol=2e-3)


# ----------------------------------------------------------------------------- scenes and cameras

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


@pytest.mark.parametrize("kind", SYNTH_PRESETS["tiny"]["scenes"])
def test_trajectories_are_smooth_handheld_walks_in_free_space(kind):
    scene = build_scene(kind, 0, seed=1)
    poses = camera_trajectory(scene, 48, np.random.default_rng(7))
    positions, rotations = poses[:, :3, 3], poses[:, :3, :3]
    size = max(scene.walk.hi - scene.walk.lo)
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert steps.max() < 0.05 * size and steps.max() <= 1.1 * scene.walk.step
    turns = [_rotation_angle_deg(rotations[i], rotations[i + 1]) for i in range(len(poses) - 1)]
    assert max(turns) < 8.0
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rotations, rotations),
                               np.broadcast_to(np.eye(3), rotations.shape), atol=1e-12)
    forward, right = rotations[:, :, 2], rotations[:, :, 0]
    pitch, roll = np.degrees(np.arcsin(forward[:, 2])), np.degrees(np.arcsin(right[:, 2]))
    assert np.all(np.abs(pitch) < 25) and np.all(np.abs(roll) < 6)
    headings = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    assert np.ptp(headings) > math.radians(20)  # the camera looks around
    assert np.all(scene.walk.is_free(positions[:, :2], 0.69 * scene.walk.margin))  # away from walls and furniture
    low, high = scene.walk.heights
    assert np.all((positions[:, 2] >= low) & (positions[:, 2] <= high))


# ----------------------------------------------------------------------------- determinism and cache

def _all_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_bytes_and_other_seeds_other_images(tmp_path):
    settings = dict(preset="tiny", num_scenes=2, sequences=2, frames=2, width=32, height=24)
    first = _all_files(render_dataset(tmp_path / "a", seed=5, **settings))
    again = _all_files(render_dataset(tmp_path / "b", seed=5, **settings))
    assert first.keys() == again.keys() and all(first[k] == again[k] for k in first)
    other = _all_files(render_dataset(tmp_path / "c", seed=6, **settings))
    colour = [k for k in first if k.endswith(".color.png")]
    assert all(other.get(k) != first[k] for k in colour)
    # photometric effects change colours only: geometry and poses stay byte-identical
    plain = _all_files(render_dataset(tmp_path / "d", seed=5, photometric=False, **settings))
    assert all(plain[k] == first[k] for k in first if k.endswith((".depth.png", ".pose.txt", ".csv")))
    assert all(plain[k] != first[k] for k in colour)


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


@pytest.mark.parametrize("overrides, message", [
    (dict(preset="huge"), "unknown synthetic preset"),
    (dict(sequences=1), "at least 2"),
    (dict(frames=1), "at least 2"),
    (dict(num_scenes=0), "at least 1"),
    (dict(width=4), "between 8 and 4096"),
])
def test_bad_settings_are_user_errors(tmp_path, overrides, message):
    with pytest.raises(C2FError, match=message):
        render_dataset(tmp_path / "out", **overrides)


@pytest.fixture
def unit_preset(monkeypatch):
    monkeypatch.setitem(SYNTH_PRESETS, "unit", {"scenes": ["office"], "sequences": 2, "test_sequences": 1,
                                                "frames": 2, "width": 32, "height": 24, "photometric": False})
    calls = []
    real = synthetic.render_dataset

    def counting(*args, **kwargs):
        calls.append(kwargs.get("seed"))
        return real(*args, **kwargs)

    monkeypatch.setattr(synthetic, "render_dataset", counting)
    return calls


def test_ensure_rendered_renders_once_per_preset_and_seed(tmp_path, unit_preset):
    calls = unit_preset
    first = ensure_rendered("unit", seed=0, cache_root=tmp_path)
    marker = first / "synthetic.json"
    stamp = marker.stat().st_mtime_ns
    assert ensure_rendered("unit", seed=0, cache_root=tmp_path) == first
    assert calls == [0] and marker.stat().st_mtime_ns == stamp
    other = ensure_rendered("unit", seed=1, cache_root=tmp_path)
    assert other != first and calls == [0, 1]
    assert len(read_labels(first / "train.csv")) == 2 and len(read_labels(first / "test.csv")) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.name, other.name])  # no temporary leftovers
    # a cache from other settings (here: another renderer version) is rendered again
    manifest = json.loads(marker.read_text())
    manifest["renderer_version"] = -1
    marker.write_text(json.dumps(manifest))
    assert ensure_rendered("unit", seed=0, cache_root=tmp_path) == first and calls == [0, 1, 0]


def test_an_interrupted_render_leaves_no_cache(tmp_path, unit_preset, monkeypatch):
    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(synthetic, "write_frame", lambda *a, **k: crash())
    with pytest.raises(KeyboardInterrupt):
        ensure_rendered("unit", seed=0, cache_root=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_default_cache_root_honours_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("C2F_DATA_CACHE", str(tmp_path / "cache"))
    assert synthetic.default_cache_root() == tmp_path / "cache"
    monkeypatch.delenv("C2F_DATA_CACHE")
    import c2f
    assert synthetic.default_cache_root() == Path(c2f.__file__).resolve().parents[1] / "data" / "cache"


def test_held_out_sequences_revisit_the_places_the_training_sequences_saw():
    """As in 7-Scenes, test sequences cover the same space as the training ones (an absolute pose
    regressor cannot extrapolate to unseen parts of a scene). Uses the cached ``tiny`` render."""
    from c2f.data.labels import read_labels
    from c2f.data.synthetic import ensure_rendered

    root = ensure_rendered("tiny", seed=0)
    train, test = read_labels(root / "train.csv"), read_labels(root / "test.csv")
    for scene in train.scene_names:
        seen = train.position[np.array([s == scene for s in train.scene])]
        query = test.position[np.array([s == scene for s in test.scene])]
        nearest = np.linalg.norm(query[:, None, :2] - seen[None, :, :2], axis=2).min(axis=1)
        extent = np.ptp(seen[:, :2], axis=0).max()
        assert np.median(nearest) < 0.05 * extent, (scene, np.median(nearest), extent)
        assert {q for s, q in zip(train.scene, train.seq) if s == scene}.isdisjoint(
            {q for s, q in zip(test.scene, test.seq) if s == scene})  # whole sequences held out
