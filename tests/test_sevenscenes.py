"""Raw 7-Scenes layout → labels: poses, splits, the authors' row format, and every error."""

import csv

import cv2
import numpy as np
import pytest
from conftest import random_quaternions

from c2f import geometry as g
from c2f.data.labels import read_labels, write_labels
from c2f.data.sevenscenes import prepare_7scenes
from c2f.errors import C2FError
from c2f.geometry import nearest_rotation

TINY_IMAGE = np.zeros((4, 6, 3), np.uint8)


def format_value(value: float) -> str:
    """7-Scenes' own number format: 7 decimals and a 3-digit exponent (``9.9935108e-001``)."""
    mantissa, exponent = f"{value:.7e}".split("e")
    return f"{mantissa}e{int(exponent):+04d}"


def write_pose(path, matrix):
    path.write_text("".join("\t".join(format_value(v) for v in row) + "\t\n" for row in matrix))


def random_pose(rng) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = g.quaternion_to_matrix(random_quaternions(1, rng)[0])
    matrix[:3, 3] = rng.uniform(-2, 2, 3)
    return matrix


def make_scene(root, scene, train=(1,), test=(2,), frames=3, seed=0, image=True):
    """A 7-Scenes scene folder; returns ``{(seq, frame): 4×4 matrix}`` of what it wrote."""
    rng = np.random.default_rng(seed)
    scene_dir = root / scene
    scene_dir.mkdir(parents=True)
    (scene_dir / "TrainSplit.txt").write_text("".join(f"sequence{n}\n" for n in train))
    (scene_dir / "TestSplit.txt").write_text("".join(f"sequence{n}\n" for n in test))
    written = {}
    for number in list(train) + list(test):
        seq_dir = scene_dir / f"seq-{number:02d}"
        seq_dir.mkdir()
        for frame in reversed(range(frames)):  # written out of order: the reader must sort
            matrix = random_pose(rng)
            write_pose(seq_dir / f"frame-{frame:06d}.pose.txt", matrix)
            if image:
                cv2.imwrite(str(seq_dir / f"frame-{frame:06d}.color.png"), TINY_IMAGE)
            written[(f"seq-{number:02d}", frame)] = matrix
    return written


