"""The labels table: the authors' CSV format, read with validation and written back.

One row per image::

    scene,split,seq,img_path,t1,t2,t3,q1,q2,q3,q4
    chess,train,seq-01,chess/seq-01/frame-000000.color.png,0.12,-0.5,0.9,0.98,0.01,0.2,-0.03

``img_path`` is relative to a data root given separately, ``t`` is the camera centre in world
coordinates and ``q = (q1, q2, q3, q4) = (w, x, y, z)`` the camera orientation (camera-to-world
for 7-Scenes; Cambridge copies its files' world-to-camera quaternion, as the authors do).

Every problem is reported with the file and the line (the header is line 1), when the file is
read: nothing is skipped. Quaternions are normalised on reading (Cambridge's are not unit);
their sign is kept, and the raw norms stay on the table (``quaternion_norm``).

A well-formed row can still hold a corrupt pose: the authors' GreatCourt training file has a
camera 3.4e9 m from its scene, which drags a one-cluster centroid thousands of km away. Reading
therefore checks every scene (all splits together) with a robust rule, :func:`find_pose_outliers`:
a row is an outlier when its distance to the scene's per-axis median position exceeds
``OUTLIER_FACTOR`` × the 90th percentile of those distances. The median and the percentile
ignore a few wild rows; on the authors' 26 per-scene files (and 2 all-scenes ones) the largest
legitimate ratio max/p90 is 1.6 (chess) and the corrupt row's is 6.8e7, so a factor of 10 leaves
wide margins both ways. Such
rows are an error by default; ``read_labels(..., outliers="drop")`` removes and records them.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from c2f.errors import C2FError
from c2f.geometry import quaternion_norm

COLUMNS = ("scene", "split", "seq", "img_path", "t1", "t2", "t3", "q1", "q2", "q3", "q4")
POSITION_COLUMNS = ("t1", "t2", "t3")
ORIENTATION_COLUMNS = ("q1", "q2", "q3", "q4")
SPLITS = ("train", "val", "test")
OUTLIER_POLICIES = ("error", "drop", "keep")

# The outlier rule (see the module docstring). FACTOR: 6× above the largest legitimate max/p90
# of the authors' files (1.6) and a unit slip (mm read as m, ×1000) is still caught. MIN_ROWS:
# with fewer rows a single wild row moves the 90th percentile itself (from 11 rows on it cannot),
# and a hand-made table of a few rows has no meaningful spread. MIN_DISTANCE: a floor for scenes
# whose positions (nearly) coincide, where p90 is 0 and any offset would exceed 10 × p90; a
# corrupt pose is far more than a metre off, a real scene spans at least that.
OUTLIER_FACTOR = 10.0
OUTLIER_PERCENTILE = 90
OUTLIER_MIN_ROWS = 20
OUTLIER_MIN_DISTANCE = 1.0  # metres


@dataclass(frozen=True)
class PoseOutlier:
    """A row whose position lies far outside its scene (see :func:`find_pose_outliers`)."""

    row: int  # 0-based, in the table that was checked
    line: int  # in the labels file
    scene: str
    img_path: str
    distance: float  # metres to the scene's median position
    threshold: float  # metres

    def threshold_reason(self) -> str:
        """The threshold and where it comes from, for messages."""
        spread = f"{OUTLIER_FACTOR:g} × its {OUTLIER_PERCENTILE}th-percentile distance"
        if self.threshold > OUTLIER_MIN_DISTANCE:
            return f"{self.threshold:.1f} m = {spread}"
        return f"{self.threshold:.1f} m, the floor, as {spread} is less"


@dataclass
class Labels:
    """Columns of a labels file as arrays; ``line_numbers`` point back into ``source``.
    ``quaternion_norm``: the orientations' norms before normalisation (ones when not given);
    ``dropped_outliers``: rows removed on reading (``read_labels(..., outliers="drop")``)."""

    scene: list[str]
    split: list[str]
    seq: list[str]
    img_path: list[str]
    position: np.ndarray  # N×3, metres
    orientation: np.ndarray  # N×4, unit quaternions (w, x, y, z)
    source: str = "<labels>"
    line_numbers: np.ndarray = field(default=None)  # type: ignore[assignment]
    quaternion_norm: np.ndarray = field(default=None)  # type: ignore[assignment]
    dropped_outliers: list[PoseOutlier] = field(default_factory=list)

    def __post_init__(self):
        self.position = np.asarray(self.position, dtype=np.float64).reshape(-1, 3)
        self.orientation = np.asarray(self.orientation, dtype=np.float64).reshape(-1, 4)
        if self.line_numbers is None:
            self.line_numbers = np.arange(2, len(self.scene) + 2)
        self.line_numbers = np.asarray(self.line_numbers, dtype=np.int64)
        if self.quaternion_norm is None:
            self.quaternion_norm = np.ones(len(self.scene))
        self.quaternion_norm = np.asarray(self.quaternion_norm, dtype=np.float64).reshape(-1)
        self.dropped_outliers = list(self.dropped_outliers)
        lengths = {
            len(self.scene),
            len(self.split),
            len(self.seq),
            len(self.img_path),
            len(self.position),
            len(self.orientation),
            len(self.line_numbers),
            len(self.quaternion_norm),
        }
        if len(lengths) != 1:
            raise ValueError(f"label columns differ in length: {sorted(lengths)}")

    def __len__(self) -> int:
        return len(self.scene)

    @property
    def scene_names(self) -> list[str]:
        """Sorted unique scene names: scene index i is ``scene_names[i]``, as in the authors' code."""
        return sorted(set(self.scene))

    @property
    def raw_orientation(self) -> np.ndarray:
        """N×4 quaternions as the file wrote them (before normalisation): the authors' k-means
        clusters these (:func:`c2f.clustering.fit_centroids` with ``clustering="authors"``)."""
        return self.orientation * self.quaternion_norm[:, None]

    @property
    def poses(self) -> np.ndarray:
        """N×7 ``[t, q]``."""
        return np.concatenate([self.position, self.orientation], axis=1)

    def where(self, row: int) -> str:
        """``"file, line N"`` for row ``row`` (0-based), for error messages."""
        return f"{self.source}, line {int(self.line_numbers[row])}"

    def scene_ids(self, scene_names: list[str] | None = None) -> np.ndarray:
        """Scene index of every row under ``scene_names`` (default: this table's own, sorted)."""
        names = self.scene_names if scene_names is None else list(scene_names)
        index = {name: i for i, name in enumerate(names)}
        ids = np.empty(len(self), dtype=np.int64)
        for row, scene in enumerate(self.scene):
            if scene not in index:
                raise C2FError(f"{self.where(row)}: scene '{scene}' is not one of the model's scenes {names}")
            ids[row] = index[scene]
        return ids

    def subset(self, rows) -> Labels:
        """The rows selected by a boolean mask or an index array, in that order. The rows dropped
        on reading stay recorded: they are still missing from the subset."""
        rows = np.asarray(rows)
        if rows.dtype == bool:
            rows = np.nonzero(rows)[0]
        pick = lambda column: [column[i] for i in rows]  # noqa: E731
        return Labels(
            pick(self.scene),
            pick(self.split),
            pick(self.seq),
            pick(self.img_path),
            self.position[rows],
            self.orientation[rows],
            self.source,
            self.line_numbers[rows],
            self.quaternion_norm[rows],
            self.dropped_outliers,
        )

    def select(self, split: str | None = None, scenes=None) -> Labels:
        """Rows of one split and/or some scenes. A requested scene without rows is an error."""
        mask = np.ones(len(self), dtype=bool)
        if split is not None:
            if split not in SPLITS:
                raise C2FError(f"unknown split '{split}': expected one of {', '.join(SPLITS)}")
            mask &= np.array([s == split for s in self.split], dtype=bool)
        if scenes is not None:
            scenes = list(scenes)
            wanted = set(scenes)
            mask &= np.array([s in wanted for s in self.scene], dtype=bool)
            present = {self.scene[i] for i in np.nonzero(mask)[0]}
            empty = [s for s in scenes if s not in present]
            if empty:
                what = f" in split '{split}'" if split else ""
                raise C2FError(f"{self.source}: no rows for scene(s) {', '.join(empty)}{what}")
        return self.subset(mask)

    @staticmethod
    def concatenate(tables: list[Labels], source: str = "<labels>") -> Labels:
        return Labels(
            [s for t in tables for s in t.scene],
            [s for t in tables for s in t.split],
            [s for t in tables for s in t.seq],
            [s for t in tables for s in t.img_path],
            np.concatenate([t.position for t in tables]) if tables else np.zeros((0, 3)),
            np.concatenate([t.orientation for t in tables]) if tables else np.zeros((0, 4)),
            source,
            np.concatenate([t.line_numbers for t in tables]) if tables else np.zeros(0, np.int64),
            np.concatenate([t.quaternion_norm for t in tables]) if tables else np.zeros(0),
            [outlier for t in tables for outlier in t.dropped_outliers],
        )


