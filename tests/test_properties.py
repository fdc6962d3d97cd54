"""Properties that hold for every input, checked with hypothesis: quaternion, rotation-matrix and
pose-matrix round trips and pose errors, and the three readers (the labels CSV, raw 7-Scenes,
raw Cambridge), which give back every row they were given and name the file and the line of any
corruption.

The examples are drawn from a fixed seed without a database (``PROPERTIES``), so a run in CI
sees the same inputs as a run here. Files are written under a ``tempfile.TemporaryDirectory`` per
example: pytest's ``tmp_path`` is one folder for all the examples of a test.
"""

import csv
import io
import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from c2f import geometry as g
from c2f.data import cambridge, sevenscenes
from c2f.data.labels import COLUMNS, SPLITS, Labels, read_labels, write_labels
from c2f.errors import C2FError

PROPERTIES = settings(derandomize=True, database=None, deadline=None, max_examples=100)
FILES = settings(PROPERTIES, max_examples=40)
TREES = settings(PROPERTIES, max_examples=20)

NUMBER_COLUMNS = ("t1", "t2", "t3", "q1", "q2", "q3", "q4")

# ---------------------------------------------------------------------------------------------
# strategies


def finite(low=None, high=None):
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


component = finite(-1.0, 1.0)
tiny = finite(-1e-9, 1e-9)  # subnormals and exact zeros included


def norm(values) -> float:
    return math.sqrt(sum(v * v for v in values))


def with_noise(spec) -> tuple:
    index, sign, noise = spec
    values = list(noise)
    values[index] = sign
    return tuple(values)


# Raw (not unit) 4-tuples, norm bounded away from 0: general ones, and the cases that break naive
# formulas — w exactly or almost 0 (rotations by 180°), near the identity, along one axis.
RAW_QUATERNIONS = st.one_of(
    st.tuples(component, component, component, component).filter(lambda q: norm(q) >= 0.05),
    st.tuples(st.just(0.0) | tiny, component, component, component).filter(lambda q: norm(q[1:]) >= 0.05),
    st.tuples(st.sampled_from([1.0, -1.0]), tiny, tiny, tiny),
    st.tuples(st.integers(0, 3), st.sampled_from([1.0, -1.0]), st.tuples(tiny, tiny, tiny, tiny)).map(with_noise),
)
UNIT_QUATERNIONS = RAW_QUATERNIONS.map(lambda q: np.array(q) / np.linalg.norm(q))
SCALED_QUATERNIONS = st.tuples(UNIT_QUATERNIONS, finite(1e-3, 1e3)).map(lambda pair: pair[0] * pair[1])
GENERAL_QUATERNIONS = (
    st.tuples(component, component, component, component)
    .filter(lambda q: norm(q) >= 0.05)
    .map(lambda q: np.array(q) / np.linalg.norm(q))
)
AXES = st.tuples(component, component, component).filter(lambda a: norm(a) >= 0.1)
POSITIONS = st.tuples(finite(-1e3, 1e3), finite(-1e3, 1e3), finite(-1e3, 1e3)).map(np.array)


def rotation_quaternion(axis, angle: float) -> np.ndarray:
    """``(cos(θ/2), sin(θ/2)·axis)``, written here rather than taken from c2f.geometry."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def sign_free_distance(a, b) -> float:
    """Distance between two quaternions as rotations: ``q`` and ``-q`` are 0 apart."""
    return min(float(np.linalg.norm(a - b)), float(np.linalg.norm(a + b)))


def numbers_text(values) -> list[str]:
    """Python's shortest round-trip form of each number."""
    return [repr(float(v)) for v in values]


def not_a_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return True
    return False


# tokens without whitespace or line breaks that Python's float() rejects
NOT_NUMBERS = st.text(st.characters(blacklist_categories=("Cc", "Cs", "Zs", "Zl", "Zp")), max_size=6).filter(
    not_a_float
)
NOT_FINITE = st.sampled_from(["nan", "NaN", "-nan", "inf", "-inf", "+inf", "Infinity", "-INFINITY", "1e999", "-4e400"])
NAME = st.text(st.characters(blacklist_categories=("Cc", "Cs")), min_size=1, max_size=10).filter(
    lambda s: s == s.strip() and s != ""
)
BLANK = st.sampled_from(["", "  ", "\t", " \t "])


def lay_out(lines, blanks, newline="\n") -> tuple[str, list[int]]:
    """``lines`` with ``blanks[i]`` blank lines before line i (and ``blanks[-1]`` at the end):
    the text and the 1-based line number of each of ``lines`` in it."""
    out, numbers = [], []
    for line, before in zip(lines, blanks, strict=False):
        out += before
        out.append(line)
        numbers.append(len(out))
    out += blanks[len(lines)] if len(blanks) > len(lines) else []
    return newline.join(out) + newline, numbers


def blank_runs(count):
    """``count`` runs of 0-2 blank lines."""
    return st.lists(st.lists(BLANK, max_size=2), min_size=count, max_size=count)


def assert_names_line(message: str, path, line: int):
    """The message says ``"<path>, line <line>"`` followed by ``,`` or ``:`` (line 1 ≠ line 12)."""
    assert re.search(re.escape(f"{path}, line {line}") + "[,:]", message), message


# ---------------------------------------------------------------------------------------------
# quaternions and rotation matrices


@PROPERTIES
@given(SCALED_QUATERNIONS)
def test_quaternion_to_matrix_gives_an_orthonormal_matrix_with_determinant_one(q):
    rotation = g.quaternion_to_matrix(q)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(rotation) - 1.0) < 1e-12


