"""Structure-from-Motion on a folder of images with COLMAP (``python -m c2f reconstruct IMAGES_DIR --out MODEL_DIR``).

A thin wrapper over pycolmap, for scenes of your own: SIFT features on the CPU, matching, then
COLMAP's incremental mapper. The largest model is written to ``out_dir`` in COLMAP's binary
format, which :func:`c2f.data.colmap.prepare_colmap` turns into labels (``prepare colmap
OUT_DIR --images IMAGES_DIR``). Its positions are in model units until given a scale there.

* **Matching.** ``"sequential"`` matches each image with those 1, 2, 4, 8, … 512 places further on
  in name order (pycolmap 4.2.1's defaults: overlap 10 with quadratic overlap, no loop detection;
  notebook 08 reads the tried pairs back from COLMAP's database): for one video or walk, in time order.
  ``"exhaustive"`` matches every pair: for several separate walks of one scene, whose images
  only meet across walks (a few hundred images; the cost grows with the square).
* **Camera.** ``camera=(fx, fy, cx, cy)`` makes one PINHOLE camera with those parameters, held
  fixed during registration and bundle adjustment. They are in our (and OpenCV's, and
  ``camera.json``'s) pixel convention, where the centre of the top-left pixel is ``(0, 0)``;
  COLMAP puts it at ``(0.5, 0.5)``, so 0.5 is added to ``cx`` and ``cy`` on the way in. Without
  it all images share one SIMPLE_RADIAL camera (focal length and distortion refined).
* **Small images.** COLMAP's mapper wants 100 inlier matches for its first image pair and 30
  to register each further image, thresholds made for images with thousands of SIFT features.
  The ``tiny`` renders (128×96) give about 200 per image; on them use ``min_inliers=(30, 15)``
  (:data:`SMALL_IMAGE_MIN_INLIERS`) with the known camera and exhaustive matching (what it
  registers: ``data/README.md``, made by ``python -m c2f bench sfm``).
  Lower thresholds admit more wrong registrations on larger images: keep COLMAP's there.
* **Files in ``out_dir``.** ``database.db`` (features and matches), the model (``cameras.bin``,
  ``images.bin``, ``points3D.bin``, ``rigs.bin``, ``frames.bin``) and ``reconstruct.json``, the
  summary that :func:`reconstruct` also returns. Each run first removes these files, so a failed
  run leaves no earlier model behind to be mistaken for its own.
* **From a video.** :func:`extract_frames` (``python -m c2f frames VIDEO --out DIR``) writes
  every N-th frame of a phone video as numbered PNGs, one folder a walk, ready for this.
* **Output.** COLMAP's own log is kept to errors; each stage logs one line with its time.
  ``seed`` fixes COLMAP's random sampling; with more than one thread the result can still vary
  a little from run to run.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from c2f.data.colmap import image_files
from c2f.data.labels import parse_finite
from c2f.errors import C2FError, require
from c2f.files import write_json

if TYPE_CHECKING:  # for annotations only: pycolmap (the sfm extra) is imported where it is used
    import pycolmap

MATCHERS = ("sequential", "exhaustive")
STAGES = {"features": "feature extraction", "matching": "matching", "mapping": "mapping"}
DATABASE = "database.db"
SUMMARY = "reconstruct.json"
#: The files of a binary model as pycolmap 4.2 writes it.
MODEL_STEMS = ("cameras", "images", "points3D", "rigs", "frames")
#: COLMAP's pixel centres are offset by half a pixel from ours (see the module docstring).
COLMAP_PIXEL_OFFSET = 0.5
#: ``min_inliers`` for images of a few hundred pixels (see the module docstring).
SMALL_IMAGE_MIN_INLIERS = (30, 15)


def parse_camera(text: str) -> tuple[float, float, float, float]:
    """``"FX,FY,CX,CY"`` or the path of a ``camera.json`` (keys fx, fy, cx, cy, as a synthetic
    render writes it) → ``(fx, fy, cx, cy)``, in our pixel convention."""
    path = Path(text)
    if path.suffix.lower() == ".json":
        if not path.is_file():
            raise C2FError(f"{path}: camera file not found")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            values = [data[key] for key in ("fx", "fy", "cx", "cy")]
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise C2FError(f"{path}: not a camera file with fx, fy, cx, cy ({type(error).__name__}: {error})") from None
        return tuple(
            parse_finite(str(value), f"{path}, field '{key}'")
            for key, value in zip("fx fy cx cy".split(), values, strict=True)
        )
    fields = text.split(",")
    if len(fields) != 4:
        raise C2FError(f"camera '{text}': expected FX,FY,CX,CY (pixels) or the path of a camera.json")
    return tuple(parse_finite(field, f"camera '{text}', value {i}") for i, field in enumerate(fields, start=1))


def _reader_options(camera) -> pycolmap.ImageReaderOptions:
    pycolmap = require("pycolmap", "COLMAP")
    options = pycolmap.ImageReaderOptions()
    if camera is None:
        options.camera_model = "SIMPLE_RADIAL"
        return options
    fx, fy, cx, cy = (float(value) for value in camera)
    if not all(np.isfinite([fx, fy, cx, cy])) or fx <= 0 or fy <= 0:
        raise C2FError(f"camera {tuple(camera)}: fx and fy must be positive and every value finite")
    options.camera_model = "PINHOLE"
    options.camera_params = f"{fx!r},{fy!r},{cx + COLMAP_PIXEL_OFFSET!r},{cy + COLMAP_PIXEL_OFFSET!r}"
    return options


def _mapping_options(camera, seed: int, num_threads: int, min_inliers) -> pycolmap.IncrementalPipelineOptions:
    pycolmap = require("pycolmap", "COLMAP")
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = num_threads
    options.random_seed = seed
    mapper = options.mapper  # pycolmap hands out the pipeline's own mapper options: changed in place
    mapper.num_threads = num_threads
    mapper.random_seed = seed
    if min_inliers is not None:
        mapper.init_min_num_inliers, mapper.abs_pose_min_num_inliers = (int(n) for n in min_inliers)
    if camera is not None:  # known intrinsics: refine neither in registration nor in bundle adjustment
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
        mapper.abs_pose_refine_focal_length = False
        mapper.abs_pose_refine_extra_params = False
    return options


def _stage(name: str, images_dir: Path, seconds: dict, step):
    """Run one pycolmap step, timed into ``seconds[name]``; its exceptions are rephrased as a
    :class:`C2FError` naming the stage."""
    start = time.perf_counter()
    try:
        result = step()
    except C2FError:
        raise
    except Exception as error:  # pycolmap raises ValueError / RuntimeError on what it cannot do
        raise C2FError(f"{images_dir}: COLMAP {STAGES[name]} failed ({type(error).__name__}: {error})") from None
    seconds[name] = time.perf_counter() - start
    return result


def _extract(database: Path, images_dir: Path, names, camera, num_threads: int) -> dict:
    pycolmap = require("pycolmap", "COLMAP")
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    extraction.use_gpu = False
    pycolmap.extract_features(
        database,
        images_dir,
        image_names=names,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=_reader_options(camera),
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    with pycolmap.Database.open(database) as db:
        return {"images_read": db.num_images(), "keypoints": db.num_keypoints()}


def _match(database: Path, matcher: str, num_threads: int) -> dict:
    pycolmap = require("pycolmap", "COLMAP")
    options = pycolmap.FeatureMatchingOptions()
    options.num_threads = num_threads
    options.use_gpu = False
    match = pycolmap.match_sequential if matcher == "sequential" else pycolmap.match_exhaustive
    match(database, matching_options=options, device=pycolmap.Device.cpu)
    with pycolmap.Database.open(database) as db:
        # the geometry table also holds the pairs that failed verification: count those with inliers
        _, inliers = db.read_two_view_geometry_num_inliers()
        return {"matched_pairs": db.num_matched_image_pairs(), "verified_pairs": int(np.count_nonzero(inliers))}


def _map(database: Path, images_dir: Path, out_dir: Path, camera, seed: int, num_threads: int, min_inliers) -> list:
    """Every model of incremental mapping, largest (most registered images) first."""
    pycolmap = require("pycolmap", "COLMAP")
    with tempfile.TemporaryDirectory(prefix=".mapping-", dir=out_dir) as scratch:
        options = _mapping_options(camera, seed, num_threads, min_inliers)
        models = pycolmap.incremental_mapping(database, images_dir, scratch, options=options)
        return sorted(models.values(), key=lambda model: -model.num_reg_images())


def _check_inputs(images_dir: Path, pattern: str, matcher: str, camera, min_inliers) -> list[str]:
    if matcher not in MATCHERS:
        raise C2FError(f"unknown matcher '{matcher}': expected one of {', '.join(MATCHERS)}")
    if min_inliers is not None and (len(min_inliers) != 2 or min(min_inliers) < 1):
        raise C2FError(f"min_inliers {tuple(min_inliers)}: expected two positive counts (first pair, each image)")
    _reader_options(camera)  # checks the camera before anything is removed or run
    names = image_files(images_dir, pattern)
    if not names:
        raise C2FError(f"{images_dir}: no images (.png, .jpg, .jpeg) matching '{pattern}'")
    return names


def reconstruct(
    images_dir,
    out_dir,
    camera=None,
    matcher: str = "sequential",
    pattern: str = "**/*",
    progress: bool = True,
    log=print,
    seed: int = 0,
    num_threads: int = -1,
    min_inliers=None,
) -> dict:
    """Features, matching and incremental mapping of the images under ``images_dir`` (those
    matching ``pattern``, e.g. ``"*/*.color.png"`` for the 7-Scenes layout); the largest model
    is written to ``out_dir``. Returns the summary (also in ``out_dir/reconstruct.json``):
    ``images``, ``registered``, ``points3D``, ``mean_reprojection_error_px``, ``models`` and
    ``model_sizes`` (registered images per model, largest first), ``camera`` (COLMAP's model
    and parameters, COLMAP's pixel convention), ``seconds`` per stage. ``camera``: known
    ``(fx, fy, cx, cy)`` in our pixel convention, held fixed; ``num_threads=-1``: every core;
    ``min_inliers``: ``(first pair, each further image)`` inlier matches the mapper needs
    (default COLMAP's 100 and 30; :data:`SMALL_IMAGE_MIN_INLIERS` for small images).

    A missing or empty images folder, a bad option and a run that builds no model at all are
    errors (:class:`C2FError`)."""
    pycolmap = require("pycolmap", "COLMAP")
    images_dir, out_dir = Path(images_dir), Path(out_dir)
    names = _check_inputs(images_dir, pattern, matcher, camera, min_inliers)
    say = log if progress and log is not None else (lambda *_: None)
    out_dir.mkdir(parents=True, exist_ok=True)
    database = out_dir / DATABASE
    for name in (DATABASE, SUMMARY, *(f"{stem}.bin" for stem in MODEL_STEMS)):
        (out_dir / name).unlink(missing_ok=True)  # stale features, matches or a model of an earlier run
    seconds, previous_level, threads = {}, pycolmap.logging.minloglevel, num_threads
    pycolmap.logging.minloglevel = int(pycolmap.logging.Level.ERROR)  # our one line per stage instead
    pycolmap.set_random_seed(seed)
    try:
        features = _stage(
            "features", images_dir, seconds, lambda: _extract(database, images_dir, names, camera, threads)
        )
        say(
            f"reconstruct: features of {features['images_read']} of {len(names)} images, "
            f"{features['keypoints'] / max(features['images_read'], 1):.0f} per image ({seconds['features']:.1f} s)"
        )
        matches = _stage("matching", images_dir, seconds, lambda: _match(database, matcher, threads))
        say(
            f"reconstruct: {matcher} matching, {matches['verified_pairs']} of {matches['matched_pairs']} "
            f"image pairs verified by two-view geometry ({seconds['matching']:.1f} s)"
        )
        models = _stage(
            "mapping",
            images_dir,
            seconds,
            lambda: _map(database, images_dir, out_dir, camera, seed, threads, min_inliers),
        )
    finally:
        pycolmap.logging.minloglevel = previous_level
    if not models:
        hint = "; try the exhaustive matcher" if matcher == "sequential" else ""
        raise C2FError(
            f"{images_dir}: COLMAP built no model from {len(names)} images ({matches['verified_pairs']} verified "
            f"image pairs): too little overlap or texture{hint}"
        )
    summary = _summary(images_dir, out_dir, names, matcher, models, features, matches, seconds)
    defaults = pycolmap.IncrementalMapperOptions()
    summary["min_inliers"] = list(min_inliers or (defaults.init_min_num_inliers, defaults.abs_pose_min_num_inliers))
    models[0].write(out_dir)
    write_json(out_dir / SUMMARY, summary, indent=2)
    say(
        f"reconstruct: {len(models)} model(s); the largest registers {summary['registered']} of {len(names)} images, "
        f"{summary['points3D']} points, mean reprojection error {summary['mean_reprojection_error_px']:.3f} px "
        f"({seconds['mapping']:.1f} s); written to {out_dir}"
    )
    return summary


def _summary(images_dir, out_dir, names, matcher, models, features, matches, seconds) -> dict:
    largest = models[0]
    camera = next(iter(largest.cameras.values()))
    return {
        "images_dir": str(images_dir),
        "out_dir": str(out_dir),
        "matcher": matcher,
        "images": len(names),
        **features,
        **matches,
        "registered": largest.num_reg_images(),
        "points3D": largest.num_points3D(),
        "mean_reprojection_error_px": float(largest.compute_mean_reprojection_error()),
        "models": len(models),
        "model_sizes": [model.num_reg_images() for model in models],
        "camera": {"model": camera.model.name, "params": [float(value) for value in camera.params]},
        "seconds": {
            **{stage: round(value, 3) for stage, value in seconds.items()},
            "total": round(sum(seconds.values()), 3),
        },
    }


def extract_frames(video_path, out_dir, every: int = 10, max_side: int | None = None) -> list[Path]:
    """Every ``every``-th frame of a video (any format OpenCV reads) as ``frame-000000.png``,
    ``frame-000001.png``, ... in ``out_dir`` (numbered in order, so sequential matching sees
    them in time order); ``max_side``: shrink frames whose longer side is larger to that size.
    Returns the written paths. A file OpenCV cannot open, or one without a single frame, is an
    error naming it; nothing is written over: ``out_dir`` must hold no frames yet."""
    video_path, out_dir = Path(video_path), Path(out_dir)
    if every < 1 or (max_side is not None and max_side < 16):
        raise C2FError(f"extract_frames: every must be at least 1 and max_side at least 16 (got {every}, {max_side})")
    if not video_path.is_file():
        raise C2FError(f"{video_path}: video not found")
    if out_dir.is_dir() and any(out_dir.glob("frame-*.png")):
        raise C2FError(f"{out_dir}: already holds frames; extract into an empty folder")
    video = cv2.VideoCapture(str(video_path))
    if not video.isOpened():
        raise C2FError(f"{video_path}: OpenCV cannot read this video")
    out_dir.mkdir(parents=True, exist_ok=True)
    written, index = [], 0
    try:
        while True:
            ok, frame = video.read()
            if not ok:
                break
            if index % every == 0:
                scale = 1.0 if max_side is None else min(1.0, max_side / max(frame.shape[:2]))
                if scale < 1.0:
                    size = (round(frame.shape[1] * scale), round(frame.shape[0] * scale))
                    frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
                path = out_dir / f"frame-{len(written):06d}.png"
                if not cv2.imwrite(str(path), frame):
                    raise C2FError(f"{path}: could not write the frame")
                written.append(path)
            index += 1
    finally:
        video.release()
    if not written:
        raise C2FError(f"{video_path}: no frame could be decoded")
    return written
