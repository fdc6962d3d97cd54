"""Raw Cambridge Landmarks layout → labels: header skipping, normalisation, the authors' form, errors."""

import csv

import cv2
import numpy as np
import pytest

from c2f.data.cambridge import prepare_cambridge
from c2f.data.labels import read_labels, write_labels
from c2f.errors import C2FError

HEADER = ["Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", ""]
TINY_IMAGE = np.zeros((4, 6, 3), np.uint8)


def write_split(root, scene, name, rows, images=True):
    """A ``dataset_*.txt`` with the three header lines, and (by default) the images it lists."""
    scene_dir = root / scene
    scene_dir.mkdir(parents=True, exist_ok=True)
    lines = HEADER + [" ".join([image] + [repr(float(v)) for v in values]) for image, values in rows]
    (scene_dir / name).write_text("\n".join(lines) + "\n")
    if images:
        for image, _ in rows:
            (scene_dir / image).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(scene_dir / image), TINY_IMAGE)
    return scene_dir / name


def make_scene(root, scene, train, test, images=True):
    return (
        write_split(root, scene, "dataset_train.txt", train, images),
        write_split(root, scene, "dataset_test.txt", test, images),
    )


TRAIN = [
    ("seq2/frame00002.png", [1, 2, 3, 2.0, 0, 0, 0]),
    ("seq1/frame00001.png", [-4, 5.5, 6, 0.6, 0.8, 0, 0]),
    ("seq1/frame00003.png", [7, 8, 9, 0.5, -0.5, 0.5, -0.5]),
]
TEST = [("seq3/frame00001.png", [0, 0, 0, -0.0001, 0.3, 0.4, 0.0])]


def test_rows_copy_positions_and_normalised_file_quaternions(tmp_path):
    make_scene(tmp_path, "ShopFacade", TRAIN, TEST)
    labels = prepare_cambridge(tmp_path)
    assert len(labels) == 4
    np.testing.assert_array_equal(labels.position, [v[:3] for _, v in TRAIN + TEST])
    raw = np.array([v[3:] for _, v in TRAIN + TEST])
    np.testing.assert_allclose(labels.orientation, raw / np.linalg.norm(raw, axis=1, keepdims=True), atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(labels.orientation, axis=1), 1.0)
    # the sign is the file's: the test row keeps its (tiny) negative w
    assert labels.orientation[3, 0] < 0
    np.testing.assert_allclose(labels.orientation[3], [-0.0002, 0.6, 0.8, 0.0], atol=1e-6)


def test_header_is_skipped_and_file_order_kept(tmp_path):
    make_scene(tmp_path, "ShopFacade", TRAIN, TEST)
    labels = prepare_cambridge(tmp_path)
    assert list(zip(labels.scene, labels.split, labels.seq, labels.img_path, strict=True)) == [
        ("ShopFacade", "train", "seq2", "ShopFacade/seq2/frame00002.png"),
        ("ShopFacade", "train", "seq1", "ShopFacade/seq1/frame00001.png"),
        ("ShopFacade", "train", "seq1", "ShopFacade/seq1/frame00003.png"),
        ("ShopFacade", "test", "seq3", "ShopFacade/seq3/frame00001.png"),
    ]


def test_scenes_are_found_sorted_or_picked(tmp_path):
    make_scene(tmp_path, "StMarysChurch", TRAIN[:1], TEST)
    make_scene(tmp_path, "KingsCollege", TRAIN[1:], TEST)
    (tmp_path / "README").mkdir()
    labels = prepare_cambridge(tmp_path)
    assert labels.scene_names == ["KingsCollege", "StMarysChurch"]
    assert labels.scene[:3] == ["KingsCollege"] * 3 and labels.scene[3:] == ["StMarysChurch"] * 2
    picked = prepare_cambridge(tmp_path, scenes=["StMarysChurch"])
    assert picked.scene_names == ["StMarysChurch"] and len(picked) == 2
    with pytest.raises(C2FError, match="requested scene folder.*Street"):
        prepare_cambridge(tmp_path, scenes=["Street"])


def test_street_style_folder_names_become_seq(tmp_path):
    make_scene(
        tmp_path,
        "Street",
        [("img_east/image1_000001.png", [1, 2, 3, 1, 0, 0, 0])],
        [("img/image2_000001.png", [1, 2, 3, 1.9, 0, 0, 0])],
    )
    labels = prepare_cambridge(tmp_path)
    assert labels.seq == ["img_east", "img"]
    assert labels.img_path == ["Street/img_east/image1_000001.png", "Street/img/image2_000001.png"]


def test_trailing_blank_lines_and_crlf_are_accepted(tmp_path):
    train, _ = make_scene(tmp_path, "OldHospital", TRAIN, TEST)
    train.write_bytes(train.read_bytes().replace(b"\n", b"\r\n") + b"\r\n\r\n")
    assert len(prepare_cambridge(tmp_path)) == 4