@PROPERTIES
@given(SCALED_QUATERNIONS)
def test_q_and_minus_q_give_the_same_matrix(q):
    np.testing.assert_array_equal(g.quaternion_to_matrix(q), g.quaternion_to_matrix(-q))


@PROPERTIES
@given(SCALED_QUATERNIONS)
def test_matrix_round_trip_gives_the_same_rotation(q):
    unit = q / np.linalg.norm(q)
    rotation = g.quaternion_to_matrix(q)
    back = g.matrix_to_quaternion(rotation)
    assert abs(np.linalg.norm(back) - 1.0) < 1e-12
    assert back[0] >= 0
    assert sign_free_distance(back, unit) < 1e-12
    np.testing.assert_allclose(g.quaternion_to_matrix(back), rotation, atol=1e-12)
    if abs(unit[0]) > 1e-6:  # away from 180°, w >= 0 fixes the sign: the canonical quaternion
        np.testing.assert_allclose(back, g.canonical_quaternion(q), atol=1e-12)


@PROPERTIES
@given(SCALED_QUATERNIONS)
def test_canonical_quaternion_is_one_output_per_rotation(q):
    canonical = g.canonical_quaternion(q)
    np.testing.assert_array_equal(canonical, g.canonical_quaternion(-q))
    assert sign_free_distance(canonical, q / np.linalg.norm(q)) < 1e-15
    assert abs(np.linalg.norm(canonical) - 1.0) < 1e-15
    assert canonical[0] >= 0
    assert canonical[np.nonzero(canonical)[0][0]] > 0  # the first non-zero part is positive
    assert not np.any(np.signbit(canonical[canonical == 0]))  # no -0.0
    np.testing.assert_allclose(g.canonical_quaternion(canonical), canonical, rtol=0, atol=1e-15)


def orthogonal_pair(spec) -> tuple[np.ndarray, np.ndarray]:
    """``(q, reference)`` exactly 90° apart in 4-D: ``reference = ±e_i`` and ``q_i = 0``."""
    index, sign, values = spec
    q, reference = np.array(values), np.zeros(4)
    q[index], reference[index] = 0.0, sign
    return q, reference


ORTHOGONAL_PAIRS = st.tuples(st.integers(0, 3), st.sampled_from([1.0, -1.0]), st.tuples(*[component] * 4)).map(
    orthogonal_pair
)


@PROPERTIES
@given(st.tuples(SCALED_QUATERNIONS, UNIT_QUATERNIONS) | ORTHOGONAL_PAIRS.filter(lambda p: norm(p[0]) >= 0.05))
def test_align_to_flips_q_onto_the_hemisphere_of_the_reference(pair):
    q, reference = pair
    aligned = g.align_to(q, reference)
    assert float(aligned @ reference) >= -1e-15  # >= 0, but for the rounding of this dot product
    np.testing.assert_array_equal(aligned, g.align_to(-q, reference))
    assert sign_free_distance(aligned, q / np.linalg.norm(q)) < 1e-15


@PROPERTIES
@given(
    UNIT_QUATERNIONS,
    st.lists(st.tuples(AXES, finite(0.0, math.radians(50)), st.booleans()), min_size=1, max_size=12),
)
def test_align_hemisphere_puts_rotations_within_50_degrees_on_one_hemisphere(centre, spread):
    """Rotations within 50° of a centre are within 25° of it as 4-D directions (up to sign); the
    principal direction is then within 50° of the centre, so no row is ambiguous and each is
    turned to the same side, whatever sign it came with."""
    rows = np.array([g.quaternion_multiply(centre, rotation_quaternion(axis, angle)) for axis, angle, _ in spread])
    flips = np.array([-1.0 if flip else 1.0 for _, _, flip in spread])[:, None]
    aligned = g.align_hemisphere(rows * flips)
    assert aligned.shape == rows.shape
    assert np.all(aligned @ aligned.T > math.cos(math.radians(50)) - 1e-12)
    for got, row in zip(aligned, rows, strict=True):
        assert sign_free_distance(got, row / np.linalg.norm(row)) < 1e-15
    np.testing.assert_array_equal(g.align_hemisphere(rows), aligned)  # the input signs do not matter


@PROPERTIES
@given(SCALED_QUATERNIONS, SCALED_QUATERNIONS)
def test_quaternion_product_agrees_with_the_matrix_product(a, b):
    product = g.quaternion_multiply(a, b)
    np.testing.assert_allclose(
        g.quaternion_to_matrix(product), g.quaternion_to_matrix(a) @ g.quaternion_to_matrix(b), atol=1e-12
    )
    assert math.isclose(np.linalg.norm(product), np.linalg.norm(a) * np.linalg.norm(b), rel_tol=1e-12)


@PROPERTIES
@given(SCALED_QUATERNIONS)
def test_conjugate_is_the_inverse_rotation(q):
    np.testing.assert_allclose(
        g.quaternion_to_matrix(g.quaternion_conjugate(q)), g.quaternion_to_matrix(q).T, rtol=0, atol=1e-12
    )
    identity = g.quaternion_multiply(q, g.quaternion_conjugate(q)) / float(q @ q)
    np.testing.assert_allclose(identity, [1.0, 0.0, 0.0, 0.0], atol=1e-12)


