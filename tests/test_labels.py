"""The labels table: the authors' CSV format, round trips and errors that say where."""

import csv

import numpy as np
import pytest
from conftest import random_quaternions

from c2f.clustering import fit_centroids
from c2f.data.labels import (
    COLUMNS,
    OUTLIER_MIN_ROWS,
    SPLITS,
    Labels,
    check_images_exist,
    describe_dropped,
    find_pose_outliers,
    read_labels,
    write_labels,
)
from c2f.errors import C2FError

HEADER = ",".join(COLUMNS)
GOOD_ROW = "chess,train,seq-01,chess/seq-01/frame-000000.color.png,0.1,-0.2,0.3,1,0,0,0"


def random_labels(count=12, seed=0) -> Labels:
    rng = np.random.default_rng(seed)
    scenes = [["chess", "fire", "heads"][i % 3] for i in range(count)]
    splits = [SPLITS[(i // 3) % len(SPLITS)] for i in range(count)]
    return Labels(
        scenes,
        splits,
        [f"seq-{i % 4 + 1:02d}" for i in range(count)],
        [f"{s}/seq-01/frame-{i:06d}.color.png" for i, s in enumerate(scenes)],
        rng.normal(0, 3, (count, 3)),
        random_quaternions(count, rng),
        "made-up",
    )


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


@pytest.mark.parametrize(
    "row, line_text, field_text",
    [
        ("chess,train,seq-01,x.png,0.1,-0.2,0.3,1,0,0", "line 2", "10 fields"),
        ("chess,train,seq-01,x.png,0.1,abc,0.3,1,0,0,0", "line 2", "field 't2'"),
        ("chess,train,seq-01,x.png,0.1,-0.2,nan,1,0,0,0", "line 2", "field 't3'"),
        ("chess,train,seq-01,x.png,0.1,-0.2,0.3,1,0,inf,0", "line 2", "field 'q3'"),
        ("chess,train,seq-01,x.png,0.1,-0.2,0.3,-inf,0,0,0", "line 2", "field 'q1'"),
        ("chess,train,seq-01,x.png,0.1,-0.2,0.3,0,0,0,0", "line 2", "'q1'..'q4'"),
        ("chess,training,seq-01,x.png,0.1,-0.2,0.3,1,0,0,0", "line 2", "field 'split'"),
        (",train,seq-01,x.png,0.1,-0.2,0.3,1,0,0,0", "line 2", "field 'scene'"),
        ("chess,train,seq-01,,0.1,-0.2,0.3,1,0,0,0", "line 2", "field 'img_path'"),
    ],
)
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
    path.write_text(
        "scene,split,seq,img_path,t1,t2,t3,q1,q2,q3,q4\n"
        "a,train,seq-01,a/1.png,0,0,0,1,0,0,0\n"
        "a,train,seq-01,a/2.png,0,0,0,1,0,0,0,7\n"
    )
    with pytest.raises(C2FError, match=r"long.csv, line 3: 12 fields, the header has 11"):
        read_labels(path)


CORRUPT_FILE = "cambridge_GreatCourt_train.csv"
CORRUPT_IMAGE = "GreatCourt/seq5/frame00297.png"


def corrupt_row(path):
    """Line number and distance to the median position of the corrupt row, computed with the csv
    module and numpy alone (not with the code under test)."""
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        rows = [(reader.line_num, row) for row in reader]
    positions = np.array([[float(row[c]) for c in ("t1", "t2", "t3")] for _, row in rows])
    distances = np.linalg.norm(positions - np.median(positions, axis=0), axis=1)
    (index,) = [i for i, (_, row) in enumerate(rows) if row["img_path"] == CORRUPT_IMAGE]
    return rows[index][0], distances[index]


def test_outlier_rule_flags_only_the_corrupt_greatcourt_row(reference_dir):
    files = sorted((reference_dir / "labels").glob("*.csv"))
    # a train and a test file per scene (7 + 6), and the two all-scenes training files
    assert len(files) == 28
    assert {path.name for path in files if not path.name.endswith(("_train.csv", "_test.csv"))} == {
        "7scenes_all_scenes.csv",
        "cambridge_four_scenes.csv",
    }
    for path in files:
        outliers = find_pose_outliers(read_labels(path, outliers="keep"))
        if path.name != CORRUPT_FILE:
            assert outliers == [], path.name
            continue
        line, distance = corrupt_row(path)
        (outlier,) = outliers
        assert (outlier.line, outlier.scene, outlier.img_path) == (line, "GreatCourt", CORRUPT_IMAGE)
        assert outlier.distance == pytest.approx(distance, rel=1e-12)
        assert 3.1e9 < outlier.distance < 3.5e9  # x alone is 3.1e9 m
        assert 50 < outlier.threshold < 1000


def test_outlier_rule_checks_every_split_of_a_scene_together(reference_dir):
    """Train and test rows of each authors' scene in one table: still only the corrupt row."""
    folder = reference_dir / "labels"
    for train in sorted(folder.glob("*_train.csv")):
        table = Labels.concatenate(
            [read_labels(train, outliers="keep"), read_labels(str(train).replace("_train", "_test"), outliers="keep")]
        )
        expected = [CORRUPT_IMAGE] if train.name == CORRUPT_FILE else []
        assert [o.img_path for o in find_pose_outliers(table)] == expected, train.name


def test_corrupt_row_is_an_error_naming_file_line_and_distance(reference_dir):
    path = reference_dir / "labels" / CORRUPT_FILE
    line, _ = corrupt_row(path)
    with pytest.raises(C2FError) as error:
        read_labels(path)
    message = str(error.value)
    assert message.startswith(
        f"{path}, line {line}: pose of {CORRUPT_IMAGE} is 3.4e+09 m from the median "
        "position of scene 'GreatCourt' (threshold "
    )
    assert "= 10 × its 90th-percentile distance" in message and "--drop-outliers" in message
    # the check runs on the whole file, before split selection
    with pytest.raises(C2FError, match="3.4e\\+09 m"):
        read_labels(path, split="train", scenes=["GreatCourt"])


def test_dropping_removes_exactly_the_corrupt_row_and_records_it(reference_dir):
    path = reference_dir / "labels" / CORRUPT_FILE
    line, _ = corrupt_row(path)
    kept = read_labels(path, outliers="keep")
    dropped = read_labels(path, outliers="drop")
    assert CORRUPT_IMAGE in kept.img_path and kept.dropped_outliers == []
    assert len(dropped) == len(kept) - 1 and CORRUPT_IMAGE not in dropped.img_path
    assert dropped.img_path == [p for p in kept.img_path if p != CORRUPT_IMAGE]
    assert [o.line for o in dropped.dropped_outliers] == [line]
    assert line not in dropped.line_numbers
    message = describe_dropped(dropped)
    assert "dropped 1 row(s)" in message and f"line {line} (GreatCourt, {CORRUPT_IMAGE}, 3.4e+09 m)" in message
    # the record survives selection, so a caller further on can still report it
    assert describe_dropped(dropped.select(split="train")) == message
    assert read_labels(path, split="train", outliers="drop").dropped_outliers == dropped.dropped_outliers
    # what the check is for: a one-cluster centroid stays in the scene
    centre = np.median(dropped.position, axis=0)
    assert np.linalg.norm(fit_centroids(dropped, 1, 1).position[0][0] - centre) < 50
    assert np.linalg.norm(fit_centroids(kept, 1, 1).position[0][0] - centre) > 1e6


def test_unknown_outlier_policy_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="'ignore'"):
        read_labels(write_csv(tmp_path, HEADER, GOOD_ROW), outliers="ignore")


def walk_rows(scene, count, start=0, step=0.1, split="train"):
    """CSV rows of a camera walking along x, ``step`` metres apart."""
    return [
        f"{scene},{split},seq-01,{scene}/frame-{start + i:06d}.png,{i * step},0.5,1.2,1,0,0,0" for i in range(count)
    ]


def test_one_wrong_row_in_a_small_hand_made_table_is_caught(tmp_path):
    rows = walk_rows("a", 20) + walk_rows("b", 20, split="test")
    rows.insert(7, "a,val,seq-02,a/wrong.png,1200.0,0.5,1.2,1,0,0,0")  # a millimetre value read as metres
    path = write_csv(tmp_path, HEADER, *rows)
    (outlier,) = find_pose_outliers(read_labels(path, outliers="keep"))
    assert (outlier.row, outlier.line, outlier.scene, outlier.img_path) == (7, 9, "a", "a/wrong.png")
    assert outlier.distance == pytest.approx(1200 - 1.0)  # the median of x is 1.0 (21 rows)
    with pytest.raises(C2FError, match=r"line 9: pose of a/wrong.png is 1199.0 m .* scene 'a'"):
        read_labels(path, split="test")  # the row is in another split and scene: the file is still bad
    assert len(read_labels(path, outliers="drop")) == 40


def test_several_wrong_rows_are_named_with_their_count(tmp_path):
    rows = walk_rows("a", 60)
    for i in (3, 10, 20, 30, 40):
        rows[i] = rows[i].replace(",0.5,1.2,", ",0.5,-900,")
    path = write_csv(tmp_path, HEADER, *rows)
    with pytest.raises(C2FError) as error:
        read_labels(path)
    message = str(error.value)
    assert f"{path}: 5 poses far outside their scene" in message and "and 2 more" in message
    assert "line 5:" in message and "line 22:" in message and "line 32:" not in message
    dropped = read_labels(path, outliers="drop")
    assert [o.line for o in dropped.dropped_outliers] == [5, 12, 22, 32, 42]
    assert "dropped 5 row(s)" in describe_dropped(dropped) and "and 0 more" not in describe_dropped(dropped)


def test_tables_too_small_or_without_spread_are_not_flagged(tmp_path):
    few = [f"s{k},train,q,s{k}/{i}.png,{x},0,0,1,0,0,0" for k in range(3) for i, x in enumerate((0.0, 1e6))]
    assert find_pose_outliers(read_labels(write_csv(tmp_path, HEADER, *few, name="few.csv"), outliers="keep")) == []
    short = walk_rows("a", OUTLIER_MIN_ROWS - 2) + ["a,train,q,a/far.png,500,0,0,1,0,0,0"]
    assert len(read_labels(write_csv(tmp_path, HEADER, *short, name="short.csv"))) == OUTLIER_MIN_ROWS - 1
    same = walk_rows("a", 40, step=0.0)
    assert find_pose_outliers(read_labels(write_csv(tmp_path, HEADER, *same, name="same.csv"))) == []
    # p90 = 0 there: the 1 m floor keeps a sub-metre offset from being called corrupt ...
    nudged = same + ["a,train,q,a/nudged.png,0.6,0.5,1.2,1,0,0,0"]
    assert find_pose_outliers(read_labels(write_csv(tmp_path, HEADER, *nudged, name="nudged.csv"))) == []
    # ... but not a row tens of metres away
    far = same + ["a,train,q,a/far.png,30,0.5,1.2,1,0,0,0"]
    (outlier,) = find_pose_outliers(read_labels(write_csv(tmp_path, HEADER, *far, name="far.csv"), outliers="keep"))
    assert outlier.threshold == 1.0 and "the floor" in outlier.threshold_reason()


def test_raw_quaternion_norms_are_kept_through_subset_and_concatenate(tmp_path):
    path = write_csv(tmp_path, HEADER, "a,train,s,a/1.png,0,0,0,-2,0,0,0", "a,test,s,a/2.png,0,0,0,0,3,4,0")
    labels = read_labels(path)
    np.testing.assert_allclose(labels.quaternion_norm, [2, 5])
    np.testing.assert_allclose(labels.select(split="test").quaternion_norm, [5])
    np.testing.assert_allclose(Labels.concatenate([labels, random_labels(3)]).quaternion_norm, [2, 5, 1, 1, 1])


def test_dropped_rows_of_concatenated_tables_are_all_kept(tmp_path):
    rows = walk_rows("a", 30) + ["a,train,q,a/far.png,500,0,0,1,0,0,0"]
    first = read_labels(write_csv(tmp_path, HEADER, *rows, name="one.csv"), outliers="drop")
    second = read_labels(write_csv(tmp_path, HEADER, *rows, name="two.csv"), outliers="drop")
    both = Labels.concatenate([first, second])
    assert len(both) == 60 and [o.img_path for o in both.dropped_outliers] == ["a/far.png", "a/far.png"]
