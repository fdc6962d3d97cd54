"""COLMAP reconstructions → labels table (``python -m c2f prepare colmap MODEL_DIR --images IMAGES_DIR --scene NAME``).

A COLMAP model is a folder holding ``cameras``, ``images`` and ``points3D`` (newer COLMAP versions
add ``rigs`` and ``frames``), all ``.bin`` or all ``.txt``: the ``sparse/0`` of a COLMAP run, or
what :func:`c2f.data.reconstruct.reconstruct` writes. Each registered image becomes one row::

    scene=NAME, split=train|test, seq=<the image's sub-folder, or seq-01 for a flat folder>,
    img_path=<IMAGES_DIR/name relative to the data root>, t = camera centre, q = camera-to-world

**Conventions.** COLMAP stores, per image, ``cam_from_world``: the *world-to-camera* rigid
transform ``x_cam = R_cw · x_world + t_cw``, its rotation as a quaternion in ``(x, y, z, w)``
order (``Rotation3d.quat``; the ``images.txt`` file writes ``QW QX QY QZ``, scalar first). Our
labels are camera-to-world, as 7-Scenes': ``t = -R_cwᵀ · t_cw`` (the camera centre in world
coordinates) and ``q`` the quaternion of ``R_wc = R_cwᵀ`` as ``(w, x, y, z)`` with ``w >= 0``.
We convert through the rotation matrix, so the quaternion order of pycolmap never enters. Both
use OpenCV's camera frame (x right, y down, z forward), so no axis flip is needed.

**Units.** A reconstruction from images alone is known up to a similarity: its positions are in
arbitrary *model units*. ``scale`` (metres per model unit) or ``scale_from=(A, B, metres)`` (the
known distance between the camera centres of images A and B) make them metres; ``reference`` (a
labels table with some of the same ``img_path``s) moves the model onto it by the least-squares
similarity (:func:`similarity_align`, Umeyama's method), which fixes units and frame at once.
Without any of these the result says that its positions are in model units.

**Paths.** ``img_path`` is relative to the data root: ``data_root``, by default the parent of
``images_dir``. With ``images_dir = ROOT/SCENE`` (as for 7-Scenes) a model image ``seq-01/a.png``
becomes ``SCENE/seq-01/a.png`` and ``python -m c2f train --data ROOT --labels LABELS`` finds it.
Several scenes (:func:`prepare_colmap_scenes`) must share one data root.

**Splits.** ``test_every=N`` holds out every N-th registered image of the scene in name order
(the 1st, the N+1-th, …: LLFF's hold-out), which for zero-padded frame numbers is time order;
``split_file`` holds out what a text file lists (:func:`read_split_file`), e.g. whole walks;
with neither, every row is a training row and the result notes that there are no test rows.

**Nothing is dropped silently.** Images under ``images_dir`` (``.png``, ``.jpg``, ``.jpeg``
matching ``pattern``) that the model did not register are listed in the result. A registered
image that is not on disk is an error, as is a missing or unreadable model.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from c2f.data.labels import Labels, parse_finite, read_labels, read_text_lines
from c2f.errors import C2FError, require
from c2f.geometry import matrix_to_quaternion, nearest_rotation, quaternion_to_matrix

if TYPE_CHECKING:  # for annotations only: pycolmap (the sfm extra) is imported where it is used
    import pycolmap

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
#: The files every COLMAP model has; ``rigs`` and ``frames`` exist only in newer versions' models.
MODEL_FILES = ("cameras", "images", "points3D")
#: ``seq`` of an image directly under ``images_dir`` (no sub-folder).
FLAT_SEQUENCE = "seq-01"
#: How many names an error message or a summary lists before it gives only the count.
SHOWN = 5
MODEL_UNITS_NOTE = "positions are in COLMAP model units (up to scale)"
# A reference alignment needs 3 non-collinear centres; the smallest spread ratio (second to
# largest singular value of the centred points) taken as non-collinear, far above float noise.
MIN_SPREAD_RATIO = 1e-9


# ---------------------------------------------------------------------- similarity


@dataclass(frozen=True)
class Similarity:
    """``y = scale · rotation · x + translation``; :meth:`rotate_orientations` turns
    camera-to-world quaternions of the source frame into the target frame's."""

    scale: float
    rotation: np.ndarray  # 3×3
    translation: np.ndarray  # 3

    def apply(self, points) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def rotate_orientations(self, quaternions) -> np.ndarray:
        # camera axes in the source world are R_wc's columns; in the target world, rotation · R_wc
        return matrix_to_quaternion(self.rotation @ quaternion_to_matrix(quaternions))