@PROPERTIES
@given(POSITIONS | st.tuples(finite(), finite(), finite()).map(np.array), SCALED_QUATERNIONS)
def test_pose_matrix_round_trip_gives_the_same_pose(position, q):
    matrix = g.pose_to_matrix(position, q)
    np.testing.assert_array_equal(matrix[3], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(matrix[:3, 3], position)
    np.testing.assert_array_equal(matrix[:3, :3], g.quaternion_to_matrix(q))
    back_position, back_q = g.matrix_to_pose(matrix)
    np.testing.assert_array_equal(back_position, position)
    assert back_q[0] >= 0
    assert sign_free_distance(back_q, q / np.linalg.norm(q)) < 1e-12


@PROPERTIES
@given(POSITIONS, SCALED_QUATERNIONS)
def test_inverted_pose_composes_to_the_identity(position, q):
    matrix = g.pose_to_matrix(position, q)
    inverse = g.invert_pose_matrix(matrix)
    np.testing.assert_allclose(inverse @ matrix, np.eye(4), atol=1e-10)
    np.testing.assert_allclose(matrix @ inverse, np.eye(4), atol=1e-10)
    np.testing.assert_allclose(inverse, np.linalg.inv(matrix), atol=1e-10)
    np.testing.assert_allclose(g.invert_pose_matrix(inverse), matrix, atol=1e-10)
    np.testing.assert_array_equal(inverse[3], [0.0, 0.0, 0.0, 1.0])


@PROPERTIES
@given(SCALED_QUATERNIONS, SCALED_QUATERNIONS)
def test_orientation_error_is_symmetric_sign_blind_and_zero_for_one_rotation(a, b):
    error = float(g.orientation_error_deg(a, b))
    assert 0.0 <= error <= 180.0
    assert math.isclose(error, float(g.orientation_error_deg(b, a)), rel_tol=1e-12, abs_tol=1e-12)
    assert math.isclose(error, float(g.orientation_error_deg(a, -b)), rel_tol=1e-12, abs_tol=1e-12)
    assert float(g.orientation_error_deg(a, -a)) < 1e-9
    assert float(g.orientation_error_deg(a, 3.0 * a)) < 1e-9


@PROPERTIES
@given(GENERAL_QUATERNIONS, GENERAL_QUATERNIONS)
def test_orientation_error_is_the_angle_of_the_relative_rotation_matrix(a, b):
    relative = g.quaternion_to_matrix(a).T @ g.quaternion_to_matrix(b)
    angle = math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(relative) - 1.0) / 2.0))))
    assume(1.0 < angle < 179.0)  # acos of the trace is well conditioned here
    assert abs(float(g.orientation_error_deg(a, b)) - angle) < 1e-7


@PROPERTIES
@given(
    UNIT_QUATERNIONS,
    AXES,
    st.one_of(finite(1e-9, 1e-3), finite(math.pi - 1e-3, math.pi)),
)
def test_orientation_error_is_accurate_near_0_and_180_degrees(q, axis, angle):
    turned = g.quaternion_multiply(q, rotation_quaternion(axis, angle))
    expected = math.degrees(angle)
    assert abs(float(g.orientation_error_deg(q, turned)) - expected) < 1e-9 + 1e-6 * expected


# ---------------------------------------------------------------------------------------------
# the labels CSV


@st.composite
def label_tables(draw, max_rows=8, names=NAME):
    """A ``Labels`` table of any finite positions and non-unit quaternions (the reader's norms)."""
    count = draw(st.integers(1, max_rows))
    rows = st.tuples(
        names,
        st.sampled_from(SPLITS),
        names | st.just(""),
        names,
        st.tuples(finite(), finite(), finite()),
        SCALED_QUATERNIONS,
    )
    drawn = draw(st.lists(rows, min_size=count, max_size=count))
    return Labels(
        [r[0] for r in drawn],
        [r[1] for r in drawn],
        [r[2] for r in drawn],
        [r[3] for r in drawn],
        np.array([r[4] for r in drawn]),
        np.array([r[5] for r in drawn]),
        "drawn",
    )


def assert_same_table(back: Labels, labels: Labels):
    assert len(back) == len(labels)
    assert back.scene == labels.scene and back.split == labels.split
    assert back.seq == labels.seq and back.img_path == labels.img_path
    np.testing.assert_array_equal(back.position, labels.position)
    raw_norm = np.linalg.norm(labels.orientation, axis=1)
    np.testing.assert_allclose(back.quaternion_norm, raw_norm, rtol=1e-15)
    np.testing.assert_allclose(back.orientation, labels.orientation / raw_norm[:, None], rtol=0, atol=1e-15)


@FILES
@given(label_tables())
def test_written_labels_read_back_the_same_rows(labels):
    with tempfile.TemporaryDirectory() as folder:
        path = write_labels(labels, Path(folder) / "labels.csv")
        back = read_labels(path, outliers="keep")
    assert_same_table(back, labels)
    assert back.line_numbers.tolist() == list(range(2, len(labels) + 2))
    assert back.source == str(path)


@FILES
@given(label_tables(max_rows=3), finite(1e150, 1e300))
def test_huge_but_finite_quaternions_read_back_as_unit_quaternions(labels, scale):
    with tempfile.TemporaryDirectory() as folder:
        huge = Labels(
            labels.scene, labels.split, labels.seq, labels.img_path, labels.position, labels.orientation * scale, "huge"
        )
        back = read_labels(write_labels(huge, Path(folder) / "labels.csv"), outliers="keep")
    np.testing.assert_allclose(back.quaternion_norm, np.linalg.norm(labels.orientation, axis=1) * scale, rtol=1e-12)
    unit = labels.orientation / np.linalg.norm(labels.orientation, axis=1, keepdims=True)
    np.testing.assert_allclose(back.orientation, unit, rtol=0, atol=1e-12)  # not zeros


