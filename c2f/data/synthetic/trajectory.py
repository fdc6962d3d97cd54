"""Camera trajectories: hand-held walks through a scene's free space.

Cameras walk like a hand-held camera: a smooth spline through random waypoints in the free space
(kept :attr:`~c2f.data.synthetic.scene.WalkSpace.margin` away from walls and furniture), equal
steps between frames, the heading turning towards look-at targets (at most
:data:`MAX_TURN_PER_FRAME` per frame), small pitch and roll, a slowly drifting height. Each scene
has several such sequences; whole sequences are held out for testing, as in 7-Scenes.
"""

import math

import numpy as np

from c2f.data.synthetic.camera import look_rotation
from c2f.data.synthetic.scene import Scene, WalkSpace

#: Largest heading change per frame that a look-at keyframe may ask for (radians).
MAX_TURN_PER_FRAME = math.radians(5.0)


def _catmull_rom(points: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Uniform Catmull-Rom spline through ``points`` (K×D), evaluated at ``params`` in [0, K-1]."""
    padded = np.concatenate([2 * points[:1] - points[1:2], points, 2 * points[-1:] - points[-2:-1]])
    i = np.clip(np.floor(params).astype(np.int64), 0, len(points) - 2)
    s = (params - i)[:, None]
    p0, p1, p2, p3 = padded[i], padded[i + 1], padded[i + 2], padded[i + 3]
    return 0.5 * (2 * p1 + (p2 - p0) * s + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2 + (3 * p1 - p0 - 3 * p2 + p3) * s**3)


def _smooth_noise(count: int, rng: np.random.Generator, knots_every: float) -> np.ndarray:
    """A smooth random curve in about [-1, 1] over ``count`` frames (spline through random knots)."""
    knots = max(2, int(math.ceil(count / knots_every)) + 1)
    values = rng.uniform(-1, 1, (knots, 1))
    return _catmull_rom(values, np.linspace(0, knots - 1, count))[:, 0]


def _smooth(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing over frames (edges padded with the end values)."""
    radius = int(math.ceil(3 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    padded = np.concatenate([np.full(radius, values[0]), values, np.full(radius, values[-1])])
    return np.convolve(padded, kernel / kernel.sum(), mode="valid")


def _next_waypoint(walk: WalkSpace, waypoints: list, rng: np.random.Generator, count: int = 256):
    """A random free point at least a quarter of the scene away from the last waypoint, joined
    to it by a free straight segment, preferably without a hairpin turn (> ~110°); None if
    none of ``count`` candidates qualifies."""
    last = waypoints[-1]
    candidates = rng.uniform(walk.lo, walk.hi, (count, 2))
    offset = candidates - last
    step = np.linalg.norm(offset, axis=1)
    ok = (step >= 0.25 * walk.size) & walk.is_free(candidates)
    index = np.nonzero(ok)[0]
    if len(index) == 0:
        return None
    along = np.linspace(0, 1, 25)
    segments = last + along[None, :, None] * offset[index, None, :]
    index = index[walk.is_free(segments.reshape(-1, 2)).reshape(len(index), -1).all(axis=1)]
    if len(index) == 0:
        return None
    if len(waypoints) >= 2:
        before = last - waypoints[-2]
        gentle = index[offset[index] @ before >= -0.35 * np.linalg.norm(before) * step[index]]
        if len(gentle):
            index = gentle
    return candidates[index[0]]


def look_targets(scene: Scene, rng: np.random.Generator, count: int = 5) -> np.ndarray:
    """A scene's points of interest (count×3): the places every sequence of the scene looks at.

    People filming a room keep pointing the camera at the same things; sharing the look-at
    targets between sequences gives the held-out sequences viewpoints (position *and* heading)
    that the training sequences also saw, as in 7-Scenes, instead of headings drawn afresh.
    """
    return rng.uniform(scene.walk.look_lo, scene.walk.look_hi, (count, 3))


def camera_trajectory(
    scene: Scene, frames: int, rng: np.random.Generator, targets: np.ndarray | None = None
) -> np.ndarray:
    """Camera-to-world poses (frames×4×4) of a handheld walk through the scene's free space.

    With ``targets`` (see :func:`look_targets`) each waypoint looks at one of them, jittered by
    5% of the scene's size; without, at a random point of the look-at box.

    A spline through random waypoints, each reachable from the previous by a straight free
    segment, is resampled at equal arc length (``walk.step`` metres apart). The camera looks
    towards random targets at least ``walk.min_view`` away, interpolated smoothly, with small
    pitch, a little roll and handheld wobble; the height drifts smoothly.
    """
    walk = scene.walk
    length = walk.step * (frames - 1)
    points, dense_params, dense, arc = _plan_path(scene, length, rng)
    wanted = np.linspace(0, min(length, arc[-1]), frames)
    params = np.interp(wanted, arc, dense_params)
    xy = _catmull_rom(points, params)
    key_arc = np.interp(np.arange(len(points)), dense_params, arc)
    mean_height = rng.uniform(*walk.heights)
    yaws, pitches = _keyframe_headings(walk, points, key_arc, mean_height, targets, rng)
    yaw = _smooth(np.interp(wanted, key_arc, yaws), 3.0) + math.radians(4) * _smooth_noise(frames, rng, 12)
    pitch = np.clip(_smooth(np.interp(wanted, key_arc, pitches), 3.0), math.radians(-20), math.radians(12))
    pitch = pitch + math.radians(3) * _smooth_noise(frames, rng, 10)
    roll = math.radians(3) * _smooth_noise(frames, rng, 15)
    low, high = walk.heights
    height = np.clip(mean_height + 0.5 * (high - low) * 0.5 * _smooth_noise(frames, rng, 20), low, high)
    poses = np.zeros((frames, 4, 4))
    poses[:, :3, :3] = look_rotation(yaw, pitch, roll)
    poses[:, :2, 3] = xy
    poses[:, 2, 3] = height
    poses[:, 3, 3] = 1.0
    return poses


def _plan_path(scene: Scene, length: float, rng: np.random.Generator):
    """The longest of up to 40 planned paths, the first one at least ``length`` long if any:
    (waypoints, spline parameters of the dense samples, dense samples, their arc length)."""
    walk = scene.walk
    best = None
    for _attempt in range(40):
        starts = rng.uniform(walk.lo, walk.hi, (500, 2))
        free = np.nonzero(walk.is_free(starts))[0]
        if len(free) == 0:
            raise RuntimeError(f"no free space for the camera in scene {scene.name}")
        points = _waypoints(walk, starts[free[0]], length, rng)
        if len(points) < 2:
            continue
        points = _free_prefix(walk, points)
        if points is None:
            continue
        dense_params = _dense_params(points)
        dense = _catmull_rom(points, dense_params)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
        if best is None or arc[-1] > best[3][-1]:
            best = (points, dense_params, dense, arc)
        if arc[-1] >= length:
            break
    if best is None:
        raise RuntimeError(f"could not plan a camera path in scene {scene.name}")
    return best


def _waypoints(walk: WalkSpace, start: np.ndarray, length: float, rng: np.random.Generator) -> np.ndarray:
    """Waypoints from ``start`` until they cover 5% more than ``length`` (at most 60)."""
    waypoints = [start]
    travelled = 0.0
    while travelled < length * 1.05 and len(waypoints) < 60:
        candidate = _next_waypoint(walk, waypoints, rng)
        if candidate is None:
            break
        travelled += float(np.linalg.norm(candidate - waypoints[-1]))
        waypoints.append(candidate)
    return np.array(waypoints)


def _dense_params(points: np.ndarray) -> np.ndarray:
    """Spline parameters of 200 samples per leg between ``points``."""
    return np.linspace(0, len(points) - 1, 200 * (len(points) - 1) + 1)


def _free_prefix(walk: WalkSpace, points: np.ndarray) -> np.ndarray | None:
    """``points``, or the waypoints before the first leg whose spline cuts through an obstacle;
    None if not even the first leg is free."""
    dense_params = _dense_params(points)
    blocked = np.nonzero(~walk.is_free(_catmull_rom(points, dense_params), 0.7 * walk.margin))[0]
    if len(blocked) == 0:
        return points
    keep = int(dense_params[blocked[0]])  # waypoints 0..keep are reached freely
    if keep < 1:
        return None
    points = points[: keep + 1]
    # the shorter spline bends differently near its new end: check it again
    if not np.all(walk.is_free(_catmull_rom(points, _dense_params(points)), 0.7 * walk.margin)):
        return None
    return points


def _keyframe_headings(walk: WalkSpace, points, key_arc, mean_height, targets, rng: np.random.Generator):
    """Heading and pitch (radians) of each waypoint towards its look-at target.

    Each keyframe's turn is limited to :data:`MAX_TURN_PER_FRAME` per frame of the leg before it;
    headings are then interpolated linearly in arc length and smoothed, and a Gaussian average of
    a rate-limited curve stays rate-limited.
    """
    size = walk.size
    yaws, pitches = [], []
    for k, point in enumerate(points):
        for attempt in range(100):
            if targets is not None and attempt < 50:
                target = targets[rng.integers(len(targets))] + rng.normal(0.0, 0.05 * size, 3) * [1, 1, 0.3]
            else:
                target = rng.uniform(walk.look_lo, walk.look_hi)
            offset = target[:2] - point
            if np.linalg.norm(offset) >= walk.min_view:
                break
        yaw = math.atan2(offset[1], offset[0])
        if yaws:
            turn = (yaw - yaws[-1] + math.pi) % (2 * math.pi) - math.pi
            limit = MAX_TURN_PER_FRAME * max((key_arc[k] - key_arc[k - 1]) / walk.step, 1.0)
            yaw = yaws[-1] + float(np.clip(turn, -limit, limit))
        yaws.append(yaw)
        pitches.append(math.atan2(target[2] - mean_height, np.linalg.norm(offset)))
    return yaws, pitches