def similarity_align(source, target, source_orientations=None, target_orientations=None) -> Similarity:
    """The similarity (scale, rotation, translation) that maps the N×3 ``source`` points onto
    ``target`` with the least sum of squared distances (Umeyama 1991; never a mirror).

    Given the camera-to-world quaternions of both too (N×4, w first), the rotation must also
    carry the source cameras' axes onto the target's: it maximises the positions' normalised
    correlation plus the axes' mean agreement (both at most 1). Centres alone leave the rotation
    about a nearly straight walk's line all but free: a long hall's walks aligned by their
    centres only came out with orientations 170° off. Scale and translation then fit the points.

    Raises ``ValueError`` for fewer than 3 pairs, for coincident sources, and, without
    orientations, for (nearly) collinear sources, for which the rotation is not determined."""
    source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3:
        raise ValueError(f"similarity_align needs two N×3 arrays, got {source.shape} and {target.shape}")
    if len(source) < 3:
        raise ValueError(f"a similarity needs at least 3 point pairs, got {len(source)}")
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    source_centred, target_centred = source - source_mean, target - target_mean
    spread = np.linalg.svd(source_centred, compute_uv=False)
    if spread[0] == 0:
        raise ValueError("the source points coincide: no scale is determined")
    correlation = target_centred.T @ source_centred / (spread[0] * max(np.linalg.norm(target_centred, 2), 1e-300))
    if source_orientations is not None:
        axes = quaternion_to_matrix(target_orientations) @ np.swapaxes(quaternion_to_matrix(source_orientations), 1, 2)
        correlation = correlation + axes.mean(axis=0)
    elif spread[1] <= MIN_SPREAD_RATIO * spread[0]:
        raise ValueError("the source points are (nearly) collinear: no rotation is determined")
    rotation, _ = nearest_rotation(correlation)  # a rotation, never a mirror
    scale = float(np.sum(target_centred * (source_centred @ rotation.T)) / np.sum(source_centred**2))
    return Similarity(scale, rotation, target_mean - scale * rotation @ source_mean)


# ---------------------------------------------------------------------- the model


def model_format(model_dir) -> str:
    """``"bin"`` or ``"txt"``: which complete set of model files ``model_dir`` holds (binary
    first, as COLMAP). A missing folder or an incomplete model is a :class:`C2FError`."""
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise C2FError(f"{model_dir}: COLMAP model folder not found")
    for extension in ("bin", "txt"):
        if all((model_dir / f"{name}.{extension}").is_file() for name in MODEL_FILES):
            return extension
    present = sorted(p.name for p in model_dir.iterdir() if p.stem in MODEL_FILES and p.suffix in (".bin", ".txt"))
    if not present:
        inner = sorted(p.name for p in model_dir.iterdir() if p.is_dir() and any(p.glob("images.[bt][ix][nt]")))
        if inner:
            raise C2FError(
                f"{model_dir}: no COLMAP model files here, but sub-folder(s) {', '.join(inner)} hold models: "
                f"pass one of them (e.g. {model_dir / inner[0]}; COLMAP's largest is usually 0)"
            )
        raise C2FError(
            f"{model_dir}: no COLMAP model files (expected cameras, images and points3D, all .bin or all .txt)"
        )
    extension = "bin" if any(name.endswith(".bin") for name in present) else "txt"
    missing = [f"{name}.{extension}" for name in MODEL_FILES if not (model_dir / f"{name}.{extension}").is_file()]
    raise C2FError(
        f"{model_dir}: incomplete COLMAP model: {', '.join(missing)} not found (found {', '.join(present)}; "
        f"a model is cameras, images and points3D, all .bin or all .txt)"
    )