def find_pose_outliers(labels: Labels) -> list[PoseOutlier]:
    """Rows whose position is more than ``OUTLIER_FACTOR`` × the scene's 90th-percentile distance
    (and more than ``OUTLIER_MIN_DISTANCE``) from the scene's per-axis median position, every
    split of a scene together; scenes with fewer than ``OUTLIER_MIN_ROWS`` rows are not checked.
    The rule finds isolated corrupt rows: it cannot see more than a tenth of a scene gone wrong."""
    outliers = []
    scenes = np.array(labels.scene, dtype=object)
    for name in labels.scene_names:
        rows = np.nonzero(scenes == name)[0]
        if len(rows) < OUTLIER_MIN_ROWS:
            continue
        distance = np.linalg.norm(labels.position[rows] - np.median(labels.position[rows], axis=0), axis=1)
        threshold = max(OUTLIER_FACTOR * float(np.percentile(distance, OUTLIER_PERCENTILE)), OUTLIER_MIN_DISTANCE)
        for row, d in zip(rows, distance, strict=True):
            if d > threshold:
                outliers.append(
                    PoseOutlier(
                        int(row), int(labels.line_numbers[row]), name, labels.img_path[row], float(d), threshold
                    )
                )
    return sorted(outliers, key=lambda outlier: outlier.row)


