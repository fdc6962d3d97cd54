"""Raw 7-Scenes layout → labels table (``python -m c2f prepare 7scenes ROOT --out LABELS.csv``).

The layout, as Microsoft distributes it (one zip per sequence, extracted in place)::

    ROOT/chess/TrainSplit.txt          lines such as "sequence1" (= seq-01)
    ROOT/chess/TestSplit.txt
    ROOT/chess/seq-01/frame-000000.color.png
    ROOT/chess/seq-01/frame-000000.pose.txt    4×4 camera-to-world matrix, 4 lines of 4 numbers
    ...

Each pose file becomes one row, in the authors' form (checked against their published CSVs)::

    scene=chess, split=train, seq=seq-01, img_path=chess/seq-01/frame-000000.color.png,
    t = the matrix's last column (the camera centre in world coordinates),
    q = the camera-to-world rotation as a unit quaternion (w, x, y, z) with w >= 0.

Rows are sorted by scene, then sequence number, then frame number.

**Rotation blocks that are not quite rotations.** The 3×3 blocks of 7-Scenes' pose files are
written with 7 significant digits from tracking computed in floats, so ``RᵀR`` is only close
to the identity. We replace each block by its nearest rotation (in the Frobenius
norm: ``U·diag(1, 1, det(UVᵀ))·Vᵀ`` from the SVD ``R = U·S·Vᵀ``) before converting it to a
quaternion, so the quaternion is the best rotation for the file's matrix rather than whatever
the conversion formula makes of a non-rotation. A block farther than
:data:`ROTATION_TOLERANCE` from every rotation, or a reflection (negative determinant), or a
bottom row other than ``0 0 0 1`` is not a camera pose and is an error.

Sequences listed in neither split file are ignored; a sequence in both is an error.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from c2f.data.labels import Labels, parse_finite, read_text_lines, scene_folders
from c2f.errors import C2FError
from c2f.geometry import matrix_to_quaternion, nearest_rotation

TRAIN_SPLIT_FILE = "TrainSplit.txt"
TEST_SPLIT_FILE = "TestSplit.txt"

#: Largest Frobenius distance from a pose file's 3×3 block to its nearest rotation that is
#: accepted as rounding (about 1° of shear or 2 % of scale); anything farther is an error.
ROTATION_TOLERANCE = 0.02
#: Largest deviation of a pose file's bottom row from ``0 0 0 1``.
BOTTOM_ROW_TOLERANCE = 1e-4

_SPLIT_LINE = re.compile(r"^sequence\s*(\d+)$", re.IGNORECASE)
_POSE_FILE = re.compile(r"^frame-(\d+)\.pose\.txt$")


def sequence_folder_name(number: int) -> str:
    """``3 → "seq-03"``: the folder of split-file line ``sequence3``, and the labels' ``seq`` value."""
    return f"seq-{number:02d}"


def read_split_file(path: Path) -> dict[int, int]:
    """Sequence numbers listed in a ``TrainSplit.txt`` / ``TestSplit.txt``: ``{number: line}``.

    Blank lines are skipped; anything else must read ``sequence<N>`` (case and surrounding
    spaces do not matter). Listing a sequence twice is an error, as it is probably a typo.
    """
    lines = read_text_lines(path, "split file", f"each 7-Scenes scene needs {TRAIN_SPLIT_FILE} and {TEST_SPLIT_FILE}")
    numbers: dict[int, int] = {}
    for line_number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text:
            continue
        match = _SPLIT_LINE.match(text)
        if match is None:
            raise C2FError(
                f"{path}, line {line_number}: '{text}' is not a sequence name (expected e.g. 'sequence1' for seq-01)"
            )
        number = int(match.group(1))
        if number in numbers:
            raise C2FError(f"{path}, line {line_number}: sequence{number} is already listed on line {numbers[number]}")
        numbers[number] = line_number
    return numbers


def read_pose_file(path: Path) -> np.ndarray:
    """The 4×4 matrix of a ``frame-XXXXXX.pose.txt``: four non-blank lines of four numbers."""
    lines = read_text_lines(path, "pose file")
    rows = []
    for line_number, line in enumerate(lines, start=1):
        fields = line.split()
        if not fields:
            continue
        if len(rows) == 4:
            raise C2FError(
                f"{path}, line {line_number}: more than 4 lines of numbers (a pose file holds one 4×4 matrix)"
            )
        if len(fields) != 4:
            raise C2FError(
                f"{path}, line {line_number}: {len(fields)} values, expected 4 (a pose file holds one 4×4 matrix)"
            )
        rows.append(
            [
                parse_finite(field, f"{path}, line {line_number}, value {column}")
                for column, field in enumerate(fields, start=1)
            ]
        )
    if len(rows) != 4:
        raise C2FError(f"{path}: {len(rows)} lines of numbers, expected 4 (a 4×4 matrix)")
    return np.array(rows, dtype=np.float64)