def read_model(model_dir) -> pycolmap.Reconstruction:
    """The COLMAP model in ``model_dir`` (binary or text), pycolmap's errors rephrased."""
    pycolmap = require("pycolmap", "COLMAP")
    extension = model_format(model_dir)
    reconstruction = pycolmap.Reconstruction()
    try:
        (reconstruction.read_binary if extension == "bin" else reconstruction.read_text)(Path(model_dir))
    except Exception as error:  # pycolmap raises ValueError, IndexError, RuntimeError on bad files
        raise C2FError(f"{model_dir}: cannot read the COLMAP model ({type(error).__name__}: {error})") from None
    return reconstruction


def registered_poses(reconstruction: pycolmap.Reconstruction) -> tuple[list[str], np.ndarray, np.ndarray]:
    """``(names, centres N×3, camera-to-world quaternions N×4 (w, x, y, z))`` of a model's
    registered images, sorted by name. Images the model lists without a pose are left out
    (they are among the unregistered images on disk)."""
    posed = sorted((image for image in reconstruction.images.values() if image.has_pose), key=lambda i: i.name)
    names = [image.name.replace("\\", "/") for image in posed]
    centres, rotations = np.zeros((len(posed), 3)), np.zeros((len(posed), 3, 3))
    for row, image in enumerate(posed):
        cam_from_world = image.cam_from_world()
        world_from_cam = cam_from_world.rotation.matrix().T
        rotations[row] = world_from_cam
        centres[row] = -world_from_cam @ np.asarray(cam_from_world.translation, dtype=np.float64)
    quaternions = matrix_to_quaternion(rotations) if posed else np.zeros((0, 4))
    return names, centres, quaternions


def image_files(images_dir, pattern: str = "**/*") -> list[str]:
    """Paths (relative to ``images_dir``, ``/``-separated, sorted) of the image files matching
    ``pattern`` (a glob relative to ``images_dir``) with an extension of :data:`IMAGE_EXTENSIONS`.
    For the 7-Scenes layout, whose depth maps are PNGs too, use ``pattern="*/*.color.png"``."""
    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise C2FError(f"{images_dir}: images folder not found")
    return sorted(
        path.relative_to(images_dir).as_posix()
        for path in images_dir.glob(pattern)
        if path.suffix.lower() in IMAGE_EXTENSIONS and path.is_file() and not path.name.startswith(".")
    )


def sequence_of(name: str) -> str:
    """``seq`` of an image: its folder relative to ``images_dir``, :data:`FLAT_SEQUENCE` if none."""
    folder = name.rsplit("/", 1)[0] if "/" in name else ""
    return folder or FLAT_SEQUENCE


# ---------------------------------------------------------------------- splits


@dataclass(frozen=True)
class SplitEntry:
    """One line of a split file: ``text`` names an image or a folder to hold out for test."""

    path: str
    line: int
    text: str

    def where(self) -> str:
        return f"{self.path}, line {self.line}"


def read_split_file(path) -> list[SplitEntry]:
    """The entries of a split file: one per line, each an image to hold out for test or a
    folder (a sequence) whose images all are; blank lines and text after ``#`` are ignored.

    An entry may be written as the model names it (relative to the images folder, e.g.
    ``seq-03`` or ``seq-01/frame-000010.png``) or as the labels' ``img_path`` (``SCENE/seq-03``).
    A bare name applies to every scene that has it. An entry that matches no image on disk in
    any scene is an error (a typo would otherwise leave the split unchanged)."""
    entries = []
    for number, line in enumerate(read_text_lines(path, "split file"), start=1):
        text = line.split("#", 1)[0].strip().replace("\\", "/").strip("/")
        if text:
            entries.append(SplitEntry(str(path), number, text))
    if not entries:
        raise C2FError(f"{path}: split file lists nothing to hold out (one image or folder per line)")
    return entries