def _metres(value: float) -> str:
    return f"{value:.1f}" if value < 1e5 else f"{value:.2g}"


def describe_outliers(source: str, outliers: list[PoseOutlier], shown: int = 3) -> str:
    """The error for pose outliers in ``source``: the row itself when there is one, else the
    first ``shown`` rows and the count."""
    fix = "drop such rows (--drop-outliers)"
    if len(outliers) == 1:
        o = outliers[0]
        return (
            f"{source}, line {o.line}: pose of {o.img_path} is {_metres(o.distance)} m from the median "
            f"position of scene '{o.scene}' (threshold {o.threshold_reason()}); fix the row or {fix}"
        )
    listed = "; ".join(
        f"line {o.line}: {o.img_path} {_metres(o.distance)} m from the median of scene "
        f"'{o.scene}' (threshold {o.threshold_reason()})"
        for o in outliers[:shown]
    )
    more = f"; and {len(outliers) - shown} more" if len(outliers) > shown else ""
    return f"{source}: {len(outliers)} poses far outside their scene: {listed}{more}; fix the rows or {fix}"


def describe_dropped(labels: Labels, shown: int = 5) -> str:
    """One paragraph on the rows dropped on reading (empty when none were)."""
    dropped = labels.dropped_outliers
    if not dropped:
        return ""
    listed = ", ".join(f"line {o.line} ({o.scene}, {o.img_path}, {_metres(o.distance)} m)" for o in dropped[:shown])
    more = f" and {len(dropped) - shown} more" if len(dropped) > shown else ""
    return (
        f"{labels.source}: dropped {len(dropped)} row(s) far outside their scene "
        f"(distance to the scene's median position): {listed}{more}"
    )


