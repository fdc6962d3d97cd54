"""The writer: a render in the 7-Scenes layout, frame files, split files, labels and manifest.

**Files** (see :func:`render_dataset`): ``SCENE/seq-NN/frame-XXXXXX.color.png`` (8-bit RGB on
disk), ``.depth.png`` (16-bit millimetres of z-depth, 65535 = no hit or beyond 65.534 m),
``.pose.txt`` (4×4 camera-to-world), ``TrainSplit.txt`` / ``TestSplit.txt`` per scene, and at the
root ``camera.json``, ``scenes.json``, ``synthetic.json`` (the settings) and the labels
``train.csv`` / ``test.csv``, which are exactly what :func:`c2f.data.sevenscenes.prepare_7scenes`
makes of the folder. PNGs carry no time stamps and JSON is written with sorted keys, so the same
settings and seed give the same bytes.

Differences from the real 7-Scenes: depth is exact and registered to the colour image (the
Kinect's is noisy and from another viewpoint); images are small; scenes are boxes.
"""

import functools
import shutil
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from c2f.data.labels import write_labels
from c2f.data.sevenscenes import prepare_7scenes
from c2f.data.synthetic.camera import Camera
from c2f.data.synthetic.layouts import build_scene
from c2f.data.synthetic.photometric import Photometric
from c2f.data.synthetic.raycast import render_view
from c2f.data.synthetic.scene import Scene
from c2f.data.synthetic.seeding import LOOK_TARGETS, PHOTOMETRIC, SENSOR_NOISE, TEST_SPLIT, WALK, keyed_rng
from c2f.data.synthetic.settings import MANIFEST_FILE, read_manifest, render_manifest, resolve_settings
from c2f.data.synthetic.trajectory import camera_trajectory, look_targets
from c2f.errors import C2FError
from c2f.files import write_json
from c2f.pool import process_pool

#: Largest depth a 16-bit millimetre PNG can hold; 65535 marks "no depth".
INVALID_DEPTH = 65535
_PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 3]
#: Below this many pixels in all (about 200 ``tiny`` frames, 7 s on one core) a render stays in
#: one process by default: starting a worker costs about a second.
PARALLEL_FROM_PIXELS = 2_500_000


def render_dataset(
    out_dir,
    preset="tiny",
    seed=0,
    num_scenes=None,
    sequences=None,
    frames=None,
    width=None,
    height=None,
    photometric=None,
    progress=False,
    frame_stride=None,
    workers=None,
) -> Path:
    """Render a preset's scenes into ``out_dir`` in the 7-Scenes layout and return ``out_dir``.

    Writes ``SCENE/seq-NN/frame-XXXXXX.{color.png,depth.png,pose.txt}``, ``SCENE/TrainSplit.txt``
    and ``TestSplit.txt``, and at the root ``camera.json`` (width, height, fx, fy, cx, cy),
    ``scenes.json`` (each scene's name, kind, extent in metres, frame counts and splits),
    ``synthetic.json`` (preset, seed, settings, renderer version) and ``train.csv`` / ``test.csv``
    (the labels, as :func:`~c2f.data.sevenscenes.prepare_7scenes` reads them off the folder).
    A folder holding a previous synthetic render is replaced; one with other content is
    refused. ``workers`` processes (default: one a core, at most one a walk) render whole walks:
    numpy's many small operations per frame gain nothing from threads, and a walk's bytes come
    from its own seeded generators, so they do not depend on the process or the count.
    """
    settings = resolve_settings(preset, num_scenes, sequences, frames, width, height, photometric, frame_stride)
    out = Path(out_dir)
    _clear_previous_render(out)
    out.mkdir(parents=True, exist_ok=True)
    camera = Camera.like_7scenes(settings["width"], settings["height"])
    total = len(settings["scenes"]) * settings["sequences"] * settings["frames"]
    bar = None
    if progress:
        bar = tqdm(total=total, unit="frame", desc=f"synth {preset}", mininterval=0.5)
    numbers = range(1, settings["sequences"] + 1)
    walks = [(index, number) for index in range(len(settings["scenes"])) for number in numbers]
    positions = {}
    try:
        with _walk_pool(workers, len(walks), total * settings["width"] * settings["height"]) as pool:
            jobs = [(str(out), settings, seed, index, number) for index, number in walks]
            for walk, walk_positions in zip(walks, pool.map(_render_walk, jobs), strict=True):
                positions[walk] = walk_positions
                if bar is not None:
                    bar.update(settings["frames"])
    finally:
        if bar is not None:
            bar.close()
    described = [
        _describe_scene(out, _scene_and_targets(kind, index, seed)[0], index, seed, settings, positions)
        for index, kind in enumerate(settings["scenes"])
    ]

    write_json(out / "camera.json", camera.as_json(), indent=2, sort_keys=True)
    write_json(
        out / "scenes.json",
        {"world_frame": "metres, z up, floor or ground at z = 0", "scenes": described},
        indent=2,
        sort_keys=True,
    )
    labels = prepare_7scenes(out, scenes=[d["name"] for d in described])
    for split in ("train", "test"):
        write_labels(labels.select(split=split), out / f"{split}.csv")
    write_json(
        out / MANIFEST_FILE,
        render_manifest(preset, seed, settings, [d["name"] for d in described]),
        indent=2,
        sort_keys=True,
    )
    return out


