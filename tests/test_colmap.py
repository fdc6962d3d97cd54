"""COLMAP models → labels (c2f.data.colmap) and Structure-from-Motion (c2f.data.reconstruct).

The fast tests build COLMAP models from known camera-to-world poses moved by a random similarity,
through pycolmap's own types (its quaternions in x, y, z, w order), so that reading them back
checks our conventions independently of the code under test. The slow test reconstructs
rendered frames with COLMAP and compares the camera centres with the renderer's.
"""

import json
import shutil

import cv2
import numpy as np
import pytest
from conftest import need_extra, random_quaternions

from c2f.data.colmap import (
    FLAT_SEQUENCE,
    MODEL_UNITS_NOTE,
    colmap_scene_specs,
    prepare_colmap,
    prepare_colmap_scenes,
    similarity_align,
)
from c2f.data.labels import check_images_exist, read_labels, write_labels
from c2f.data.reconstruct import extract_frames, parse_camera, reconstruct
from c2f.errors import C2FError
from c2f.geometry import matrix_to_quaternion, orientation_error_deg, quaternion_to_matrix

pycolmap = need_extra("pycolmap", "sfm")

WIDTH, HEIGHT, FOCAL = 64, 48, 58.5
NAMES = [f"seq-0{seq}/frame-{frame:06d}.png" for seq in (1, 2) for frame in range(6)]


def random_rotation(rng) -> np.ndarray:
    return quaternion_to_matrix(random_quaternions(1, rng)[0])


def write_images(images_dir, names) -> None:
    """Small real PNGs: the reader checks files on disk, never their pixels."""
    for name in names:
        (images_dir / name).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(images_dir / name), np.full((HEIGHT, WIDTH, 3), 128, np.uint8))


def colmap_model(names, centres, quaternions, model_from_world) -> pycolmap.Reconstruction:
    """A model holding camera-to-world poses ``(centres, quaternions (w, x, y, z))`` of the
    world, seen in the model frame ``x_model = s·R·x_world + t`` as COLMAP stores them:
    world-to-camera, the rotation as an (x, y, z, w) quaternion."""
    scale, rotation, translation = model_from_world
    reconstruction = pycolmap.Reconstruction()
    camera = pycolmap.Camera.create_from_model_name(1, "PINHOLE", FOCAL, WIDTH, HEIGHT)
    reconstruction.add_camera_with_trivial_rig(camera)
    for image_id, (name, centre, q) in enumerate(zip(names, centres, quaternions, strict=True), start=1):
        cam_from_model = quaternion_to_matrix(q).T @ rotation.T  # (R · R_wc)ᵀ
        w, x, y, z = matrix_to_quaternion(cam_from_model)
        centre_in_model = scale * rotation @ centre + translation
        cam_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d([x, y, z, w]), -cam_from_model @ centre_in_model)
        image = pycolmap.Image(name=name, camera_id=1, image_id=image_id)
        reconstruction.add_image_with_trivial_frame(image, cam_from_world)
    return reconstruction


@pytest.fixture
def scene(tmp_path):
    """Ground truth of 12 images of ``data/office`` and their model, written in both formats."""
    rng = np.random.default_rng(7)
    centres = rng.uniform(-3.0, 3.0, (len(NAMES), 3))
    quaternions = random_quaternions(len(NAMES), rng)
    model_from_world = (0.37, random_rotation(rng), rng.normal(0.0, 5.0, 3))
    images_dir = tmp_path / "data" / "office"
    write_images(images_dir, NAMES)
    reconstruction = colmap_model(NAMES, centres, quaternions, model_from_world)
    for kind in ("bin", "txt"):
        (tmp_path / kind).mkdir()
    reconstruction.write(tmp_path / "bin")
    reconstruction.write_text(tmp_path / "txt")
    return {
        "root": tmp_path / "data",
        "images": images_dir,
        "bin": tmp_path / "bin",
        "txt": tmp_path / "txt",
        "centres": centres,
        "quaternions": quaternions,
        "scale": model_from_world[0],
    }


# ---------------------------------------------------------------------- conventions


