"""The labels table: the authors' CSV format, round trips and errors that say where."""

import numpy as np
import pytest

from c2f import geometry as g
from c2f.data.labels import COLUMNS, SPLITS, Labels, check_images_exist, read_labels, write_labels
from c2f.errors import C2FError

HEADER = ",".join(COLUMNS)
GOOD_ROW = "chess,train,seq-01,chess/seq-01/frame-000000.color.png,0.1,-0.2,0.3,1,0,0,0"


def random_labels(count=12, seed=0) -> Labels:
    rng = np.random.default_rng(seed)
    scenes = [["chess", "fire", "heads"][i % 3] for i in range(count)]
    splits = [SPLITS[(i // 3) % len(SPLITS)] for i in range(count)]
    return Labels(scenes, splits, [f"seq-{i % 4 + 1:02d}" for i in range(count)],
                  [f"{s}/seq-01/frame-{i:06d}.color.png" for i, s in enumerate(scenes)],
                  rng.normal(0, 3, (count, 3)), g.random_quaternions(count, rng), "made-up")


def write_csv(tmp_path, *lines, name="labels.csv"):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_round_trip_gives_back_the_same_table(tmp_path):
    labels = random_labels()
    path = write_labels(labels, tmp_path / "sub" / "labels.csv")
    back = read_labels(path)
    assert back.scene == labels.scene and back.split == labels.split
    assert back.seq == labels.seq and back.img_path == labels.img_path
    np.testing.assert_array_equal(back.position, labels.position)  # exact: shortest round-trip repr
    np.testing.assert_allclose(back.orientation, labels.orientation, rtol=0, atol=1e-15)
    assert back.source == str(path)
    assert back.line_numbers.tolist() == list(range(2, len(labels) + 2))
    assert path.read_text().splitlines()[0] == HEADER
    # the same table always gives the same bytes
    again = write_labels(labels, tmp_path / "again.csv")
    assert again.read_bytes() == path.read_bytes()


def test_quaternions_are_normalised_and_keep_their_sign(tmp_path):
    path = write_csv(tmp_path, HEADER, "a,train,s,a/1.png,0,0,0,-2,0,0,0", "a,test,s,a/2.png,0,0,0,0,3,4,0")
    labels = read_labels(path)
    np.testing.assert_allclose(labels.orientation, [[-1, 0, 0, 0], [0, 0.6, 0.8, 0]])


def test_split_and_scene_selection(tmp_path):
    labels = random_labels(30)
    path = write_labels(labels, tmp_path / "labels.csv")
    train_fire = read_labels(path, split="train", scenes=["fire"])
    expected = [i for i in range(30) if labels.split[i] == "train" and labels.scene[i] == "fire"]
    assert train_fire.img_path == [labels.img_path[i] for i in expected]
    # line numbers still point into the file
    assert train_fire.line_numbers.tolist() == [i + 2 for i in expected]
    assert train_fire.scene_names == ["fire"]


def test_blank_lines_are_skipped_but_line_numbers_count_them(tmp_path):
    path = write_csv(tmp_path, HEADER, GOOD_ROW, "", GOOD_ROW.replace("000000", "000001"))
    labels = read_labels(path)
    assert len(labels) == 2
    assert labels.where(1) == f"{path}, line 4"


@pytest.mark.parametrize("row, line_text, field_text", [
    ("chess,train,seq-01,x.png,0.1,-0.2,0.3,1,0,0", "line 2", "10 fields"),
    ("chess,train,seq-01,x.png,0.1,abc,0.3,1,0,0,0", "line 2", "field 't2'"),
    ("chess,train,seq-01,x.png,0.1,-0.2,nan,1,0,0,0", "line 2", "field 't3'"),
    ("chess,train,seq-01,x.png,0.1,-0.2,0.3,1,0,inf,0", "line 2", "field 'q3'"),
    ("chess,train,seq-01,x.png,0.1,-0.2,0.3,-inf,0,0,0", "line 2", "field 'q1'"),
    ("chess,train,seq-01,x.png,0.1,-0.2,0.3,0,0,0,0", "line 2", "'q1'..'q4'"),
    ("chess,training,seq-01,x.png,0.1,-0.2,0.3,1,0,0,0", "line 2", "field 'split'"),
    (",train,seq-01,x.png,0.1,-0.2,0.3,1,0,0,0", "line 2", "field 'scene'"),
    ("chess,train,seq-01,,0.1,-0.2,0.3,1,0,0,0", "line 2", "field 'img_path'"),
])
def test_bad_row_names_file_line_and_field(tmp_path, row, line_text, field_text):
    path = write_csv(tmp_path, HEADER, row)
    with pytest.raises(C2FError) as error:
        read_labels(path)
    message = str(error.value)
    assert str(path) in message and line_text in message and field_text in message


def test_bad_row_after_good_rows_names_its_own_line(tmp_path):
    path = write_csv(tmp_path, HEADER, GOOD_ROW, GOOD_ROW, GOOD_ROW.replace("0.3", "zzz"))
    with pytest.raises(C2FError, match=r"line 4, field 't3': 'zzz' is not a number"):
        read_labels(path)


def test_missing_column_names_the_column_and_the_header_line(tmp_path):
    path = write_csv(tmp_path, HEADER.replace(",q4", ""), GOOD_ROW[: GOOD_ROW.rfind(",")])
    with pytest.raises(C2FError) as error:
        read_labels(path)
    message = str(error.value)
    assert str(path) in message and "line 1" in message and "q4" in message


def test_missing_empty_and_header_only_files(tmp_path):
    with pytest.raises(C2FError, match="not found"):
        read_labels(tmp_path / "nope.csv")
    with pytest.raises(C2FError, match="empty"):
        read_labels(write_csv(tmp_path, "", name="empty.csv"))
    with pytest.raises(C2FError, match="no rows"):
        read_labels(write_csv(tmp_path, HEADER, name="header.csv"))


def test_requested_scene_without_rows_is_an_error(tmp_path):
    path = write_csv(tmp_path, HEADER, GOOD_ROW)
    with pytest.raises(C2FError) as error:
        read_labels(path, scenes=["chess", "kitchen"])
    assert str(path) in str(error.value) and "kitchen" in str(error.value)
    assert "chess" not in str(error.value).split(":")[-1]
    # a scene that exists but has no rows in the requested split is also an error
    with pytest.raises(C2FError, match="chess.*split 'test'"):
        read_labels(path, split="test", scenes=["chess"])
    with pytest.raises(C2FError, match="unknown split"):
        read_labels(path, split="validation")


def test_scene_ids_follow_the_given_order_and_reject_unknown_scenes(tmp_path):
    labels = random_labels(6)
    np.testing.assert_array_equal(labels.scene_ids(), [0, 1, 2, 0, 1, 2])
    np.testing.assert_array_equal(labels.scene_ids(["heads", "fire", "chess"]), [2, 1, 0, 2, 1, 0])
    with pytest.raises(C2FError, match=r"made-up, line 3: scene 'fire'"):
        labels.scene_ids(["chess", "heads"])


def test_check_images_exist_names_the_missing_file_and_its_line(tmp_path):
    labels = random_labels(3)
    path = write_labels(labels, tmp_path / "labels.csv")
    labels = read_labels(path)
    root = tmp_path / "data"
    for rel in (labels.img_path[0], labels.img_path[2]):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(b"")
    with pytest.raises(C2FError) as error:
        check_images_exist(labels, root)
    message = str(error.value)
    assert "1 image(s)" in message and f"{path}, line 3" in message
    assert str(root / labels.img_path[1]) in message
    assert labels.img_path[0] not in message
    (root / labels.img_path[1]).parent.mkdir(parents=True, exist_ok=True)
    (root / labels.img_path[1]).write_bytes(b"")
    check_images_exist(labels, root)  # all present: no error
    with pytest.raises(C2FError, match="not a folder"):
        check_images_exist(labels, tmp_path / "no-such-root")


def test_reference_labels_read_cleanly(reference_dir):
    """The authors' published files pass our validation, and the documented facts hold."""
    chess = read_labels(reference_dir / "labels" / "7scenes_chess_train.csv")
    assert len(chess) == 4000 and chess.scene_names == ["chess"] and set(chess.split) == {"train"}
    assert sorted(set(chess.seq)) == ["seq-01", "seq-02", "seq-04", "seq-06"]
    assert np.all(chess.orientation[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(chess.orientation, axis=1), 1.0)
    street = read_labels(reference_dir / "labels" / "cambridge_Street_train.csv")
    assert sorted(set(street.seq)) == ["img_east", "img_north", "img_south", "img_west"]
    np.testing.assert_allclose(np.linalg.norm(street.orientation, axis=1), 1.0)


def test_row_with_more_fields_than_the_header_is_an_error(tmp_path):
    path = tmp_path / "long.csv"
    path.write_text("scene,split,seq,img_path,t1,t2,t3,q1,q2,q3,q4\n"
                    "a,train,seq-01,a/1.png,0,0,0,1,0,0,0\n"
                    "a,train,seq-01,a/2.png,0,0,0,1,0,0,0,7\n")
    with pytest.raises(C2FError, match=r"long.csv, line 3: 12 fields, the header has 11"):
        read_labels(path)