def _walk_pool(workers, walks: int, pixels: int):
    """:func:`c2f.pool.process_pool` for the walks: by default one worker a usable core for a render
    of at least :data:`PARALLEL_FROM_PIXELS` pixels in all, else this process alone."""
    if workers is None and pixels < PARALLEL_FROM_PIXELS:
        workers = 1
    return process_pool(workers, walks)


@functools.lru_cache(maxsize=4)
def _scene_and_targets(kind: str, index: int, seed: int) -> tuple[Scene, np.ndarray]:
    """A scene and its look-at targets, built once per process (a walk of each scene needs both)."""
    scene = build_scene(kind, index, seed)
    return scene, look_targets(scene, keyed_rng(seed, index, LOOK_TARGETS))


def _render_walk(job) -> np.ndarray:
    """Every frame of walk ``number`` of scene ``index`` (one job of :func:`_walk_pool`); returns
    the camera positions."""
    out, settings, seed, index, number = job
    scene, targets = _scene_and_targets(settings["scenes"][index], index, seed)
    camera = Camera.like_7scenes(settings["width"], settings["height"])
    seq_dir = Path(out) / scene.name / f"seq-{number:02d}"
    return _render_sequence(seq_dir, scene, index, number, seed, settings, camera, camera.rays(), targets)


def _describe_scene(out: Path, scene: Scene, index: int, seed: int, settings: dict, positions: dict) -> dict:
    """One scene's split files; returns its ``scenes.json`` entry."""
    count, frames = settings["sequences"], settings["frames"]
    scene_dir = out / scene.name
    numbers = list(range(1, count + 1))
    candidates = numbers[: settings.get("held_out_among", count)]
    test_draw = keyed_rng(seed, index, TEST_SPLIT).choice(candidates, settings["test_sequences"], replace=False)
    test = sorted(int(n) for n in test_draw)
    train = [n for n in numbers if n not in test]
    walked = np.concatenate([positions[(index, number)] for number in numbers])
    for name, split in (("TrainSplit.txt", train), ("TestSplit.txt", test)):
        (scene_dir / name).write_text("".join(f"sequence{n}\n" for n in split), encoding="utf-8", newline="\n")
    info = scene.describe()
    info.update(
        {
            "sequences": count,
            "frames_per_sequence": frames,
            "frames": count * frames,
            "train_sequences": [f"seq-{n:02d}" for n in train],
            "test_sequences": [f"seq-{n:02d}" for n in test],
            "camera_extent_m": [round(float(x), 3) for x in walked.max(0) - walked.min(0)],
        }
    )
    return info