@pytest.mark.parametrize("kind", ["bin", "txt"])
def test_colmap_poses_become_our_camera_to_world_labels_up_to_a_similarity(scene, kind):
    labels = prepare_colmap(scene[kind], scene["images"], "office").labels
    assert labels.img_path == [f"office/{name}" for name in NAMES]
    assert labels.seq == [name.split("/")[0] for name in NAMES]
    assert set(labels.scene) == {"office"}
    assert np.all(labels.orientation[:, 0] >= 0)
    similarity = similarity_align(labels.position, scene["centres"])
    extent = np.ptp(scene["centres"], axis=0).max()
    assert np.abs(similarity.apply(labels.position) - scene["centres"]).max() < 1e-6 * extent
    assert similarity.scale == pytest.approx(1 / scene["scale"], rel=1e-9)
    aligned = similarity.rotate_orientations(labels.orientation)
    assert orientation_error_deg(aligned, scene["quaternions"]).max() < 1e-6


def test_similarity_align_recovers_a_known_similarity_and_never_a_mirror():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(20, 3))
    rotation, translation = random_rotation(rng), rng.normal(size=3)
    similarity = similarity_align(source, 2.5 * source @ rotation.T + translation)
    assert similarity.scale == pytest.approx(2.5, rel=1e-12)
    assert np.allclose(similarity.rotation, rotation, atol=1e-12)
    assert np.allclose(similarity.translation, translation, atol=1e-12)
    mirrored = similarity_align(source, source * [1.0, 1.0, -1.0])
    assert np.linalg.det(mirrored.rotation) == pytest.approx(1.0)
    for degenerate in (source[:2], np.outer(np.arange(5.0), [1.0, 2.0, 3.0])):
        with pytest.raises(ValueError):
            similarity_align(degenerate, degenerate)


def test_camera_axes_fix_the_rotation_about_a_nearly_straight_walk():
    rng = np.random.default_rng(3)
    along = np.linspace(0.0, 10.0, 30)
    source = np.stack([along, 1e-3 * rng.normal(size=30), 1e-3 * rng.normal(size=30)], axis=1)
    rotation, orientations = random_rotation(rng), random_quaternions(30, rng)
    target = 0.5 * source @ rotation.T + 0.01 * rng.normal(size=(30, 3))  # noise far above the walk's width
    moved = matrix_to_quaternion(rotation @ quaternion_to_matrix(orientations))
    similarity = similarity_align(source, target, orientations, moved)
    assert orientation_error_deg(similarity.rotate_orientations(orientations), moved).max() < 0.5
    assert similarity.scale == pytest.approx(0.5, rel=1e-2)


def test_a_reference_table_moves_the_model_onto_its_frame_and_units(scene, tmp_path):
    labels = prepare_colmap(scene["bin"], scene["images"], "office").labels
    labels.position, labels.orientation = scene["centres"], scene["quaternions"]
    write_labels(labels, tmp_path / "reference.csv")
    result = prepare_colmap(scene["bin"], scene["images"], "office", reference=tmp_path / "reference.csv")
    assert np.abs(result.labels.position - scene["centres"]).max() < 1e-9
    assert orientation_error_deg(result.labels.orientation, scene["quaternions"]).max() < 1e-6
    assert result.alignment_rms < 1e-9 and not any(MODEL_UNITS_NOTE in note for note in result.notes)


# ---------------------------------------------------------------------- scale


def test_without_a_scale_the_result_says_positions_are_in_model_units(scene):
    assert MODEL_UNITS_NOTE in prepare_colmap(scene["bin"], scene["images"], "office").summary()


def test_scale_from_a_known_distance_makes_that_distance_those_metres(scene):
    first, second = NAMES[1], NAMES[8]
    result = prepare_colmap(scene["bin"], scene["images"], "office", scale_from=(first, second, 2.75))
    rows = [result.labels.img_path.index(f"office/{name}") for name in (first, second)]
    assert np.linalg.norm(np.subtract(*result.labels.position[rows])) == pytest.approx(2.75, rel=1e-12)
    true_distance = np.linalg.norm(scene["centres"][1] - scene["centres"][8])
    assert result.scale == pytest.approx(2.75 / (true_distance * scene["scale"]), rel=1e-9)
    by_img_path = prepare_colmap(scene["bin"], scene["images"], "office", scale_from=(f"office/{first}", second, 2.75))
    assert by_img_path.scale == result.scale


