"""The Structure-from-Motion check of the renderer (``python -m c2f bench sfm --preset bench``).

Our synthetic scenes stand in for 7-Scenes and Cambridge, so their poses and pixels must agree
the way a real camera's do. COLMAP (:func:`c2f.data.reconstruct.reconstruct`) poses each scene's
frames from the pixels alone, knowing only the intrinsics; a similarity (scale, rotation,
translation) aligns its camera centres to our ground truth, and the check asks for

* at least :data:`MIN_REGISTERED` of the frames registered in COLMAP's largest model, and
* a median camera-centre error below :data:`MAX_MEDIAN_ERROR` of the scene's extent (the largest
  side of its modelled part, ``scenes.json``'s ``extent_m``), on the registered frames.

A renderer whose images did not follow its poses (a wrong focal length, a flipped axis, a
texture sliding over a face) fails the second; one whose surfaces give SIFT nothing to hold on
to fails the first, as ours did before its surfaces got :func:`~c2f.data.synthetic.textures.
surface_detail`. Each scene: its frames of every sequence, exhaustive matching (the sequences
of a scene meet only across walks), the known camera and :data:`~c2f.data.reconstruct.
SMALL_IMAGE_MIN_INLIERS`. Where a preset draws its held-out walk among its first few
(``tiny``: 3 of 22, see :data:`~c2f.data.synthetic.SYNTH_PRESETS`), only those first walks:
the others are more walks of the same renderer, and exhaustive matching grows with the square
of the frames.

One COLMAP thread by default (:data:`DETERMINISTIC_THREADS`): with a fixed seed the check then
gives the same numbers run after run. With more threads it is faster but not repeatable, and on
a marginal scene not even its verdict is: tiny's courtyard_b, seed 0, measured five times on one
machine: 0.51 % and 0.51 % of the extent on one thread; 2.77 %, 0.55 % and 0.73 % on two.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from c2f.data.colmap import prepare_colmap, similarity_align
from c2f.data.reconstruct import SMALL_IMAGE_MIN_INLIERS, parse_camera, reconstruct
from c2f.data.sevenscenes import prepare_7scenes
from c2f.data.synthetic import (
    MANIFEST_FILE,
    RENDERER_VERSION,
    ensure_rendered,
    read_manifest,
    resolve_settings,
    scene_name,
)
from c2f.errors import C2FError
from c2f.geometry import orientation_error_deg
from c2f.pool import InProcess, process_pool

#: The share of a scene's frames that must register.
MIN_REGISTERED = 0.8
#: The largest median camera-centre error, as a share of the scene's extent.
MAX_MEDIAN_ERROR = 0.02
#: COLMAP's threads unless told otherwise: one, the only count whose result repeats exactly.
DETERMINISTIC_THREADS = 1
#: The frames of a scene in the 7-Scenes layout, relative to the scene's folder.
FRAME_PATTERN = "*/*.color.png"


def check_scene(
    data_root, scene: str, work_dir, seed: int = 0, num_threads: int = DETERMINISTIC_THREADS, log=None
) -> dict:
    """Reconstruct one rendered scene of ``data_root`` (a synthetic render) in ``work_dir`` and
    compare it to the ground truth; returns the scene's row (see :func:`format_sfm_check`).
    ``num_threads``: COLMAP's (-1: every core, faster but not repeatable)."""
    data_root = Path(data_root)
    described = {entry["name"]: entry for entry in json.loads((data_root / "scenes.json").read_text())["scenes"]}
    if scene not in described:
        raise C2FError(f"{data_root}: no scene '{scene}' (it has {', '.join(described)})")
    manifest = read_manifest(data_root)
    if manifest is None:
        raise C2FError(
            f"{data_root / MANIFEST_FILE}: missing; the check reads a synthetic render's settings (python -m c2f synth)"
        )
    pattern = checked_frames(manifest["settings"])
    start = time.perf_counter()
    summary = reconstruct(
        data_root / scene,
        Path(work_dir) / scene,
        camera=parse_camera(str(data_root / "camera.json")),
        matcher="exhaustive",
        pattern=pattern,
        progress=log is not None,
        log=log,
        seed=seed,
        num_threads=num_threads,
        min_inliers=SMALL_IMAGE_MIN_INLIERS,
    )
    prepared = prepare_colmap(Path(work_dir) / scene, data_root / scene, scene, pattern=pattern)
    posed = prepared.labels
    truth = prepare_7scenes(data_root, scenes=[scene])
    rows = [truth.img_path.index(path) for path in posed.img_path]
    similarity = similarity_align(posed.position, truth.position[rows], posed.orientation, truth.orientation[rows])
    centre_error = np.linalg.norm(similarity.apply(posed.position) - truth.position[rows], axis=1)
    rotated = similarity.rotate_orientations(posed.orientation)
    extent = float(max(described[scene]["extent_m"]))
    registered = summary["registered"] / summary["images"]
    median = float(np.median(centre_error))
    return {
        "scene": scene,
        "images": summary["images"],
        "registered": summary["registered"],
        "registered_fraction": registered,
        "unregistered": len(prepared.unregistered),
        "model_sizes": summary["model_sizes"],
        "keypoints_per_image": summary["keypoints"] / max(summary["images_read"], 1),
        "extent_m": extent,
        "median_centre_error_m": median,
        "p90_centre_error_m": float(np.percentile(centre_error, 90)),
        "median_error_of_extent": median / extent,
        "median_orientation_error_deg": float(np.median(orientation_error_deg(rotated, truth.orientation[rows]))),
        "passes": bool(registered >= MIN_REGISTERED and median < MAX_MEDIAN_ERROR * extent),
        "points3D": summary["points3D"],
        "mean_reprojection_error_px": summary["mean_reprojection_error_px"],
        "camera": summary["camera"],
        "min_inliers": summary["min_inliers"],
        "seconds": time.perf_counter() - start,
    }