def _matches(entry: str, name: str, prefix: str) -> bool:
    """Does split-file entry ``entry`` select image ``name`` (relative to the images folder),
    whose ``img_path`` is ``prefix + name``?"""
    return any(full == entry or full.startswith(entry + "/") for full in (name, prefix + name))


def _split_column(names: list[str], prefix: str, test_every, entries) -> list[str]:
    if test_every is not None:
        return ["test" if row % test_every == 0 else "train" for row in range(len(names))]
    if entries is not None:
        return ["test" if any(_matches(e.text, name, prefix) for e in entries) else "train" for name in names]
    return ["train"] * len(names)


# ---------------------------------------------------------------------- one scene


@dataclass
class ColmapScene:
    """What :func:`prepare_colmap` made of one model: the labels and everything a reader of
    them must know (registration, unregistered images, units)."""

    scene: str
    model_dir: Path
    images_dir: Path
    labels: Labels
    images_on_disk: int
    unregistered: list[str]  # on disk (matching the pattern), without a pose in the model
    scale: float | None = None  # metres per model unit; None: model units (or the reference's)
    alignment: Similarity | None = None  # model → reference frame, when a reference was given
    alignment_rms: float | None = None  # RMS distance of the aligned centres to the reference's
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """A few lines for the command line: counts, splits, units, unregistered images."""
        counts = {split: self.labels.split.count(split) for split in ("train", "val", "test")}
        lines = [
            f"{self.scene}: {len(self.labels)} of {self.images_on_disk} images registered in {self.model_dir} "
            f"({counts['train']} train, {counts['test']} test)"
        ]
        if self.unregistered:
            shown = ", ".join(self.unregistered[:SHOWN])
            more = f" and {len(self.unregistered) - SHOWN} more" if len(self.unregistered) > SHOWN else ""
            lines.append(f"  {len(self.unregistered)} image(s) under {self.images_dir} not registered: {shown}{more}")
            if any(name.endswith(".depth.png") for name in self.unregistered):
                lines.append("  (depth maps among them? count only colour images: pattern '*/*.color.png')")
        lines += [f"  {note}" for note in self.notes]
        return "\n".join(lines)


def _relative_prefix(images_dir: Path, data_root: Path) -> str:
    """``img_path`` of image ``name`` is ``prefix + name``; ``images_dir`` must lie in ``data_root``."""
    relative = Path(os.path.relpath(images_dir.absolute(), data_root.absolute())).as_posix()
    if relative == ".." or relative.startswith("../"):
        raise C2FError(f"{images_dir}: images folder is not inside the data root {data_root}")
    return "" if relative == "." else relative + "/"


def _check_on_disk(model_dir: Path, images_dir: Path, names: list[str], on_disk: list[str]) -> None:
    present = set(on_disk)
    missing = [name for name in names if name not in present and not (images_dir / name).is_file()]
    if missing:
        shown = ", ".join(str(images_dir / name) for name in missing[:SHOWN])
        more = f" and {len(missing) - SHOWN} more" if len(missing) > SHOWN else ""
        raise C2FError(
            f"{model_dir}: {len(missing)} registered image(s) of the model not found under {images_dir}: "
            f"{shown}{more} (is it the folder the model was built from?)"
        )


def _scale_from(model_dir: Path, names: list[str], prefix: str, centres: np.ndarray, scale_from) -> tuple[float, str]:
    """Metres per model unit from the known distance between two images' camera centres (each
    named as in the model or by its ``img_path``)."""
    first, second, metres = scale_from
    metres = float(metres)
    if not np.isfinite(metres) or metres <= 0:
        raise C2FError(f"scale from {first}, {second}: the distance must be a positive number of metres, got {metres}")
    index = {form: row for row, name in enumerate(names) for form in (name, prefix + name)}
    for name in (first, second):
        if name not in index:
            raise C2FError(f"{model_dir}: image '{name}' (for the scale) is not a registered image of the model")
    distance = float(np.linalg.norm(centres[index[first]] - centres[index[second]]))
    if distance <= 1e-12 * max(1.0, float(np.max(np.abs(centres)))):
        raise C2FError(f"{model_dir}: images '{first}' and '{second}' have the same camera centre: no scale")
    scale = metres / distance
    return scale, f"positions in metres: {scale:.6g} m per model unit ({first} to {second} = {metres:g} m)"