def pose_matrix_to_row(matrix: np.ndarray, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(t, q)`` of a camera-to-world matrix: camera centre and unit quaternion with ``w >= 0``."""
    bottom = matrix[3]
    if np.max(np.abs(bottom - [0.0, 0.0, 0.0, 1.0])) > BOTTOM_ROW_TOLERANCE:
        raise C2FError(
            f"{path}, line 4: bottom row {bottom.tolist()} is not 0 0 0 1, so this is not a rigid camera pose"
        )
    block = matrix[:3, :3]
    if np.linalg.det(block) <= 0:
        raise C2FError(
            f"{path}, lines 1-3: the 3×3 block has determinant {np.linalg.det(block):.4g}; a rotation has +1"
        )
    rotation, distance = nearest_rotation(block)
    if distance > ROTATION_TOLERANCE:
        raise C2FError(
            f"{path}, lines 1-3: the 3×3 block is {distance:.4g} (Frobenius) from the "
            f"nearest rotation, more than the {ROTATION_TOLERANCE} allowed for rounding"
        )
    return matrix[:3, 3].copy(), matrix_to_quaternion(rotation)


def _scene_rows(root: Path, scene: str) -> list[tuple]:
    """``(scene, split, seq, img_path, t, q)`` of every frame of one scene, sorted by sequence and frame."""
    scene_dir = root / scene
    train = read_split_file(scene_dir / TRAIN_SPLIT_FILE)
    test = read_split_file(scene_dir / TEST_SPLIT_FILE)
    in_both = sorted(set(train) & set(test))
    if in_both:
        number = in_both[0]
        raise C2FError(
            f"{scene_dir / TRAIN_SPLIT_FILE}, line {train[number]} and "
            f"{scene_dir / TEST_SPLIT_FILE}, line {test[number]}: sequence{number} is "
            f"in both the training and the test split"
        )
    listed = [(number, "train", scene_dir / TRAIN_SPLIT_FILE, line) for number, line in train.items()]
    listed += [(number, "test", scene_dir / TEST_SPLIT_FILE, line) for number, line in test.items()]
    rows = []
    for number, split, split_file, line in sorted(listed):
        seq = sequence_folder_name(number)
        seq_dir = scene_dir / seq
        if not seq_dir.is_dir():
            archive = scene_dir / f"{seq}.zip"
            hint = f" ({archive.name} is there: extract it)" if archive.is_file() else ""
            raise C2FError(
                f"{split_file}, line {line}: sequence{number} is listed but the folder {seq_dir} does not exist{hint}"
            )
        frames = []
        for pose_path in seq_dir.iterdir():
            match = _POSE_FILE.match(pose_path.name)
            if match:
                frames.append((int(match.group(1)), pose_path))
        if not frames:
            raise C2FError(f"{split_file}, line {line}: sequence folder {seq_dir} holds no frame-XXXXXX.pose.txt files")
        for _, pose_path in sorted(frames):
            image_name = pose_path.name[: -len(".pose.txt")] + ".color.png"
            if not (seq_dir / image_name).is_file():
                raise C2FError(f"{pose_path}: no colour image {seq_dir / image_name} for this pose")
            position, orientation = pose_matrix_to_row(read_pose_file(pose_path), pose_path)
            rows.append((scene, split, seq, f"{scene}/{seq}/{image_name}", position, orientation))
    if not rows:
        raise C2FError(f"{scene_dir}: no frames (both {TRAIN_SPLIT_FILE} and {TEST_SPLIT_FILE} are empty)")
    return rows


def prepare_7scenes(root, scenes=None) -> Labels:
    """Labels of a raw 7-Scenes tree: every frame of every listed sequence, train and test.

    ``scenes`` (default: every subfolder with a ``TrainSplit.txt``, sorted) picks scenes by
    folder name; a requested scene that is not a folder is an error. ``img_path`` is relative
    to ``root``, so ``root`` is also the data root of the resulting table.
    """
    root = Path(root)
    names = scene_folders(root, TRAIN_SPLIT_FILE, scenes, "7-Scenes", "chess")
    rows = [row for name in names for row in _scene_rows(root, name)]
    return Labels(
        scene=[r[0] for r in rows],
        split=[r[1] for r in rows],
        seq=[r[2] for r in rows],
        img_path=[r[3] for r in rows],
        position=np.array([r[4] for r in rows]),
        orientation=np.array([r[5] for r in rows]),
        source=f"<7-Scenes labels prepared from {root}>",
    )