@FILES
@given(label_tables(max_rows=3))
def test_a_byte_order_mark_changes_nothing_in_a_labels_file(labels):
    with tempfile.TemporaryDirectory() as folder:
        path = write_labels(labels, Path(folder) / "labels.csv")
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())  # as Excel's "CSV UTF-8" saves it
        back = read_labels(path, outliers="keep")
    assert_same_table(back, labels)


@FILES
@given(st.integers(1, 3), st.sampled_from(["x", "nan", "1..2", "inf"]))
def test_line_numbers_are_file_lines_after_a_quoted_field_with_line_breaks(breaks, bad):
    """A quoted field may hold line breaks: the rows after it are still named by their file line."""
    seq = "\n".join(["s"] * (breaks + 1))
    rows = [",".join(COLUMNS), f'a,train,"{seq}",a/1.png,0,0,0,1,0,0,0', f"a,train,s,a/2.png,0,0,{bad},1,0,0,0"]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "labels.csv"
        path.write_text("\n".join(rows) + "\n", encoding="utf-8")
        with pytest.raises(C2FError) as error:
            read_labels(path, outliers="keep")
    assert_names_line(str(error.value), path, 3 + breaks)
    assert "field 't3'" in str(error.value)


@FILES
@given(label_tables(max_rows=3), st.sampled_from(["scene", "seq", "img_path"]), st.sampled_from(["\n", "\r", "\r\n"]))
def test_a_line_break_in_a_name_is_refused_when_writing(labels, name, mark):
    getattr(labels, name)[0] = "x" + mark + "y"
    with tempfile.TemporaryDirectory() as folder, pytest.raises(C2FError, match=f"field '{name}': a line break"):
        write_labels(labels, Path(folder) / "labels.csv")


@FILES
@given(
    label_tables(),
    st.permutations(COLUMNS + ("note",)),
    blank_runs(9),
    st.sampled_from(["\n", "\r\n"]),
    st.lists(BLANK, min_size=7, max_size=7),
)
def test_labels_columns_are_found_by_name_and_blank_lines_keep_line_numbers(labels, header, blanks, newline, pads):
    """Columns in any order, an extra column, spaces around numbers, blank lines, CRLF: same table."""
    lines = [",".join(header)]
    for i in range(len(labels)):
        cells = dict(
            zip(COLUMNS[:4], (labels.scene[i], labels.split[i], labels.seq[i], labels.img_path[i]), strict=True)
        )
        padded = [f"{pad}{text}{pad}" for text, pad in zip(numbers_text(labels.poses[i]), pads, strict=False)]
        cells.update(zip(NUMBER_COLUMNS, padded, strict=True))
        cells["note"] = "extra, ignored"
        lines.append(csv_line([cells[name] for name in header]))
    text, numbers = lay_out(lines, [[]] + blanks, newline)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "labels.csv"
        path.write_text(text, encoding="utf-8", newline="")
        back = read_labels(path)  # fewer than OUTLIER_MIN_ROWS rows: the outlier check passes
    assert_same_table(back, labels)
    assert back.line_numbers.tolist() == numbers[1:]


def csv_line(cells) -> str:
    """One CSV line as the csv module quotes it (commas and quotes inside a cell)."""
    out = io.StringIO()
    csv.writer(out, lineterminator="").writerow(cells)
    return out.getvalue()


SIMPLE_NAME = st.text("abcxyz019_-/.", min_size=1, max_size=6)


@st.composite
def corrupt_label_rows(draw):
    """``(valid rows as cell lists, index of the corrupted row, corrupted cells, expected text)``."""
    labels = draw(label_tables(max_rows=6, names=SIMPLE_NAME))
    rows = [
        [labels.scene[i], labels.split[i], labels.seq[i], labels.img_path[i], *numbers_text(labels.poses[i])]
        for i in range(len(labels))
    ]
    index = draw(st.integers(0, len(rows) - 1))
    cells = list(rows[index])
    kind = draw(st.sampled_from(["not a number", "not finite", "zero q", "fields", "split", "empty"]))
    if kind in ("not a number", "not finite"):
        name = draw(st.sampled_from(NUMBER_COLUMNS))
        cells[COLUMNS.index(name)] = draw(NOT_NUMBERS if kind == "not a number" else NOT_FINITE)
        expected = f"field '{name}': '{cells[COLUMNS.index(name)].strip()}' is {kind}"
    elif kind == "zero q":
        cells[7:] = draw(st.lists(st.sampled_from(["0", "-0.0", "0e0", "1e-9", "-2e-9"]), min_size=4, max_size=4))
        expected = "fields 'q1'..'q4': zero-norm quaternion"
    elif kind == "fields":
        count = draw(st.integers(1, 14).filter(lambda n: n != len(COLUMNS)))
        cells = (cells + ["0"] * 4)[:count]
        expected = f"{count} fields, the header has {len(COLUMNS)}"
    elif kind == "split":
        cells[1] = draw(NAME.filter(lambda s: s not in SPLITS))
        expected = "field 'split': unknown split"
    else:
        name = draw(st.sampled_from(["scene", "img_path"]))
        cells[COLUMNS.index(name)] = draw(BLANK)
        expected = f"field '{name}': empty"
    return rows, index, cells, expected