def _align_to_reference(scene: ColmapScene, img_paths, centres, quaternions, reference: Labels):
    """Centres and orientations moved onto ``reference`` by the similarity of the matching rows."""
    rows = {path: row for row, path in enumerate(reference.img_path)}
    pairs = [(row, rows[path]) for row, path in enumerate(img_paths) if path in rows]
    if len(pairs) < 3:
        raise C2FError(
            f"{reference.source}: only {len(pairs)} of the {len(img_paths)} registered images of "
            f"{scene.model_dir} are in the reference (by img_path); aligning needs at least 3"
        )
    ours, theirs = np.array(pairs).T
    try:
        similarity = similarity_align(
            centres[ours], reference.position[theirs], quaternions[ours], reference.orientation[theirs]
        )
    except ValueError as error:
        raise C2FError(f"{scene.model_dir}: cannot align to {reference.source}: {error}") from None
    aligned = similarity.apply(centres)
    scene.alignment = similarity
    scene.alignment_rms = float(np.sqrt(np.mean(np.sum((aligned[ours] - reference.position[theirs]) ** 2, axis=1))))
    scene.notes.append(
        f"aligned to {reference.source} on {len(pairs)} images: scale {similarity.scale:.6g}, "
        f"RMS centre distance {scene.alignment_rms:.4g} (the reference's units)"
    )
    return aligned, similarity.rotate_orientations(quaternions)


def _check_options(scene, test_every, split_file, scale, scale_from, reference) -> None:
    if not str(scene).strip() or any(mark in str(scene) for mark in "/\\\r\n"):
        raise C2FError(f"scene name '{scene}': must be non-empty, without slashes or line breaks")
    if test_every is not None and split_file is not None:
        raise C2FError("give test_every (--test-every) or split_file (--split-file), not both")
    if test_every is not None and (int(test_every) != test_every or test_every < 2):
        raise C2FError(f"test_every (--test-every) must be an integer of at least 2, got {test_every}")
    options = (("scale", scale), ("scale_from", scale_from), ("reference", reference))
    given = [name for name, value in options if value is not None]
    if len(given) > 1:
        raise C2FError(
            f"give at most one of scale, scale_from and reference (--scale, --scale-from, --reference), "
            f"got {' and '.join(given)}"
        )
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise C2FError(f"scale (--scale) must be a positive number of metres per model unit, got {scale}")


def _prepare_scene(model_dir, images_dir, scene, test_every, entries, scale, scale_from, reference, data_root, pattern):
    """:func:`prepare_colmap` of one scene (options checked by the caller), and the split-file entries that
    matched an image of it."""
    model_dir, images_dir = Path(model_dir), Path(images_dir)
    on_disk = image_files(images_dir, pattern)
    prefix = _relative_prefix(images_dir, Path(data_root) if data_root is not None else images_dir.parent)
    names, centres, quaternions = registered_poses(read_model(model_dir))
    if not names:
        raise C2FError(f"{model_dir}: the COLMAP model has no registered images")
    _check_on_disk(model_dir, images_dir, names, on_disk)
    registered = set(names)
    result = ColmapScene(
        scene, model_dir, images_dir, None, len(registered | set(on_disk)), [n for n in on_disk if n not in registered]
    )
    img_paths = [prefix + name for name in names]
    if scale is not None:
        centres, result.scale = centres * float(scale), float(scale)
        result.notes.append(f"positions in metres: {result.scale:.6g} m per model unit (given)")
    elif scale_from is not None:
        result.scale, note = _scale_from(model_dir, names, prefix, centres, scale_from)
        centres = centres * result.scale
        result.notes.append(note)
    elif reference is not None:
        centres, quaternions = _align_to_reference(result, img_paths, centres, quaternions, reference)
    else:
        result.notes.append(f"{MODEL_UNITS_NOTE}: give a scale, a known distance or a reference for metres")
    split = _split_column(names, prefix, test_every, entries)
    if "test" not in split:
        reason = "the split file names no image of this scene" if entries else "no test_every or split_file given"
        result.notes.append(f"no test rows ({reason}): every row is a training row")
    result.labels = Labels(
        [scene] * len(names),
        split,
        [sequence_of(name) for name in names],
        img_paths,
        centres,
        quaternions,
        source=f"<COLMAP labels prepared from {model_dir}>",
    )
    candidates = registered | set(on_disk)
    matched = {e for e in entries or () if any(_matches(e.text, name, prefix) for name in candidates)}
    return result, matched