def _error_for_row(tmp_path, row_text) -> tuple[str, str]:
    train, _ = make_scene(tmp_path, "GreatCourt", TRAIN, TEST)
    lines = train.read_text().splitlines()
    lines.insert(5, row_text)  # becomes line 6 of the file
    train.write_text("\n".join(lines) + "\n")
    with pytest.raises(C2FError) as error:
        prepare_cambridge(tmp_path)
    return str(error.value), str(train)


@pytest.mark.parametrize(
    "row_text, expected",
    [
        ("seq1/frame00001.png 1 2 3 1 0 0", "7 fields, expected 8"),
        ("seq1/frame00001.png 1 2 3 1 0 0 0 0", "9 fields, expected 8"),
        ("seq1/frame00001.png 1 two 3 1 0 0 0", "field 'Y': 'two' is not a number"),
        ("seq1/frame00001.png 1 2 nan 1 0 0 0", "field 'Z': 'nan' is not finite"),
        ("seq1/frame00001.png 1 2 3 1 inf 0 0", "field 'P': 'inf' is not finite"),
        ("seq1/frame00001.png 1 2 3 0 0 0 0", "zero-norm quaternion"),
        ("frame00001.png 1 2 3 1 0 0 0", "field 'ImageFile'"),
        ("seq9/missing.png 1 2 3 1 0 0 0", "missing.png not found"),
    ],
)
def test_bad_row_names_file_line_and_field(tmp_path, row_text, expected):
    message, path = _error_for_row(tmp_path, row_text)
    assert f"{path}, line 6" in message and expected in message


def test_missing_images_may_be_allowed(tmp_path):
    make_scene(tmp_path, "KingsCollege", TRAIN, TEST, images=False)
    with pytest.raises(C2FError, match="frame00002.png not found"):
        prepare_cambridge(tmp_path)
    assert len(prepare_cambridge(tmp_path, check_images=False)) == 4


def test_missing_test_file_header_and_rows(tmp_path):
    _, test = make_scene(tmp_path, "ShopFacade", TRAIN, TEST)
    test.unlink()
    with pytest.raises(C2FError, match="dataset_test.txt: file not found"):
        prepare_cambridge(tmp_path)
    # a file without the three header lines would lose real rows: refused
    test.write_text("seq3/frame00001.png 0 0 0 1 0 0 0\n" * 4)
    with pytest.raises(C2FError, match=r"dataset_test.txt, line 2: expected the header"):
        prepare_cambridge(tmp_path)
    test.write_text("\n".join(HEADER) + "\n\n")
    with pytest.raises(C2FError, match="dataset_test.txt: no image rows"):
        prepare_cambridge(tmp_path)


def test_root_errors(tmp_path):
    with pytest.raises(C2FError, match="not a folder"):
        prepare_cambridge(tmp_path / "nowhere")
    with pytest.raises(C2FError, match="no scene folders"):
        prepare_cambridge(tmp_path)


def test_prepared_labels_written_read_back_the_same(tmp_path):
    make_scene(tmp_path / "raw", "ShopFacade", TRAIN, TEST)
    labels = prepare_cambridge(tmp_path / "raw")
    path = write_labels(labels, tmp_path / "cambridge.csv")
    back = read_labels(path)
    assert back.img_path == labels.img_path and back.seq == labels.seq and back.split == labels.split
    np.testing.assert_array_equal(back.position, labels.position)
    np.testing.assert_allclose(back.orientation, labels.orientation, atol=1e-15)


def _rows(path, count):
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        return [next(reader) for _ in range(count)]


@pytest.mark.parametrize("scene", ["KingsCollege", "Street"])
def test_output_has_the_form_of_the_authors_csv(tmp_path, reference_dir, scene):
    """Write the authors' first rows back as dataset files; we produce their rows again."""
    reference = {
        split: _rows(reference_dir / "labels" / f"cambridge_{scene}_{split}.csv", 2) for split in ("train", "test")
    }
    for split, rows in reference.items():
        file_rows = [
            (row["img_path"].split("/", 1)[1], [float(row[k]) for k in ("t1", "t2", "t3", "q1", "q2", "q3", "q4")])
            for row in rows
        ]
        write_split(tmp_path, scene, f"dataset_{split}.txt", file_rows)
    labels = prepare_cambridge(tmp_path)
    expected = reference["train"] + reference["test"]
    assert [[labels.scene[i], labels.split[i], labels.seq[i], labels.img_path[i]] for i in range(4)] == [
        [row["scene"], row["split"], row["seq"], row["img_path"]] for row in expected
    ]
    position = np.array([[float(row[k]) for k in ("t1", "t2", "t3")] for row in expected])
    quaternion = np.array([[float(row[k]) for k in ("q1", "q2", "q3", "q4")] for row in expected])
    np.testing.assert_allclose(labels.position, position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        labels.orientation, quaternion / np.linalg.norm(quaternion, axis=1, keepdims=True), atol=1e-12
    )
