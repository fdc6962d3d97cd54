"""Per-scene centroids: the "coarse" half of coarse-to-fine (paper, Sec. III-C).

For every scene, k-means splits the training positions into ``Kx`` clusters and the training
orientations into ``Kq`` clusters. The model classifies which cluster a query falls in and
regresses only the residual from that cluster's centroid, which is a much smaller quantity to
learn than the full pose in a large scene.

Differences from the authors' code, and why:

* Orientations are clustered after :func:`c2f.geometry.align_hemisphere`: ``q`` and ``-q`` are
  the same rotation, and raw k-means would put them far apart (the authors cluster raw
  quaternions; on their labels, where ``w >= 0``, this rarely matters, but it can split one
  rotation into two clusters near ``w = 0``). Orientation centroids are renormalised to unit
  length, because the mean of unit quaternions is shorter than one.
* Orientation cluster membership uses ``|⟨q, c⟩|`` (largest absolute dot product, i.e. the
  smallest rotation angle to the centroid), so it does not depend on the sign of ``q``.
* The training target of a quaternion is put on its centroid's hemisphere
  (:func:`orientation_targets`). The authors compare the label with its own sign, so a label
  whose sign disagrees with its centroid asks the head for a residual of length ≈ 2 instead of
  ≈ 0.2 (on their own labels: 46 redkitchen and 45 St Mary's training rows).
* Centroids are fitted on training rows only and saved as plain arrays (``.npz`` or ``.json``),
  never as pickles; the authors refit k-means on *test* labels when no file is given.

k-means uses scikit-learn with ``random_state=170`` (the authors' value) and an explicit
``n_init`` so results do not depend on the library version's default.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from c2f.data.labels import Labels
from c2f.errors import C2FError
from c2f.files import write_json
from c2f.geometry import (
    align_hemisphere,
    align_to,
    canonical_quaternion,
    normalize_quaternion,
    orientation_error_deg,
    position_error,
)

RANDOM_STATE = 170
N_INIT = 10


@dataclass
class Centroids:
    """Cluster centres of every scene: ``position`` S×Kx×3 (metres), ``orientation`` S×Kq×4 (unit)."""

    scene_names: list[str]
    position: np.ndarray
    orientation: np.ndarray

    def __post_init__(self):
        self.scene_names = list(self.scene_names)
        self.position = np.asarray(self.position, dtype=np.float64)
        self.orientation = np.asarray(self.orientation, dtype=np.float64)
        scenes = len(self.scene_names)
        if self.position.ndim != 3 or self.position.shape[0] != scenes or self.position.shape[2] != 3:
            raise ValueError(f"position centroids must be {scenes}×Kx×3, got {self.position.shape}")
        if self.orientation.ndim != 3 or self.orientation.shape[0] != scenes or self.orientation.shape[2] != 4:
            raise ValueError(f"orientation centroids must be {scenes}×Kq×4, got {self.orientation.shape}")

    @property
    def position_clusters(self) -> int:
        return self.position.shape[1]

    @property
    def orientation_clusters(self) -> int:
        return self.orientation.shape[1]

    def to_dict(self) -> dict:
        return {
            "scene_names": self.scene_names,
            "position": self.position.tolist(),
            "orientation": self.orientation.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "<centroids>") -> Centroids:
        try:
            scenes = list(data["scene_names"])
            position = np.asarray(data["position"], dtype=np.float64)
            orientation = np.asarray(data["orientation"], dtype=np.float64)
            if position.size == 0:
                position = position.reshape(len(scenes), 0, 3)
            if orientation.size == 0:
                orientation = orientation.reshape(len(scenes), 0, 4)
            return cls(scenes, position, orientation)
        except (KeyError, TypeError, ValueError) as error:
            raise C2FError(f"{source}: not a centroids file ({error})") from None

    def save(self, path) -> Path:
        """Write ``.json`` (readable) or ``.npz`` (compact), chosen by the file's suffix."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".npz":
            np.savez(path, scene_names=np.array(self.scene_names), position=self.position, orientation=self.orientation)
        elif path.suffix == ".json":
            write_json(path, self.to_dict())
        else:
            raise C2FError(f"{path}: centroids are saved as .json or .npz, not '{path.suffix}'")
        return path

    @classmethod
    def load(cls, path) -> Centroids:
        path = Path(path)
        if not path.is_file():
            raise C2FError(f"{path}: centroids file not found")
        if path.suffix == ".npz":
            try:
                with np.load(path, allow_pickle=False) as data:
                    return cls.from_dict({key: data[key] for key in data.files}, str(path))
            except (OSError, ValueError) as error:
                raise C2FError(f"{path}: cannot read centroids ({error})") from None
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise C2FError(f"{path}: cannot read centroids ({error})") from None
        return cls.from_dict(data, str(path))


def _kmeans(points: np.ndarray, clusters: int) -> np.ndarray:
    from sklearn.cluster import KMeans

    return KMeans(n_clusters=clusters, random_state=RANDOM_STATE, n_init=N_INIT).fit(points).cluster_centers_