def test_rows_carry_the_camera_centre_and_camera_to_world_rotation(tmp_path):
    written = make_scene(tmp_path, "chess", train=(1, 2), test=(3,), frames=4)
    labels = prepare_7scenes(tmp_path)
    assert len(labels) == 12
    for row in range(len(labels)):
        frame = int(labels.img_path[row].split("frame-")[1][:6])
        matrix = written[(labels.seq[row], frame)]
        np.testing.assert_allclose(labels.position[row], matrix[:3, 3], atol=1e-6)
        np.testing.assert_allclose(g.quaternion_to_matrix(labels.orientation[row]), matrix[:3, :3], atol=1e-6)
    assert np.all(labels.orientation[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(labels.orientation, axis=1), 1.0)


def test_splits_sequence_names_paths_and_order(tmp_path):
    make_scene(tmp_path, "fire", train=(2,), test=(1, 10), frames=2, seed=1)
    make_scene(tmp_path, "chess", train=(1,), test=(2,), frames=2, seed=2)
    (tmp_path / "not-a-scene").mkdir()  # no TrainSplit.txt: ignored
    labels = prepare_7scenes(tmp_path)
    assert labels.scene_names == ["chess", "fire"]
    rows = list(zip(labels.scene, labels.split, labels.seq, labels.img_path, strict=True))
    assert rows == [
        ("chess", "train", "seq-01", "chess/seq-01/frame-000000.color.png"),
        ("chess", "train", "seq-01", "chess/seq-01/frame-000001.color.png"),
        ("chess", "test", "seq-02", "chess/seq-02/frame-000000.color.png"),
        ("chess", "test", "seq-02", "chess/seq-02/frame-000001.color.png"),
        ("fire", "test", "seq-01", "fire/seq-01/frame-000000.color.png"),
        ("fire", "test", "seq-01", "fire/seq-01/frame-000001.color.png"),
        ("fire", "train", "seq-02", "fire/seq-02/frame-000000.color.png"),
        ("fire", "train", "seq-02", "fire/seq-02/frame-000001.color.png"),
        ("fire", "test", "seq-10", "fire/seq-10/frame-000000.color.png"),
        ("fire", "test", "seq-10", "fire/seq-10/frame-000001.color.png"),
    ]
    only_fire = prepare_7scenes(tmp_path, scenes=["fire"])
    assert only_fire.scene_names == ["fire"] and len(only_fire) == 6


def test_unlisted_sequences_and_other_files_are_ignored(tmp_path):
    make_scene(tmp_path, "heads", train=(1,), test=(2,), frames=2)
    extra = tmp_path / "heads" / "seq-05"
    extra.mkdir()
    write_pose(extra / "frame-000000.pose.txt", np.eye(4))
    cv2.imwrite(str(tmp_path / "heads" / "seq-01" / "frame-000000.depth.png"), TINY_IMAGE)
    (tmp_path / "heads" / "seq-01" / "notes.txt").write_text("hello")
    labels = prepare_7scenes(tmp_path)
    assert sorted(set(labels.seq)) == ["seq-01", "seq-02"] and len(labels) == 4


def test_split_file_lines_tolerate_case_spaces_and_blank_lines(tmp_path):
    make_scene(tmp_path, "office", train=(1,), test=(2,), frames=1)
    (tmp_path / "office" / "TrainSplit.txt").write_text("  Sequence1 \r\n\n")
    labels = prepare_7scenes(tmp_path)
    assert labels.split == ["train", "test"]


def test_slightly_non_orthonormal_rotation_is_projected_to_the_nearest_rotation(tmp_path):
    written = make_scene(tmp_path, "stairs", train=(1,), test=(2,), frames=1)
    rotation = written[("seq-01", 0)][:3, :3]
    noisy = written[("seq-01", 0)].copy()
    noisy[:3, :3] = rotation @ (np.eye(3) + 1e-3 * np.array([[0.5, 0.2, 0], [0.1, -0.3, 0.4], [0, 0.2, 0.1]]))
    write_pose(tmp_path / "stairs" / "seq-01" / "frame-000000.pose.txt", noisy)
    labels = prepare_7scenes(tmp_path)
    projected, distance = nearest_rotation(noisy[:3, :3])
    assert 1e-4 < distance < 2e-3
    np.testing.assert_allclose(projected.T @ projected, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(g.quaternion_to_matrix(labels.orientation[0]), projected, atol=1e-6)
    # the projection removes the symmetric (stretch) part, so it stays close to the true rotation
    assert g.orientation_error_deg(labels.orientation[0], g.matrix_to_quaternion(rotation)) < 0.05


def test_nearest_rotation_is_the_polar_factor():
    rng = np.random.default_rng(3)
    rotation = g.quaternion_to_matrix(random_quaternions(1, rng)[0])
    stretch = np.diag([1.01, 0.99, 1.0])  # symmetric positive: polar decomposition R·S
    projected, distance = nearest_rotation(rotation @ stretch)
    np.testing.assert_allclose(projected, rotation, atol=1e-12)
    assert distance == pytest.approx(np.sqrt(2) * 0.01, rel=1e-9)


def _prepare_error(root) -> str:
    with pytest.raises(C2FError) as error:
        prepare_7scenes(root)
    return str(error.value)


@pytest.mark.parametrize(
    "matrix_text, line_text",
    [
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", "3 lines of numbers"),
        ("1 0 0 0\n0 1 0 0 5\n0 0 1 0\n0 0 0 1\n", "line 2: 5 values"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n0 0 0 1\n", "line 5: more than 4"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 x\n0 0 0 1\n", "line 3, value 4: 'x' is not a number"),
        ("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "line 1, value 4: 'nan' is not finite"),
        ("1 0 0 0\n0 1 0 -inf\n0 0 1 0\n0 0 0 1\n", "line 2, value 4: '-inf' is not finite"),
        ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n", "line 4: bottom row"),
        ("1.1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "from the nearest rotation"),
        ("-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "determinant"),
    ],
)
def test_bad_pose_file_names_file_and_line(tmp_path, matrix_text, line_text):
    make_scene(tmp_path, "chess", frames=2)
    pose_path = tmp_path / "chess" / "seq-02" / "frame-000001.pose.txt"
    pose_path.write_text(matrix_text)
    message = _prepare_error(tmp_path)
    assert str(pose_path) in message and line_text in message


def test_missing_split_file(tmp_path):
    make_scene(tmp_path, "chess")
    (tmp_path / "chess" / "TestSplit.txt").unlink()
    message = _prepare_error(tmp_path)
    assert str(tmp_path / "chess" / "TestSplit.txt") in message and "not found" in message


def test_requested_scene_without_split_file(tmp_path):
    (tmp_path / "pumpkin").mkdir()
    with pytest.raises(C2FError, match="TrainSplit.txt: split file not found"):
        prepare_7scenes(tmp_path, scenes=["pumpkin"])


def test_bad_split_line(tmp_path):
    make_scene(tmp_path, "chess")
    (tmp_path / "chess" / "TrainSplit.txt").write_text("sequence1\n\nseq-03\n")
    message = _prepare_error(tmp_path)
    assert f"{tmp_path / 'chess' / 'TrainSplit.txt'}, line 3" in message and "'seq-03'" in message


def test_duplicate_split_line(tmp_path):
    make_scene(tmp_path, "chess")
    (tmp_path / "chess" / "TrainSplit.txt").write_text("sequence1\nsequence1\n")
    assert "line 2: sequence1 is already listed on line 1" in _prepare_error(tmp_path)


def test_listed_sequence_folder_missing(tmp_path):
    make_scene(tmp_path, "chess")
    (tmp_path / "chess" / "TestSplit.txt").write_text("sequence2\nsequence4\n")
    (tmp_path / "chess" / "seq-04.zip").write_bytes(b"PK")
    message = _prepare_error(tmp_path)
    assert f"{tmp_path / 'chess' / 'TestSplit.txt'}, line 2" in message
    assert str(tmp_path / "chess" / "seq-04") in message and "extract it" in message


def test_listed_sequence_folder_without_frames(tmp_path):
    make_scene(tmp_path, "chess")
    (tmp_path / "chess" / "TestSplit.txt").write_text("sequence2\nsequence4\n")
    (tmp_path / "chess" / "seq-04").mkdir()
    assert "holds no frame-XXXXXX.pose.txt" in _prepare_error(tmp_path)


def test_colour_image_missing_for_a_pose(tmp_path):
    make_scene(tmp_path, "chess", frames=2)
    image = tmp_path / "chess" / "seq-01" / "frame-000001.color.png"
    image.unlink()
    message = _prepare_error(tmp_path)
    assert str(tmp_path / "chess" / "seq-01" / "frame-000001.pose.txt") in message
    assert str(image) in message


def test_scene_with_no_frames(tmp_path):
    (tmp_path / "redkitchen").mkdir()
    (tmp_path / "redkitchen" / "TrainSplit.txt").write_text("\n")
    (tmp_path / "redkitchen" / "TestSplit.txt").write_text("")
    message = _prepare_error(tmp_path)
    assert str(tmp_path / "redkitchen") in message and "no frames" in message


def test_sequence_in_both_splits(tmp_path):
    make_scene(tmp_path, "chess", train=(1, 2), test=(3,))
    (tmp_path / "chess" / "TestSplit.txt").write_text("sequence3\nsequence2\n")
    message = _prepare_error(tmp_path)
    assert "TrainSplit.txt, line 2" in message and "TestSplit.txt, line 2" in message
    assert "sequence2" in message and "both" in message


def test_root_and_requested_scene_errors(tmp_path):
    with pytest.raises(C2FError, match="not a folder"):
        prepare_7scenes(tmp_path / "missing")
    with pytest.raises(C2FError, match="no scene folders"):
        prepare_7scenes(tmp_path)
    make_scene(tmp_path, "chess")
    with pytest.raises(C2FError, match="requested scene folder.*heads"):
        prepare_7scenes(tmp_path, scenes=["chess", "heads"])


def test_prepared_labels_written_read_back_the_same(tmp_path):
    make_scene(tmp_path / "raw", "chess", frames=3)
    labels = prepare_7scenes(tmp_path / "raw")
    path = write_labels(labels, tmp_path / "out" / "chess.csv")
    back = read_labels(path)
    labels.source = str(path)  # so that row numbers point into the written file
    assert back.img_path == labels.img_path and back.split == labels.split and back.seq == labels.seq
    np.testing.assert_array_equal(back.position, labels.position)
    np.testing.assert_allclose(back.orientation, labels.orientation, atol=1e-15)
    assert back.where(4) == labels.where(4)


def _first_row(path):
    with open(path, newline="") as handle:
        return next(csv.DictReader(handle))


def test_output_has_the_form_of_the_authors_csv(tmp_path, reference_dir):
    """Rebuild chess' first train and test frames from the authors' rows; the rows come back."""
    reference = [_first_row(reference_dir / "labels" / f"7scenes_chess_{split}.csv") for split in ("train", "test")]
    scene_dir = tmp_path / "chess"
    scene_dir.mkdir()
    (scene_dir / "TrainSplit.txt").write_text(f"sequence{int(reference[0]['seq'][-2:])}\n")
    (scene_dir / "TestSplit.txt").write_text(f"sequence{int(reference[1]['seq'][-2:])}\n")
    for row in reference:
        image = tmp_path / row["img_path"]
        image.parent.mkdir(parents=True)
        cv2.imwrite(str(image), TINY_IMAGE)
        position = [float(row[k]) for k in ("t1", "t2", "t3")]
        quaternion = [float(row[k]) for k in ("q1", "q2", "q3", "q4")]
        write_pose(
            image.with_name(image.name.replace(".color.png", ".pose.txt")), g.pose_to_matrix(position, quaternion)
        )
    labels = prepare_7scenes(tmp_path)
    for i, row in enumerate(reference):
        assert [labels.scene[i], labels.split[i], labels.seq[i], labels.img_path[i]] == [
            row["scene"],
            row["split"],
            row["seq"],
            row["img_path"],
        ]
        np.testing.assert_allclose(
            labels.poses[i], [float(row[k]) for k in ("t1", "t2", "t3", "q1", "q2", "q3", "q4")], atol=2e-6
        )