def test_a_given_scale_multiplies_the_model_positions(scene):
    plain = prepare_colmap(scene["bin"], scene["images"], "office").labels
    scaled = prepare_colmap(scene["bin"], scene["images"], "office", scale=1 / scene["scale"]).labels
    assert np.allclose(scaled.position, plain.position / scene["scale"], rtol=1e-12)
    assert np.array_equal(scaled.orientation, plain.orientation)


# ---------------------------------------------------------------------- splits


def test_test_every_n_holds_out_every_nth_image_in_name_order(scene):
    labels = prepare_colmap(scene["txt"], scene["images"], "office", test_every=5).labels
    assert [row for row, split in enumerate(labels.split) if split == "test"] == [0, 5, 10]
    assert labels.img_path == sorted(labels.img_path)


def test_a_split_file_holds_out_the_sequences_and_images_it_names(scene, tmp_path):
    split_file = tmp_path / "split.txt"
    split_file.write_text("# held-out walk\nseq-02\n\noffice/seq-01/frame-000003.png  # one image\n")
    labels = prepare_colmap(scene["bin"], scene["images"], "office", split_file=split_file).labels
    test = {path for path, split in zip(labels.img_path, labels.split, strict=True) if split == "test"}
    assert test == {f"office/{name}" for name in NAMES if name.startswith("seq-02")} | {
        "office/seq-01/frame-000003.png"
    }


def test_a_split_file_entry_that_matches_nothing_is_an_error_naming_its_line(scene, tmp_path):
    split_file = tmp_path / "split.txt"
    split_file.write_text("seq-02\nseq-2\n")
    with pytest.raises(C2FError, match=r"split\.txt, line 2: 'seq-2' matches no image"):
        prepare_colmap(scene["bin"], scene["images"], "office", split_file=split_file)


def test_without_a_split_every_row_trains_and_the_result_says_so(scene):
    result = prepare_colmap(scene["bin"], scene["images"], "office")
    assert set(result.labels.split) == {"train"} and "no test rows" in result.summary()


@pytest.mark.parametrize(
    "options, message",
    [
        ({"test_every": 3, "split_file": "split.txt"}, "not both"),
        ({"test_every": 1}, "at least 2"),
        ({"scale": 2.0, "scale_from": ("a", "b", 1.0)}, "at most one"),
        ({"scale": -1.0}, "positive"),
        ({"scale_from": (NAMES[0], "nowhere.png", 1.0)}, "'nowhere.png' .* not a registered image"),
        ({"scale_from": (NAMES[0], NAMES[0], 1.0)}, "same camera centre"),
    ],
)
def test_conflicting_or_bad_options_are_errors(scene, options, message):
    with pytest.raises(C2FError, match=message):
        prepare_colmap(scene["bin"], scene["images"], "office", **options)


# ---------------------------------------------------------------------- images on disk


def test_images_the_model_did_not_register_are_listed_not_dropped(scene):
    extra = ["seq-03/frame-000000.png", "loose.jpg"]
    write_images(scene["images"], extra)
    (scene["images"] / "notes.txt").write_text("not an image")
    result = prepare_colmap(scene["bin"], scene["images"], "office")
    assert len(result.labels) == len(NAMES)
    assert result.unregistered == sorted(extra) and result.images_on_disk == len(NAMES) + 2
    assert "2 image(s) under" in result.summary() and "loose.jpg" in result.summary()


def test_a_pattern_limits_which_files_count_as_images(scene):
    write_images(scene["images"], ["seq-01/frame-000000.depth.png"])
    result = prepare_colmap(scene["bin"], scene["images"], "office", pattern="*/frame-??????.png")
    assert result.unregistered == []