def _unmatched_error(entries, matched) -> None:
    unmatched = [entry for entry in entries or () if entry not in matched]
    if unmatched:
        entry = unmatched[0]
        more = f" ({len(unmatched) - 1} more entries match nothing either)" if len(unmatched) > 1 else ""
        raise C2FError(f"{entry.where()}: '{entry.text}' matches no image or folder of any scene{more}")


def _reference_table(reference) -> Labels | None:
    if reference is None or isinstance(reference, Labels):
        return reference
    return read_labels(reference)


def prepare_colmap(
    model_dir,
    images_dir,
    scene,
    test_every=None,
    split_file=None,
    scale=None,
    scale_from=None,
    reference=None,
    data_root=None,
    pattern="**/*",
) -> ColmapScene:
    """Labels of one COLMAP model (see the module docstring), with its report: ``.labels`` is
    the table, ``.unregistered`` the images on disk without a pose, ``.summary()`` the lines
    to print.

    ``model_dir``: the model folder; ``images_dir``: the images it was built from (the model's
    image names are relative to it); ``scene``: the labels' scene name. At most one of
    ``test_every`` (N >= 2) and ``split_file`` (a path); at most one of ``scale`` (metres per
    model unit), ``scale_from`` (``(image_a, image_b, metres)``, model names or img_paths) and
    ``reference`` (a labels table or CSV path with the same ``img_path``s). ``data_root``
    (default ``images_dir``'s parent) is what ``img_path`` is relative to; ``pattern`` the glob
    (relative to ``images_dir``) of the files that count as images.
    """
    _check_options(scene, test_every, split_file, scale, scale_from, reference)
    entries = read_split_file(split_file) if split_file is not None else None
    result, matched = _prepare_scene(
        model_dir,
        images_dir,
        scene,
        test_every,
        entries,
        scale,
        scale_from,
        _reference_table(reference),
        data_root,
        pattern,
    )
    _unmatched_error(entries, matched)
    return result


# ---------------------------------------------------------------------- several scenes


def prepare_colmap_scenes(
    scenes, data_root=None, test_every=None, split_file=None, reference=None, pattern="**/*"
) -> tuple[Labels, list[ColmapScene]]:
    """One labels table for several models: :func:`prepare_colmap` per scene, then
    :meth:`Labels.concatenate`, scenes in the order given.

    ``scenes``: ``(scene, model_dir, images_dir)`` triples, or dicts with those keys and, per
    scene, ``scale`` or ``scale_from``. The other options apply to every scene. All scenes need
    one data root: ``data_root``, or else the images folders must share their parent. A split
    file's entry must match an image of some scene (a bare ``seq-03`` applies to each scene
    that has one)."""
    specs = [
        dict(zip(("scene", "model_dir", "images_dir"), s, strict=True)) if not isinstance(s, dict) else s
        for s in scenes
    ]
    if not specs:
        raise C2FError("no scenes to prepare")
    names = [spec["scene"] for spec in specs]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise C2FError(f"scene name(s) given more than once: {', '.join(repeated)}")
    if data_root is None:
        parents = sorted({str(Path(spec["images_dir"]).absolute().parent) for spec in specs})
        if len(parents) > 1:
            raise C2FError(
                f"the images folders have different parents ({', '.join(parents)}): give the data root "
                f"(--data-root) that holds them all, so that one --data reads every img_path"
            )
        data_root = parents[0]
    for spec in specs:
        _check_options(spec["scene"], test_every, split_file, spec.get("scale"), spec.get("scale_from"), reference)
    entries = read_split_file(split_file) if split_file is not None else None
    reference = _reference_table(reference)
    results, matched = [], set()
    for spec in specs:
        result, found = _prepare_scene(
            spec["model_dir"],
            spec["images_dir"],
            spec["scene"],
            test_every,
            entries,
            spec.get("scale"),
            spec.get("scale_from"),
            reference,
            data_root,
            pattern,
        )
        results.append(result)
        matched |= found
    _unmatched_error(entries, matched)
    seen = {}
    for result in results:
        for path in result.labels.img_path:
            if seen.setdefault(path, result.scene) != result.scene:
                raise C2FError(f"scenes '{seen[path]}' and '{result.scene}' both hold {path}: an image has one scene")
    labels = Labels.concatenate([result.labels for result in results], source=f"<COLMAP labels of {', '.join(names)}>")
    return labels, results