@FILES
@given(corrupt_label_rows(), blank_runs(7))
def test_a_corrupt_labels_row_is_an_error_naming_the_file_and_its_line(corruption, blanks):
    rows, index, cells, expected = corruption
    lines = [",".join(COLUMNS)] + [csv_line(cells if i == index else row) for i, row in enumerate(rows)]
    text, numbers = lay_out(lines, [[]] + blanks)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "labels.csv"
        path.write_text(text, encoding="utf-8")
        try:
            read_labels(path)
        except C2FError as error:
            message = str(error)
        else:
            raise AssertionError(f"no error for {cells}")
    assert_names_line(message, path, numbers[index + 1])
    assert expected in message, message


@FILES
@given(st.sampled_from(COLUMNS), label_tables(max_rows=3, names=SIMPLE_NAME))
def test_a_missing_labels_column_is_named_on_line_1(missing, labels):
    keep = [i for i, name in enumerate(COLUMNS) if name != missing]
    rows = [
        [labels.scene[i], labels.split[i], labels.seq[i], labels.img_path[i], *numbers_text(labels.poses[i])]
        for i in range(len(labels))
    ]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "labels.csv"
        lines = [",".join(COLUMNS[i] for i in keep)] + [csv_line([row[i] for i in keep]) for row in rows]
        path.write_text("\n".join(lines) + "\n")
        try:
            read_labels(path)
        except C2FError as error:
            message = str(error)
        else:
            raise AssertionError(f"no error without column {missing}")
    assert_names_line(message, path, 1)
    assert f"missing column(s) {missing};" in message


@FILES
@given(st.lists(BLANK, max_size=3), st.booleans())
def test_a_labels_file_without_rows_is_an_error_naming_the_file(blanks, header):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "labels.csv"
        path.write_text("\n".join(([",".join(COLUMNS)] if header else []) + blanks))
        try:
            read_labels(path)
        except C2FError as error:
            message = str(error)
        else:
            raise AssertionError("no error for a file without rows")
    assert message.startswith(f"{path}")
    if header:
        assert "no rows after the header" in message
    else:  # an empty file, or one whose first line (the header) holds no column names
        assert "labels file is empty" in message or f"{path}, line 1: missing column(s) scene" in message


# ---------------------------------------------------------------------------------------------
# raw 7-Scenes


def seven_scenes_number(value: float) -> str:
    """7-Scenes' own format: 7 decimals and a 3-digit exponent (``9.9935108e-001``)."""
    mantissa, exponent = f"{value:.7e}".split("e")
    return f"{mantissa}e{int(exponent):+04d}"


def pose_text(matrix, separator="\t", trailing="\t") -> str:
    return "".join(separator.join(seven_scenes_number(v) for v in row) + trailing + "\n" for row in matrix)


SEPARATORS = st.sampled_from([" ", "\t", "  ", " \t"])


@FILES
@given(
    st.lists(st.tuples(finite(), st.booleans()), min_size=16, max_size=16),
    SEPARATORS,
    st.sampled_from(["", " ", "\t"]),
    blank_runs(5),
    st.sampled_from(["\n", "\r\n"]),
    st.booleans(),
)
def test_pose_file_reads_back_the_written_numbers(values, separator, trailing, blanks, newline, bom):
    texts = [repr(v) if short else seven_scenes_number(v) for v, short in values]
    lines = [separator.join(texts[4 * r : 4 * r + 4]) + trailing for r in range(4)]
    text, _ = lay_out(lines, blanks, newline)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "frame-000000.pose.txt"
        path.write_text(("\ufeff" if bom else "") + text, encoding="utf-8", newline="")
        matrix = sevenscenes.read_pose_file(path)
    np.testing.assert_array_equal(matrix, np.array([float(t) for t in texts]).reshape(4, 4))


@st.composite
def corrupt_pose_files(draw):
    """``(lines of numbers, expected row whose line is named or None, expected text)``."""
    rows = [[seven_scenes_number(draw(finite(-10, 10))) for _ in range(4)] for _ in range(4)]
    kind = draw(st.sampled_from(["not a number", "not finite", "values", "extra line", "few lines"]))
    row, column = draw(st.integers(0, 3)), draw(st.integers(0, 3))
    if kind in ("not a number", "not finite"):
        rows[row][column] = draw(NOT_NUMBERS.filter(lambda s: s != "") if kind == "not a number" else NOT_FINITE)
        return rows, row, f"value {column + 1}: '{rows[row][column]}' is {kind}"
    if kind == "values":
        count = draw(st.integers(1, 8).filter(lambda n: n != 4))
        rows[row] = (rows[row] * 2)[:count]
        return rows, row, f"{count} values, expected 4"
    if kind == "extra line":
        return rows + [["0", "0", "0", "1"]], 4, "more than 4 lines of numbers"
    count = draw(st.integers(0, 3))
    return rows[:count], None, f"{count} lines of numbers, expected 4"


@FILES
@given(corrupt_pose_files(), SEPARATORS, blank_runs(6))
def test_a_corrupt_pose_file_is_an_error_naming_the_file_and_its_line(corruption, separator, blanks):
    rows, row, expected = corruption
    text, numbers = lay_out([separator.join(r) for r in rows], blanks)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "frame-000007.pose.txt"
        path.write_text(text)
        try:
            sevenscenes.read_pose_file(path)
        except C2FError as error:
            message = str(error)
        else:
            raise AssertionError(f"no error for {rows}")
    if row is None:
        assert message.startswith(f"{path}: ")
    else:
        assert_names_line(message, path, numbers[row])
    assert expected in message, message


SPELLINGS = st.sampled_from(
    ["sequence{}", "Sequence{}", "SEQUENCE{}", "sequence {}", "sequence{:02d}", "sequence{:03d}"]
)