def read_labels(path, split: str | None = None, scenes=None, outliers: str = "error") -> Labels:
    """Read and validate a labels CSV; optionally keep one split and some scenes.

    Raises :class:`C2FError` naming the file, line and field for: a missing file, a missing
    column, a short row, a non-numeric / NaN / infinite number, a zero-norm quaternion, an
    unknown split, an empty scene name or image path, and a requested scene without rows.

    ``outliers`` (the check of :func:`find_pose_outliers`, on the whole file before any
    selection): ``"error"`` raises a :class:`C2FError` naming the rows, ``"drop"`` removes them
    and records them in ``dropped_outliers``, ``"keep"`` does not check.
    """
    if outliers not in OUTLIER_POLICIES:
        raise ValueError(f"outliers={outliers!r}: expected one of {', '.join(OUTLIER_POLICIES)}")
    path = Path(path)
    column_index, rows = _csv_rows(path)
    text, numbers, line_numbers = [], [], []
    for line, row in rows:
        cell = {name: row[i].strip() for name, i in column_index.items()}
        numbers.append(_checked_row(cell, f"{path}, line {line}"))
        text.append(cell)
        line_numbers.append(line)
    if not text:
        raise C2FError(f"{path}: no rows after the header")
    numbers = np.array(numbers, dtype=np.float64).reshape(-1, 7)
    norm = quaternion_norm(numbers[:, 3:])
    labels = Labels(
        *([cell[name] for cell in text] for name in ("scene", "split", "seq", "img_path")),
        numbers[:, :3],
        numbers[:, 3:] / norm[:, None],
        str(path),
        np.array(line_numbers, dtype=np.int64),
        norm,
    )
    labels = _apply_outlier_policy(labels, outliers)
    if split is not None or scenes is not None:
        labels = labels.select(split=split, scenes=scenes)
    return labels