def test_flat_image_folders_get_one_sequence(tmp_path):
    rng = np.random.default_rng(1)
    names = [f"img{i}.jpg" for i in range(4)]
    write_images(tmp_path / "shop", names)
    reconstruction = colmap_model(names, rng.normal(size=(4, 3)), random_quaternions(4, rng), (1.0, np.eye(3), 0))
    reconstruction.write(tmp_path)
    labels = prepare_colmap(tmp_path, tmp_path / "shop", "shop").labels
    assert labels.seq == [FLAT_SEQUENCE] * 4 and labels.img_path[0] == "shop/img0.jpg"


# ---------------------------------------------------------------------- bad input


def remove(path) -> None:
    path.unlink()


@pytest.mark.parametrize(
    "breakage, message",
    [
        (lambda s: shutil.rmtree(s["bin"]), r"bin: COLMAP model folder not found"),
        (lambda s: remove(s["bin"] / "images.bin"), r"bin: incomplete COLMAP model: images\.bin not found"),
        (lambda s: shutil.rmtree(s["images"]), r"office: images folder not found"),
        (lambda s: remove(s["images"] / NAMES[4]), r"registered image\(s\) .*office/seq-01/frame-000004\.png"),
        (lambda s: (s["bin"] / "images.bin").write_bytes(b"\x05"), r"bin: cannot read the COLMAP model"),
    ],
    ids=["model dir missing", "images.bin missing", "images dir missing", "image missing", "corrupt images.bin"],
)
def test_bad_binary_input_is_a_one_line_error_naming_the_path(scene, breakage, message):
    breakage(scene)
    with pytest.raises(C2FError, match=message) as error:
        prepare_colmap(scene["bin"], scene["images"], "office")
    assert "\n" not in str(error.value)


def test_a_text_model_without_images_txt_is_an_error_naming_it(scene):
    (scene["txt"] / "images.txt").unlink()
    with pytest.raises(C2FError, match=r"txt: incomplete COLMAP model: images\.txt not found"):
        prepare_colmap(scene["txt"], scene["images"], "office")


def test_a_folder_of_numbered_models_says_which_to_pass(scene, tmp_path):
    shutil.copytree(scene["bin"], tmp_path / "sparse" / "0")
    with pytest.raises(C2FError, match=r"sub-folder\(s\) 0 hold models: pass one of them"):
        prepare_colmap(tmp_path / "sparse", scene["images"], "office")


# ---------------------------------------------------------------------- several scenes, command line


def test_several_scenes_share_one_data_root_that_train_can_read(scene, tmp_path):
    shutil.copytree(scene["images"], scene["root"] / "hall")
    labels, results = prepare_colmap_scenes(
        [
            ("office", scene["bin"], scene["images"]),
            {"scene": "hall", "model_dir": scene["txt"], "images_dir": scene["root"] / "hall", "scale": 2.0},
        ],
        test_every=4,
    )
    assert labels.scene_names == ["hall", "office"] and len(labels) == 2 * len(NAMES)
    assert [r.scale for r in results] == [None, 2.0]
    write_labels(labels, tmp_path / "labels.csv")
    check_images_exist(read_labels(tmp_path / "labels.csv"), scene["root"])  # what train --data ROOT reads
    with pytest.raises(C2FError, match="different parents"):
        prepare_colmap_scenes([("office", scene["bin"], scene["images"]), ("other", scene["bin"], tmp_path / "bin")])
    with pytest.raises(C2FError, match="'office' and 'again' both hold office/seq-01/frame-000000.png"):
        prepare_colmap_scenes([("office", scene["bin"], scene["images"]), ("again", scene["txt"], scene["images"])])