def _split_prefix(text: str, scenes: list[str], what: str) -> tuple[str, str]:
    """``(scene, value)`` of a ``[SCENE=]VALUE`` option; the scene may be left out with one scene."""
    name, equals, value = text.partition("=")
    if equals and name in scenes:
        return name, value
    if len(scenes) == 1:
        return scenes[0], text
    raise C2FError(f"{what} '{text}': with several scenes, write it as SCENE=... (scenes: {', '.join(scenes)})")


def colmap_scene_specs(model_dir=None, images_dir=None, scene_options=(), scales=(), scales_from=()) -> list[dict]:
    """The scenes of ``prepare colmap``'s command line, as :func:`prepare_colmap_scenes` takes them.

    ``model_dir`` / ``images_dir`` (``MODEL_DIR --images IMAGES_DIR``): one scene, named by a bare
    ``--scene NAME`` (default: the images folder's name). Each ``--scene NAME=MODEL_DIR:IMAGES_DIR``
    adds a scene (the first ``:`` separates the folders). ``scales``: ``[SCENE=]METRES_PER_UNIT``;
    ``scales_from``: ``[SCENE=]IMAGE_A,IMAGE_B,METRES``."""
    specs, bare = [], [text for text in scene_options if "=" not in text]
    if model_dir is not None:
        if images_dir is None:
            raise C2FError(f"{model_dir}: give the folder of the model's images (--images)")
        if len(bare) > 1:
            raise C2FError(f"one model folder, several scene names: {', '.join(bare)}")
        specs.append(
            {"scene": bare[0] if bare else Path(images_dir).name, "model_dir": model_dir, "images_dir": images_dir}
        )
    elif bare or images_dir is not None:
        raise C2FError(
            "--images and a bare --scene NAME go with a MODEL_DIR; or give --scene NAME=MODEL_DIR:IMAGES_DIR"
        )
    for text in scene_options:
        if "=" in text:
            name, _, folders = text.partition("=")
            model, colon, images = folders.partition(":")
            if not (name and colon and model and images):
                raise C2FError(f"--scene '{text}': expected NAME=MODEL_DIR:IMAGES_DIR")
            specs.append({"scene": name, "model_dir": Path(model), "images_dir": Path(images)})
    if not specs:
        raise C2FError("no scene: give MODEL_DIR --images IMAGES_DIR, or --scene NAME=MODEL_DIR:IMAGES_DIR")
    by_name = {spec["scene"]: spec for spec in specs}
    for text in scales:
        name, value = _split_prefix(text, list(by_name), "--scale")
        by_name[name]["scale"] = parse_finite(value, f"--scale '{text}'")
    for text in scales_from:
        name, value = _split_prefix(text, list(by_name), "--scale-from")
        images, _, metres = value.rpartition(",")
        pair = images.split(",")
        if len(pair) != 2 or not all(pair):
            raise C2FError(f"--scale-from '{text}': expected [SCENE=]IMAGE_A,IMAGE_B,METRES")
        by_name[name]["scale_from"] = (pair[0], pair[1], parse_finite(metres, f"--scale-from '{text}', METRES"))
    return specs