def fit_centroids(
    labels: Labels, position_clusters: int, orientation_clusters: int, scene_names: list[str] | None = None
) -> Centroids:
    """One k-means per scene on the training rows of ``labels`` (rows of other splits are ignored).

    ``scene_names`` fixes the scene order (default: the sorted names in ``labels``); every one of
    them needs at least ``max(Kx, Kq)`` training rows. ``K = 0`` gives empty centroid arrays,
    the plain MS-Transformer.
    """
    if position_clusters < 0 or orientation_clusters < 0:
        raise C2FError(f"cluster counts must be >= 0, got Kx={position_clusters}, Kq={orientation_clusters}")
    train = labels.select(split="train") if "train" in set(labels.split) else None
    if train is None or len(train) == 0:
        raise C2FError(f"{labels.source}: no training rows to fit centroids on (centroids never use test rows)")
    names = train.scene_names if scene_names is None else list(scene_names)
    scene_ids = train.scene_ids(names)
    positions = np.zeros((len(names), position_clusters, 3))
    orientations = np.zeros((len(names), orientation_clusters, 4))
    for s, name in enumerate(names):
        rows = scene_ids == s
        count = int(rows.sum())
        needed = max(position_clusters, orientation_clusters)
        if count < needed:
            raise C2FError(
                f"{labels.source}: scene '{name}' has {count} training row(s), "
                f"fewer than the {needed} clusters asked for (Kx={position_clusters}, "
                f"Kq={orientation_clusters})"
            )
        if position_clusters:
            positions[s] = _kmeans(train.position[rows], position_clusters)
        if orientation_clusters:
            aligned = align_hemisphere(train.orientation[rows])
            orientations[s] = _canonical_sign(normalize_quaternion(_kmeans(aligned, orientation_clusters)))
    return Centroids(names, positions, orientations)


def _canonical_sign(quaternions: np.ndarray) -> np.ndarray:
    return np.where(quaternions[:, :1] < 0, -quaternions, quaternions)


def assign_clusters(labels: Labels, centroids: Centroids) -> tuple[np.ndarray, np.ndarray]:
    """Nearest centroid of each row's own scene: ``(position_ids, orientation_ids)``, int64.

    Positions by Euclidean distance; orientations by the largest ``|⟨q, c⟩|`` (smallest angle,
    sign-invariant). With ``K = 0`` the ids are all zero and carry no meaning.
    """
    scene_ids = labels.scene_ids(centroids.scene_names)
    position_ids = np.zeros(len(labels), dtype=np.int64)
    orientation_ids = np.zeros(len(labels), dtype=np.int64)
    if centroids.position_clusters:
        distances = np.linalg.norm(labels.position[:, None, :] - centroids.position[scene_ids], axis=2)
        position_ids = np.argmin(distances, axis=1)
    if centroids.orientation_clusters:
        similarity = np.abs(np.einsum("nd,nkd->nk", labels.orientation, centroids.orientation[scene_ids]))
        orientation_ids = np.argmax(similarity, axis=1)
    return position_ids.astype(np.int64), orientation_ids.astype(np.int64)


def orientation_targets(
    labels: Labels, centroids: Centroids | None = None, orientation_ids: np.ndarray | None = None
) -> np.ndarray:
    """The quaternion of each row as training compares it with the prediction (N×4, unit).

    The orientation head predicts ``c_q + Δq`` and the loss measures ``||q − (c_q + Δq)||``,
    which is 2 apart for ``q`` and ``-q`` although they are one rotation. So every target is put
    on the hemisphere of its assigned centroid (``⟨q, c_q⟩ >= 0``): the residual to learn is then
    the short one, whatever sign the label file used. Without orientation clusters (``Kq = 0``,
    the plain MS-Transformer) the target is :func:`c2f.geometry.canonical_quaternion` (``w >= 0``).
    Negating any label quaternion changes nothing here. ``orientation_ids`` default to
    :func:`assign_clusters`'s.
    """
    if centroids is None or not centroids.orientation_clusters:
        return canonical_quaternion(labels.orientation)
    if orientation_ids is None:
        orientation_ids = assign_clusters(labels, centroids)[1]
    scene_ids = labels.scene_ids(centroids.scene_names)
    return align_to(labels.orientation, centroids.orientation[scene_ids, orientation_ids])


@dataclass
class ClusterTargets:
    """Per row of a labels table, what training needs of the centroids: the nearest position and
    orientation cluster of the row's scene, and the quaternion as the loss compares it
    (:func:`orientation_targets`). ``scene_names`` is the centroids' scene order."""

    scene_names: list[str]
    position_cluster: np.ndarray  # (N,) int64
    orientation_cluster: np.ndarray  # (N,) int64
    orientation: np.ndarray  # (N, 4) unit quaternions

    def __len__(self) -> int:
        return len(self.position_cluster)


def cluster_targets(labels: Labels, centroids: Centroids) -> ClusterTargets:
    """:class:`ClusterTargets` of every row of ``labels`` under ``centroids``."""
    position_ids, orientation_ids = assign_clusters(labels, centroids)
    return ClusterTargets(
        centroids.scene_names, position_ids, orientation_ids, orientation_targets(labels, centroids, orientation_ids)
    )


def quantisation_error(labels: Labels, centroids: Centroids) -> tuple[np.ndarray, np.ndarray]:
    """Distance (m) and angle (°) of each row to its nearest centroid: what the residual heads must learn.

    Needs ``Kx, Kq >= 1`` (with no clusters there is no centroid to be near).
    """
    if not (centroids.position_clusters and centroids.orientation_clusters):
        raise ValueError("quantisation_error needs at least one position and one orientation cluster")
    position_ids, orientation_ids = assign_clusters(labels, centroids)
    scene_ids = labels.scene_ids(centroids.scene_names)
    position = position_error(labels.position, centroids.position[scene_ids, position_ids])
    orientation = orientation_error_deg(labels.orientation, centroids.orientation[scene_ids, orientation_ids])
    return position, orientation