def checked_frames(settings: dict) -> str:
    """The glob (relative to a scene's folder) of the frames the check reconstructs: every walk's,
    or those of the first ``held_out_among`` walks where a render's settings set it."""
    among = settings.get("held_out_among", settings["sequences"])
    if among >= settings["sequences"]:
        return FRAME_PATTERN
    if among > 9:
        raise C2FError(f"held_out_among = {among}: the check reconstructs at most the first 9 walks of a scene")
    return f"seq-0[1-{among}]/*.color.png"


def sfm_check(
    preset: str = "tiny", seed: int = 0, scenes=None, num_threads: int = DETERMINISTIC_THREADS, log=print
) -> dict:
    """:func:`check_scene` for every scene (or those named in ``scenes``) of a preset's render
    (rendered into the cache if needed); COLMAP's files go to a temporary folder. With one COLMAP
    thread the scenes are checked side by side in worker processes (:mod:`c2f.pool`), one a core."""
    names = [scene_name(kind, index) for index, kind in enumerate(resolve_settings(preset)["scenes"])]
    unknown = sorted(set(scenes or ()) - set(names))
    if unknown:  # before anything is rendered
        raise C2FError(f"no scene {', '.join(unknown)} in the {preset} preset (it has {', '.join(names)})")
    data_root = ensure_rendered(preset, seed, progress=log is not None)
    checked = list(scenes or names)
    # one COLMAP thread a scene (the count that repeats exactly) leaves the other cores to the
    # other scenes: one worker process a core; COLMAP's own threads get the machine to themselves
    workers = None if num_threads == DETERMINISTIC_THREADS else 1
    rows = []
    with tempfile.TemporaryDirectory(prefix="c2f-sfm-") as work_dir, process_pool(workers, len(checked)) as pool:
        job_log = log if isinstance(pool, InProcess) else None  # workers' progress bars would interleave
        jobs = [(str(data_root), scene, work_dir, seed, num_threads, job_log) for scene in checked]
        for row in pool.map(_check_scene_job, jobs):
            rows.append(row)
            if log is not None:
                log(format_row(row))
    return {
        "preset": preset,
        "seed": seed,
        "num_threads": num_threads,
        "renderer_version": RENDERER_VERSION,
        "min_registered": MIN_REGISTERED,
        "max_median_error_of_extent": MAX_MEDIAN_ERROR,
        "scenes": rows,
        "passes": all(row["passes"] for row in rows),
    }


def _check_scene_job(job) -> dict:
    data_root, scene, work_dir, seed, num_threads, log = job
    return check_scene(data_root, scene, work_dir, seed=seed, num_threads=num_threads, log=log)


def format_row(row: dict) -> str:
    return (
        f"| {row['scene']} | {row['registered']} / {row['images']} ({row['registered_fraction']:.0%}) | "
        f"{row['keypoints_per_image']:.0f} | {100 * row['median_centre_error_m']:.1f} cm | "
        f"{100 * row['median_error_of_extent']:.2f} % of {row['extent_m']:.1f} m | "
        f"{row['median_orientation_error_deg']:.2f}° | {'yes' if row['passes'] else 'no'} |"
    )


def format_sfm_check(check: dict) -> str:
    """A Markdown table: registered frames, keypoints per frame, median centre error (absolute
    and as a share of the extent), median orientation error, pass."""
    lines = [
        f"SfM check of the {check['preset']} render (seed {check['seed']}, renderer {check['renderer_version']}): "
        f"at least "
        f"{check['min_registered']:.0%} registered and a median centre error below "
        f"{check['max_median_error_of_extent']:.0%} of the extent",
        "",
        "| scene | registered | keypoints per frame | median centre error | of the extent | median orientation error "
        "| passes |",
        "|---|---|---|---|---|---|---|",
    ]
    return "\n".join(lines + [format_row(row) for row in check["scenes"]])