def _csv_rows(path: Path) -> tuple[dict, list]:
    """``({column: index}, [(line, fields), ...])`` of a labels file, blank lines left out."""
    if not path.is_file():
        raise C2FError(f"{path}: labels file not found")
    try:
        # utf-8-sig: a byte-order mark (Excel's "CSV UTF-8") is not part of the first column's name
        with open(path, newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            rows, lines, last = [], [], 0
            for row in reader:
                rows.append(row)
                lines.append(last + 1)  # a record's first file line: a quoted field may span lines
                last = reader.line_num
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise C2FError(f"{path}: cannot read labels file ({error})") from None
    if not rows:
        raise C2FError(f"{path}: labels file is empty (expected the header {','.join(COLUMNS)})")
    header = [name.strip() for name in rows[0]]
    missing = [name for name in COLUMNS if name not in header]
    if missing:
        raise C2FError(
            f"{path}, line 1: missing column(s) {', '.join(missing)}; the header must contain {','.join(COLUMNS)}"
        )
    kept = []
    for line, row in zip(lines[1:], rows[1:], strict=True):
        if not row or all(not cell.strip() for cell in row):
            continue  # blank lines carry no row (a trailing newline, say)
        if len(row) != len(header):
            raise C2FError(f"{path}, line {line}: {len(row)} fields, the header has {len(header)}")
        kept.append((line, row))
    return {name: header.index(name) for name in COLUMNS}, kept


def _checked_row(cell: dict, where: str) -> list[float]:
    """The 7 numbers of one row, after checking its fields (``where`` is "file, line N")."""
    for name in ("scene", "img_path"):
        if not cell[name]:
            raise C2FError(f"{where}, field '{name}': empty")
    if cell["split"] not in SPLITS:
        raise C2FError(f"{where}, field 'split': unknown split '{cell['split']}' (expected one of {', '.join(SPLITS)})")
    values = [parse_finite(cell[name], f"{where}, field '{name}'") for name in POSITION_COLUMNS + ORIENTATION_COLUMNS]
    if quaternion_norm(values[3:]) < 1e-8:
        raise C2FError(f"{where}, fields 'q1'..'q4': zero-norm quaternion")
    return values


def _apply_outlier_policy(labels: Labels, outliers: str) -> Labels:
    if outliers == "keep":
        return labels
    found = find_pose_outliers(labels)
    if found and outliers == "error":
        raise C2FError(describe_outliers(labels.source, found))
    if not found:
        return labels
    keep = np.ones(len(labels), dtype=bool)
    keep[[outlier.row for outlier in found]] = False
    kept = labels.subset(keep)
    kept.dropped_outliers = found
    return kept


def format_scene_summary(labels: Labels) -> str:
    """A table, one line per scene: rows per split, the size of the bounding box of the positions
    along each axis, the range of the quaternion norms as written in the file, rows with w < 0."""
    lines = [
        f"{labels.source}: {len(labels)} rows, {len(labels.scene_names)} scene(s)",
        f"{'scene':<16}{'train':>7}{'val':>7}{'test':>7}   {'bounding box x × y × z (m)':<34}"
        f"{'raw |q| min..max':<18}{'w < 0':>6}",
    ]
    scenes = np.array(labels.scene, dtype=object)
    splits = np.array(labels.split, dtype=object)
    for name in labels.scene_names:
        rows = scenes == name
        counts = "".join(f"{int(np.sum(rows & (splits == split))):>7}" for split in SPLITS)
        extent = " × ".join(f"{v:.4g}" for v in np.ptp(labels.position[rows], axis=0))
        norm = labels.quaternion_norm[rows]
        lines.append(
            f"{name:<16}{counts}   {extent:<34}{f'{norm.min():.3f}..{norm.max():.3f}':<18}"
            f"{int(np.sum(labels.orientation[rows, 0] < 0)):>6}"
        )
    return "\n".join(lines)


def write_labels(labels: Labels, path) -> Path:
    """Write the authors' CSV. Numbers use Python's shortest round-trip form, so reading the
    file back gives the same floats and the same input always gives the same bytes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(COLUMNS)
        for i in range(len(labels)):
            for name in ("scene", "split", "seq", "img_path"):
                if any(mark in getattr(labels, name)[i] for mark in "\r\n"):
                    raise C2FError(f"{labels.where(i)}, field '{name}': a line break in a name cannot be written")
            writer.writerow(
                [labels.scene[i], labels.split[i], labels.seq[i], labels.img_path[i]]
                + [repr(float(v)) for v in labels.position[i]]
                + [repr(float(v)) for v in labels.orientation[i]]
            )
    return path


def check_images_exist(labels: Labels, data_root) -> None:
    """Raise one error listing every row whose image file is missing under ``data_root``."""
    root = Path(data_root)
    if not root.is_dir():
        raise C2FError(f"{root}: data root is not a folder")
    missing = [i for i, rel in enumerate(labels.img_path) if not (root / rel).is_file()]
    if missing:
        shown = "; ".join(f"{labels.where(i)}: {root / labels.img_path[i]}" for i in missing[:5])
        more = f" (and {len(missing) - 5} more)" if len(missing) > 5 else ""
        raise C2FError(f"{len(missing)} image(s) listed in {labels.source} are missing: {shown}{more}")


def scene_folders(root, marker: str, scenes=None, dataset: str = "data set", example: str = "scene") -> list[str]:
    """The scene folders of a raw data set: every subfolder of ``root`` holding ``marker``
    (sorted), or the requested ``scenes``. A missing root, no scene at all, or a requested
    scene that is not a folder is a :class:`C2FError`."""
    root = Path(root)
    if not root.is_dir():
        raise C2FError(f"{root}: {dataset} root is not a folder")
    if scenes is None:
        names = sorted(p.name for p in root.iterdir() if p.is_dir() and (p / marker).is_file())
        if not names:
            raise C2FError(f"{root}: no scene folders with a {marker} (expected e.g. {root / example / marker})")
        return names
    names = sorted(dict.fromkeys(scenes))
    missing = [name for name in names if not (root / name).is_dir()]
    if missing:
        raise C2FError(f"{root}: requested scene folder(s) not found: {', '.join(missing)}")
    return names


def read_text_lines(path, what: str = "file", needed: str = "") -> list[str]:
    """The lines of a text file of a raw data set; a missing or unreadable file is a
    :class:`C2FError` naming it (``what`` it is, and ``needed``: why it must be there)."""
    path = Path(path)
    if not path.is_file():
        raise C2FError(f"{path}: {what} not found" + (f" ({needed})" if needed else ""))
    try:
        return path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise C2FError(f"{path}: cannot read {what} ({error})") from None


def parse_finite(text: str, where: str) -> float:
    """``text`` as a finite float; otherwise a :class:`C2FError` that starts with ``where``
    (file, line and field) and quotes the text."""
    try:
        value = float(text)
    except ValueError:
        raise C2FError(f"{where}: '{text}' is not a number") from None
    if not math.isfinite(value):
        raise C2FError(f"{where}: '{text}' is not finite")
    return value