@FILES
@given(
    st.lists(st.tuples(st.integers(0, 999), SPELLINGS, BLANK, BLANK), max_size=8, unique_by=lambda t: t[0]),
    blank_runs(9),
    st.sampled_from(["\n", "\r\n"]),
)
def test_split_file_reads_back_every_listed_sequence_and_its_line(listed, blanks, newline):
    lines = [before + spelling.format(number) + after for number, spelling, before, after in listed]
    text, numbers = lay_out(lines, blanks, newline)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "TrainSplit.txt"
        path.write_text(text, newline="")
        read = sevenscenes.read_split_file(path)
    assert list(read.items()) == [(number, line) for (number, *_), line in zip(listed, numbers, strict=True)]


@FILES
@given(
    st.lists(st.integers(0, 99), min_size=1, max_size=6, unique=True),
    st.sampled_from(["seq-03", "sequence", "sequences1", "sequence1a", "1", "seq3", "sequence-1", "sequence 1 2"]),
    st.data(),
    blank_runs(8),
)
def test_a_bad_split_line_is_an_error_naming_its_line(numbers, bad, data, blanks):
    lines = [f"sequence{n}" for n in numbers]
    position = data.draw(st.integers(0, len(lines)))
    lines.insert(position, bad)
    text, line_numbers = lay_out(lines, blanks)
    message = split_file_error(text, lines)
    assert_names_line(message, "TestSplit.txt", line_numbers[position])
    assert f"'{bad}' is not a sequence name" in message, message


@FILES
@given(st.lists(st.integers(0, 99), min_size=1, max_size=6, unique=True), SPELLINGS, st.data(), blank_runs(8))
def test_a_repeated_split_line_is_an_error_naming_both_lines(numbers, spelling, data, blanks):
    lines = [f"sequence{n}" for n in numbers]
    first = data.draw(st.integers(0, len(lines) - 1))
    position = data.draw(st.integers(first + 1, len(lines)))
    lines.insert(position, spelling.format(numbers[first]))  # the same number, maybe spelled differently
    text, line_numbers = lay_out(lines, blanks)
    message = split_file_error(text, lines)
    assert_names_line(message, "TestSplit.txt", line_numbers[position])
    assert message.endswith(f": sequence{numbers[first]} is already listed on line {line_numbers[first]}"), message


