"""Raw Cambridge Landmarks layout → labels table (``python -m c2f prepare cambridge ROOT --out LABELS.csv``).

The layout, as the dataset's authors distribute it::

    ROOT/KingsCollege/dataset_train.txt
    ROOT/KingsCollege/dataset_test.txt
    ROOT/KingsCollege/seq1/frame00001.png
    ...

Each ``dataset_*.txt`` starts with three header lines (a title,
``ImageFile, Camera Position [X Y Z W P Q R]``, a blank line), then one row per image::

    seq7/frame00039.png -13.182436 -18.442966 1.724784 0.678307 0.569025 -0.308146 0.348075

``X Y Z`` is the camera centre and ``W P Q R`` the file's quaternion (w, x, y, z; the
world-to-camera rotation). Each row becomes, in the authors' form (checked against their
published CSVs)::

    scene=KingsCollege, split=train, seq=seq7, img_path=KingsCollege/seq7/frame00039.png,
    t = (X, Y, Z), q = (W, P, Q, R) / |(W, P, Q, R)|

``seq`` is the image path's folder (``seq7``, or ``img_east`` for Street). Rows keep the
files' order (scenes sorted, training rows before test rows), as the authors' CSVs do.

Differences from the authors' labels, and why:

* Quaternions are normalised here (the authors copy them; Street's norms reach 2.0), so the
  written CSV holds unit quaternions. Their sign is the file's: almost all have ``w >= 0``, but
  not every one (Street's test row ``img/image2_002008.png`` has ``W = -0.000244``), and
  flipping it would not change the rotation.
* By default every listed image must exist under the scene folder (``check_images``): a labels
  table that points at missing files fails later, far from the cause.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from c2f.data.labels import Labels, parse_finite, read_text_lines, scene_folders
from c2f.errors import C2FError
from c2f.geometry import quaternion_norm

SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
HEADER_LINES = 3
FIELDS = ("ImageFile", "X", "Y", "Z", "W", "P", "Q", "R")
#: A quaternion shorter than this is treated as zero (it has no direction to normalise to).
MIN_QUATERNION_NORM = 1e-8


def read_split_file(path: Path, scene: str, split: str, check_images: bool = True) -> list[tuple]:
    """``(scene, split, seq, img_path, t, q, line)`` of every row of one ``dataset_*.txt``.

    The second header line must mention ``ImageFile`` (a file without the three header lines
    would otherwise silently lose its first rows). Blank lines after the header are skipped.
    """
    lines = read_text_lines(
        path, "file", f"each Cambridge scene needs {SPLIT_FILES['train']} and {SPLIT_FILES['test']}"
    )
    if len(lines) < 2 or "imagefile" not in lines[1].lower():
        raise C2FError(
            f"{path}, line 2: expected the header 'ImageFile, Camera Position "
            f"[X Y Z W P Q R]' (the file must start with {HEADER_LINES} header lines)"
        )
    rows = []
    for line_number, line in enumerate(lines[HEADER_LINES:], start=HEADER_LINES + 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != len(FIELDS):
            raise C2FError(
                f"{path}, line {line_number}: {len(fields)} fields, expected {len(FIELDS)} ({' '.join(FIELDS)})"
            )
        image = fields[0].replace("\\", "/")
        if "/" not in image.strip("/") or image.startswith("/"):
            raise C2FError(
                f"{path}, line {line_number}, field 'ImageFile': '{fields[0]}' is not "
                f"a relative path of the form <sequence folder>/<image>"
            )
        values = [
            parse_finite(text, f"{path}, line {line_number}, field '{name}'")
            for name, text in zip(FIELDS[1:], fields[1:], strict=True)
        ]
        quaternion = np.array(values[3:])
        norm = float(quaternion_norm(quaternion))
        if norm < MIN_QUATERNION_NORM:
            raise C2FError(f"{path}, line {line_number}, fields 'W'..'R': zero-norm quaternion")
        if check_images and not (path.parent / image).is_file():
            raise C2FError(f"{path}, line {line_number}, field 'ImageFile': image {path.parent / image} not found")
        seq = image.rsplit("/", 1)[0]
        rows.append((scene, split, seq, f"{scene}/{image}", np.array(values[:3]), quaternion / norm, line_number))
    if not rows:
        raise C2FError(f"{path}: no image rows after the {HEADER_LINES} header lines")
    return rows


def prepare_cambridge(root, scenes=None, check_images: bool = True) -> Labels:
    """Labels of a raw Cambridge Landmarks tree: both splits of every scene.

    ``scenes`` (default: every subfolder with a ``dataset_train.txt``, sorted) picks scenes by
    folder name; a requested scene that is not a folder is an error. ``img_path`` is relative
    to ``root``, so ``root`` is also the data root of the resulting table.
    """
    root = Path(root)
    names = scene_folders(root, SPLIT_FILES["train"], scenes, "Cambridge", "KingsCollege")
    rows = [
        row
        for name in names
        for split, file_name in SPLIT_FILES.items()
        for row in read_split_file(root / name / file_name, name, split, check_images)
    ]
    return Labels(
        scene=[r[0] for r in rows],
        split=[r[1] for r in rows],
        seq=[r[2] for r in rows],
        img_path=[r[3] for r in rows],
        position=np.array([r[4] for r in rows]),
        orientation=np.array([r[5] for r in rows]),
        source=f"<Cambridge labels prepared from {root}>",
    )