def test_command_line_scene_options_become_per_scene_specs(tmp_path):
    single = colmap_scene_specs("sparse/0", tmp_path / "office", [], ["0.5"], [])
    assert single == [{"scene": "office", "model_dir": "sparse/0", "images_dir": tmp_path / "office", "scale": 0.5}]
    several = colmap_scene_specs(
        None, None, ["a=m/a:img/a", "b=m/b:img/b"], ["a=2"], ["b=seq-01/x.png,seq-01/y.png,1.5"]
    )
    assert [spec["scene"] for spec in several] == ["a", "b"]
    assert several[0]["scale"] == 2.0 and several[1]["scale_from"] == ("seq-01/x.png", "seq-01/y.png", 1.5)
    for arguments, message in [
        ((None, None, ["a=m/a:img/a", "b=m/b:img/b"], ["2"], []), "write it as SCENE="),
        (("sparse/0", None, ["office"], [], []), "--images"),
        ((None, None, ["a=m/a"], [], []), "NAME=MODEL_DIR:IMAGES_DIR"),
        ((None, None, ["a=m:i"], [], ["a=x.png,1.5"]), "IMAGE_A,IMAGE_B,METRES"),
    ]:
        with pytest.raises(C2FError, match=message):
            colmap_scene_specs(*arguments)


# ---------------------------------------------------------------------- reconstruct


def test_parse_camera_reads_numbers_or_a_camera_json(tmp_path):
    (tmp_path / "camera.json").write_text(json.dumps({"fx": 117.0, "fy": 118.0, "cx": 63.5, "cy": 47.5}))
    assert parse_camera(str(tmp_path / "camera.json")) == (117.0, 118.0, 63.5, 47.5)
    assert parse_camera("1,2,3,4.5") == (1.0, 2.0, 3.0, 4.5)
    with pytest.raises(C2FError, match="FX,FY,CX,CY"):
        parse_camera("1,2,3")


def test_reconstruct_refuses_a_missing_or_empty_images_folder_and_bad_options(tmp_path):
    with pytest.raises(C2FError, match="nowhere: images folder not found"):
        reconstruct(tmp_path / "nowhere", tmp_path / "out", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(C2FError, match=r"empty: no images \(\.png"):
        reconstruct(tmp_path / "empty", tmp_path / "out", progress=False)
    write_images(tmp_path / "some", ["a.png"])
    with pytest.raises(C2FError, match="unknown matcher 'vocabtree'"):
        reconstruct(tmp_path / "some", tmp_path / "out", matcher="vocabtree", progress=False)
    with pytest.raises(C2FError, match="two positive counts"):
        reconstruct(tmp_path / "some", tmp_path / "out", min_inliers=(30, 0), progress=False)


# Reconstructing rendered frames end to end: tests/test_sfm_check.py (every tiny scene).


# ---------------------------------------------------------------------- frames of a video


def write_video(path, frames):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, frames[0].shape[1::-1])
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame)
    writer.release()


def test_extract_frames_keeps_every_nth_frame_in_order_and_shrinks_them(tmp_path):
    # each frame a flat grey of its own index: what comes out says which frame it was
    frames = [np.full((60, 80, 3), 10 * i, np.uint8) for i in range(23)]
    write_video(tmp_path / "walk.avi", frames)
    written = extract_frames(tmp_path / "walk.avi", tmp_path / "walk-1", every=5, max_side=40)
    assert [path.name for path in written] == [f"frame-{i:06d}.png" for i in range(5)]
    for path, source in zip(written, (0, 5, 10, 15, 20), strict=True):
        image = cv2.imread(str(path))
        assert image.shape == (30, 40, 3)
        assert abs(float(image.mean()) - 10 * source) < 3  # MJPG is lossy, a little
    with pytest.raises(C2FError, match="walk-1: already holds frames"):
        extract_frames(tmp_path / "walk.avi", tmp_path / "walk-1")


def test_extract_frames_names_a_missing_or_unreadable_video(tmp_path):
    with pytest.raises(C2FError, match="gone.mp4: video not found"):
        extract_frames(tmp_path / "gone.mp4", tmp_path / "out")
    (tmp_path / "notes.mp4").write_text("not a video")
    with pytest.raises(C2FError, match="notes.mp4: (OpenCV cannot read this video|no frame could be decoded)"):
        extract_frames(tmp_path / "notes.mp4", tmp_path / "out")
    with pytest.raises(C2FError, match="every must be at least 1"):
        extract_frames(tmp_path / "notes.mp4", tmp_path / "out", every=0)
    assert not any((tmp_path / "out").glob("*.png"))