def _render_sequence(
    seq_dir: Path,
    scene: Scene,
    index: int,
    number: int,
    seed: int,
    settings: dict,
    camera: Camera,
    rays: np.ndarray,
    targets: np.ndarray,
) -> np.ndarray:
    """Every frame of sequence ``number`` of scene ``index``; returns the camera positions."""
    frames, stride = settings["frames"], settings["frame_stride"]
    seq_dir.mkdir(parents=True, exist_ok=True)
    # Every ``frame_stride``-th pose of a longer walk: a short sequence still sweeps the whole
    # scene (as a 7-Scenes sequence of ~1000 frames does), so held-out sequences revisit the
    # places the training sequences saw instead of wandering into unseen corners.
    longer_walk = camera_trajectory(scene, (frames - 1) * stride + 1, keyed_rng(seed, index, WALK, number), targets)
    poses = longer_walk[::stride]
    photo = Photometric.draw(keyed_rng(seed, index, PHOTOMETRIC, number)) if settings["photometric"] else None
    for frame, pose in enumerate(poses):
        view = render_view(scene, camera, pose, rays)
        if photo is None:
            rgb = view.rgb
        else:
            rgb = photo.apply(view.rgb, frame, frames, keyed_rng(seed, index, SENSOR_NOISE, number, frame))
        write_frame(seq_dir / f"frame-{frame:06d}", rgb, view.depth, pose)
    return poses[:, :3, 3]


def write_frame(stem: Path, rgb: np.ndarray, depth: np.ndarray, pose: np.ndarray) -> None:
    """``stem.color.png`` (8-bit, RGB on disk: OpenCV writes BGR arrays), ``stem.depth.png``
    (16-bit millimetres) and ``stem.pose.txt``."""
    cv2.imwrite(f"{stem}.color.png", cv2.cvtColor(to_uint8(rgb), cv2.COLOR_RGB2BGR), _PNG_PARAMS)
    cv2.imwrite(f"{stem}.depth.png", depth_to_millimetres(depth), _PNG_PARAMS)
    with open(f"{stem}.pose.txt", "w", encoding="utf-8", newline="\n") as handle:
        handle.write(format_pose(pose))


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8)


def depth_to_millimetres(depth: np.ndarray) -> np.ndarray:
    """z-depth in metres → 16-bit millimetres, ``INVALID_DEPTH`` where nothing was hit or too far."""
    millimetres = np.round(np.where(np.isfinite(depth), depth, 0) * 1000.0)
    valid = np.isfinite(depth) & (millimetres < INVALID_DEPTH) & (millimetres > 0)
    return np.where(valid, millimetres, INVALID_DEPTH).astype(np.uint16)


def format_pose(matrix: np.ndarray) -> str:
    """7-Scenes' pose text: four lines of four tab-separated numbers."""
    return "".join("\t".join(f"{value:.9e}" for value in row) + "\n" for row in matrix)


def _clear_previous_render(out: Path) -> None:
    """Refuse a folder with foreign content; remove a previous synthetic render's own files."""
    if not out.exists():
        return
    if not out.is_dir():
        raise C2FError(f"{out}: exists and is not a folder")
    entries = list(out.iterdir())
    if not entries:
        return
    try:
        previous = read_manifest(out)
    except C2FError as error:
        raise C2FError(f"{error}: a previous render's; remove {out} by hand") from None
    if previous is None:
        raise C2FError(
            f"{out}: folder is not empty and holds no synthetic render ({MANIFEST_FILE}); choose a new or empty folder"
        )
    for name in previous["scene_names"]:
        if (out / name).is_dir():
            shutil.rmtree(out / name)
    for file in ("camera.json", "scenes.json", "train.csv", "test.csv", MANIFEST_FILE):
        if (out / file).is_file():
            (out / file).unlink()