def split_file_error(text: str, lines) -> str:
    """The message of the error reading ``text`` as a split file, with the path shortened to its name."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "TestSplit.txt"
        path.write_text(text)
        try:
            sevenscenes.read_split_file(path)
        except C2FError as error:
            message = str(error)
        else:
            raise AssertionError(f"no error for {lines}")
    assert message.startswith(f"{path}, line ")
    return message.replace(str(path), "TestSplit.txt")


@st.composite
def seven_scenes_trees(draw):
    """``{scene: {"train": [numbers], "test": [numbers], "frames": {number: [(frame, t, q)]}}}``."""
    scenes = draw(
        st.lists(st.sampled_from(["chess", "fire", "heads", "Office 2"]), min_size=1, max_size=2, unique=True)
    )
    tree = {}
    for scene in scenes:
        numbers = draw(st.lists(st.integers(0, 12), min_size=1, max_size=3, unique=True))
        in_test = draw(st.lists(st.booleans(), min_size=len(numbers), max_size=len(numbers)))
        frames = {
            n: [
                (frame, draw(POSITIONS), draw(UNIT_QUATERNIONS))
                for frame in draw(st.lists(st.integers(0, 999), min_size=1, max_size=3, unique=True))
            ]
            for n in numbers
        }
        tree[scene] = {
            "train": [n for n, t in zip(numbers, in_test, strict=True) if not t],
            "test": [n for n, t in zip(numbers, in_test, strict=True) if t],
            "frames": frames,
        }
    return tree


def write_seven_scenes(root: Path, tree) -> list[tuple]:
    """Writes the tree; returns the expected rows ``(scene, split, seq, img_path, t, q)`` in order."""
    expected = []
    for scene in sorted(tree):
        spec = tree[scene]
        (root / scene).mkdir()
        for split, name in (("train", "TrainSplit.txt"), ("test", "TestSplit.txt")):
            (root / scene / name).write_text("".join(f"sequence{n}\n" for n in spec[split]))
        for number in sorted(spec["frames"]):
            seq = f"seq-{number:02d}"
            (root / scene / seq).mkdir()
            split = "test" if number in spec["test"] else "train"
            for frame, position, q in sorted(spec["frames"][number], key=lambda f: f[0]):
                matrix = np.eye(4)
                matrix[:3, :3] = g.quaternion_to_matrix(q)
                matrix[:3, 3] = position
                (root / scene / seq / f"frame-{frame:06d}.pose.txt").write_text(pose_text(matrix))
                (root / scene / seq / f"frame-{frame:06d}.color.png").write_bytes(b"")
                expected.append((scene, split, seq, f"{scene}/{seq}/frame-{frame:06d}.color.png", position, q))
    return expected


@TREES
@given(seven_scenes_trees())
def test_prepare_7scenes_gives_one_row_per_pose_file_and_survives_the_csv(tree):
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        expected = write_seven_scenes(root, tree)
        labels = sevenscenes.prepare_7scenes(root)
        path = write_labels(labels, root / "labels.csv")
        back = read_labels(path)
    assert len(labels) == len(expected) == len(back)
    assert list(zip(labels.scene, labels.split, labels.seq, labels.img_path, strict=True)) == [e[:4] for e in expected]
    # the files hold 8 significant digits: positions and rotations agree to about 1e-7
    np.testing.assert_allclose(labels.position, [e[4] for e in expected], rtol=1e-7, atol=1e-9)
    assert np.all(g.orientation_error_deg(labels.orientation, np.array([e[5] for e in expected])) < 1e-4)
    assert np.all(labels.orientation[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(labels.orientation, axis=1), 1.0, atol=1e-15)
    assert_same_table(back, labels)


@FILES
@given(UNIT_QUATERNIONS, POSITIONS, st.tuples(*[finite(0.995, 1.005)] * 3))
def test_a_slightly_stretched_rotation_is_read_as_the_rotation_itself(q, position, stretch):
    """The nearest rotation to ``R·S`` (``S`` symmetric positive) is ``R``: the polar factor."""
    matrix = np.eye(4)
    matrix[:3, :3] = g.quaternion_to_matrix(q) @ np.diag(stretch)
    matrix[:3, 3] = position
    t, read_q = sevenscenes.pose_matrix_to_row(matrix, Path("frame-000000.pose.txt"))
    np.testing.assert_array_equal(t, position)
    assert read_q[0] >= 0
    assert sign_free_distance(read_q, q) < 1e-12


@TREES
@given(
    seven_scenes_trees(),
    st.integers(0, 100),
    st.sampled_from(["stretch", "reflection", "bottom row"]),
    finite(0.03, 0.5),
)
def test_a_pose_that_is_not_a_rotation_is_an_error_naming_its_file(tree, pick, kind, amount):
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        expected = write_seven_scenes(root, tree)
        scene, _, seq, img_path, position, q = expected[pick % len(expected)]
        pose_path = root / img_path.replace(".color.png", ".pose.txt")
        matrix = np.eye(4)
        matrix[:3, :3] = g.quaternion_to_matrix(q)
        matrix[:3, 3] = position
        if kind == "stretch":  # Frobenius distance amount·√3 > ROTATION_TOLERANCE
            matrix[:3, :3] *= 1.0 + amount
        elif kind == "reflection":
            matrix[:3, 0] *= -1.0
        else:
            matrix[3, :3] = amount
        pose_path.write_text(pose_text(matrix))
        try:
            sevenscenes.prepare_7scenes(root)
        except C2FError as error:
            message = str(error)
        else:
            raise AssertionError(f"no error for a {kind} in {pose_path}")
    where = {"stretch": "lines 1-3", "reflection": "lines 1-3", "bottom row": "line 4"}[kind]
    assert message.startswith(f"{pose_path}, {where}: "), message
    assert ("bottom row" if kind == "bottom row" else "determinant" if kind == "reflection" else "nearest") in message


# ---------------------------------------------------------------------------------------------
# raw Cambridge Landmarks

CAMBRIDGE_HEADER = ["Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]", ""]
FOLDER = st.text("abcdefgxyz_0123456789-.", min_size=1, max_size=8).filter(lambda s: s not in (".", ".."))
IMAGES = st.tuples(st.lists(FOLDER, min_size=1, max_size=2), FOLDER, st.sampled_from(["/", "\\"])).map(
    lambda parts: (parts[2].join(parts[0] + [parts[1] + ".png"]), "/".join(parts[0]), "/".join(parts[0] + [parts[1]]))
)  # (as written in the file, the expected seq, the expected path inside the scene without .png)
CAMBRIDGE_ROWS = st.tuples(IMAGES, st.tuples(finite(), finite(), finite()), SCALED_QUATERNIONS)


def cambridge_text(rows, separator=" ", blanks=None, newline="\n", pad=("", "")) -> tuple[str, list[int]]:
    lines = [pad[0] + separator.join([image[0], *numbers_text([*t, *q])]) + pad[1] for image, t, q in rows]
    text, numbers = lay_out(lines, blanks or [[]] * (len(rows) + 1), newline)
    return newline.join(CAMBRIDGE_HEADER) + newline + text, [n + len(CAMBRIDGE_HEADER) for n in numbers]


@FILES
@given(
    st.lists(CAMBRIDGE_ROWS, min_size=1, max_size=8),
    SEPARATORS,
    blank_runs(9),
    st.sampled_from(["\n", "\r\n"]),
    st.sampled_from(["train", "test"]),
    st.tuples(BLANK, BLANK),
)
def test_cambridge_split_file_reads_back_every_row_and_its_line(rows, separator, blanks, newline, split, pad):
    text, numbers = cambridge_text(rows, separator, blanks, newline, pad)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / cambridge.SPLIT_FILES[split]
        path.write_text(text, newline="")
        read = cambridge.read_split_file(path, "KingsCollege", split, check_images=False)
    assert len(read) == len(rows)
    for got, (image, t, q), line in zip(read, rows, numbers, strict=True):
        assert got[:4] == ("KingsCollege", split, image[1], f"KingsCollege/{image[2]}.png")
        np.testing.assert_array_equal(got[4], t)
        np.testing.assert_allclose(got[5], q / np.linalg.norm(q), rtol=0, atol=1e-15)
        assert got[6] == line


CAMBRIDGE_FIELDS = ("X", "Y", "Z", "W", "P", "Q", "R")


@st.composite
def corrupt_cambridge_rows(draw):
    """``(valid rows, index of the corrupted one, its fields, expected text, check images)``."""
    rows = draw(st.lists(CAMBRIDGE_ROWS, min_size=1, max_size=5, unique_by=lambda r: r[0][2]))
    index = draw(st.integers(0, len(rows) - 1))
    image, t, q = rows[index]
    fields = [image[0], *numbers_text([*t, *q])]
    kind = draw(st.sampled_from(["not a number", "not finite", "zero q", "fields", "image path", "missing image"]))
    if kind in ("not a number", "not finite"):
        column = draw(st.integers(1, 7))
        fields[column] = draw(NOT_NUMBERS.filter(lambda s: s != "") if kind == "not a number" else NOT_FINITE)
        return rows, index, fields, f"field '{CAMBRIDGE_FIELDS[column - 1]}': '{fields[column]}' is {kind}", False
    if kind == "zero q":
        fields[4:] = draw(st.lists(st.sampled_from(["0", "-0.0", "0e0", "1e-9", "-2e-9"]), min_size=4, max_size=4))
        return rows, index, fields, "fields 'W'..'R': zero-norm quaternion", False
    if kind == "fields":
        count = draw(st.integers(1, 12).filter(lambda n: n != 8))
        return rows, index, (fields + ["0"] * 4)[:count], f"{count} fields, expected 8", False
    if kind == "image path":
        folder = image[1].split("/")[0]
        fields[0] = draw(st.sampled_from(["{}.png", "/{}/x.png", "{}/", "\\{}\\x.png"])).format(folder)
        return rows, index, fields, "field 'ImageFile'", False
    return rows, index, fields, f"field 'ImageFile': image <folder>/{image[2]}.png not found", True


@FILES
@given(corrupt_cambridge_rows(), blank_runs(6))
def test_a_corrupt_cambridge_row_is_an_error_naming_the_file_and_its_line(corruption, blanks):
    rows, index, fields, expected, check_images = corruption
    text, numbers = cambridge_text(rows, " ", blanks)
    lines = text.split("\n")
    lines[numbers[index] - 1] = " ".join(fields)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "dataset_test.txt"
        path.write_text("\n".join(lines))
        for i, (image, _, _) in enumerate(rows):  # every image but the corrupted row's
            if i != index and check_images:
                (Path(folder) / image[2]).parent.mkdir(parents=True, exist_ok=True)
                (Path(folder) / f"{image[2]}.png").write_bytes(b"")
        try:
            cambridge.read_split_file(path, "ShopFacade", "test", check_images=check_images)
        except C2FError as error:
            message = str(error)
        else:
            raise AssertionError(f"no error for {fields}")
    assert_names_line(message, path, numbers[index])
    assert expected.replace("<folder>", folder) in message, message


@FILES
@given(st.integers(0, 1), st.lists(CAMBRIDGE_ROWS, max_size=3), st.lists(BLANK, max_size=3))
def test_a_cambridge_file_without_its_header_is_an_error_naming_line_2(header_lines, rows, blanks):
    """A file that lacks the three header lines would lose its first rows to them: refused."""
    lines = CAMBRIDGE_HEADER[:header_lines] + cambridge_text(rows)[0].splitlines()[3:] + blanks
    message = cambridge_error("\n".join(lines))
    assert_names_line(message, "dataset_train.txt", 2)
    assert "expected the header 'ImageFile, Camera Position [X Y Z W P Q R]'" in message


@FILES
@given(st.lists(BLANK, max_size=4))
def test_a_cambridge_file_without_rows_is_an_error_naming_the_file(blanks):
    message = cambridge_error("\n".join(CAMBRIDGE_HEADER + blanks))
    assert message == "dataset_train.txt: no image rows after the 3 header lines"


def cambridge_error(text: str) -> str:
    """The message of the error reading ``text`` as a Cambridge split file, the path shortened to its name."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "dataset_train.txt"
        path.write_text(text)
        try:
            cambridge.read_split_file(path, "OldHospital", "train", check_images=False)
        except C2FError as error:
            message = str(error)
        else:
            raise AssertionError(f"no error for {text!r}")
    assert message.startswith(f"{path}")
    return message.replace(str(path), "dataset_train.txt")


@TREES
@given(
    st.dictionaries(
        st.sampled_from(["KingsCollege", "ShopFacade", "Street"]),
        st.tuples(
            st.lists(CAMBRIDGE_ROWS, min_size=1, max_size=4, unique_by=lambda r: r[0][2]),
            st.lists(CAMBRIDGE_ROWS, min_size=1, max_size=4, unique_by=lambda r: r[0][2]),
        ),
        min_size=1,
        max_size=2,
    )
)
def test_prepare_cambridge_keeps_every_row_in_file_order_and_survives_the_csv(scenes):
    expected = []
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        for scene in sorted(scenes):
            for split, rows in zip(("train", "test"), scenes[scene], strict=True):
                (root / scene).mkdir(exist_ok=True)
                (root / scene / cambridge.SPLIT_FILES[split]).write_text(cambridge_text(rows)[0])
                for image, t, q in rows:
                    (root / scene / image[2]).parent.mkdir(parents=True, exist_ok=True)
                    (root / scene / f"{image[2]}.png").write_bytes(b"")
                    expected.append((scene, split, image[1], f"{scene}/{image[2]}.png", t, q))
        labels = cambridge.prepare_cambridge(root)
        path = write_labels(labels, root / "labels.csv")
        back = read_labels(path)
    assert len(labels) == len(expected) == len(back)
    assert list(zip(labels.scene, labels.split, labels.seq, labels.img_path, strict=True)) == [e[:4] for e in expected]
    np.testing.assert_array_equal(labels.position, [e[4] for e in expected])
    raw = np.array([e[5] for e in expected])
    np.testing.assert_allclose(labels.orientation, raw / np.linalg.norm(raw, axis=1, keepdims=True), atol=1e-15)
    assert_same_table(back, labels)
