"""Per-scene centroids: the "coarse" half of coarse-to-fine (paper, Sec. III-C).

For every scene, k-means splits the training positions into ``Kx`` clusters and the training
orientations into ``Kq`` clusters. The model classifies which cluster a query falls in and
regresses only the residual from that cluster's centroid, which is a much smaller quantity to
learn than the full pose in a large scene.

Two clusterings, and which path uses which (``Centroids.clustering``):

* ``"authors"``: the authors' recipe, exactly. Per scene, scikit-learn
  ``KMeans(n_clusters=K, random_state=170, n_init=10)`` (k-means++) on the *raw* training
  positions and the *raw* quaternions as the file wrote them (no sign flip, no renormalising),
  centroids in KMeans' own order; a pose's cluster is ``kmeans.predict`` of its raw vector, the
  Euclidean nearest raw centroid. Their classifiers learned these ids, so every model built from
  their weights (``c2f.official``, ``convert-official --labels``) carries these centroids, and
  the ``authors`` evaluation protocol gives it the oracle cluster by this rule.
* ``"ours"`` (what our training fits): orientations are clustered after
  :func:`c2f.geometry.align_hemisphere` and the centroids renormalised to unit length with
  ``w >= 0``; a quaternion's cluster is the largest ``|⟨q, c⟩|`` (the smallest rotation angle, so
  it does not depend on the sign of ``q``), and its training target is put on its centroid's
  hemisphere (:func:`orientation_targets`).

Why ours differs: ``q`` and ``-q`` are one rotation, but the loss compares ``q`` with
``c_q + Δq`` in R⁴, where the two signs are 2 apart; raw k-means and the Euclidean rule are
sign-sensitive too. The authors' recipe is consistent on their own files: every label has
``w >= 0``, and under their raw k-means no training row of theirs has ``⟨q, c⟩ < 0`` with its
own centroid. Ours must also accept label files of either sign (COLMAP, other tools, our
renderer), so it makes the clusters, the ids and the targets independent of the sign a file
wrote. The price is other centroids wherever a scene's rotations spread far enough that the
alignment flips some of them (about the principal axis): on the authors' labels the positions
agree everywhere, but StMarysChurch (551 of 1,487 training quaternions flipped) gets a different
set, ShopFacade (2 flipped) the same set with two ids swapped, redkitchen (33) centroids 2–4°
off. Their weights must therefore always get their recipe, never ours.

Both fit on training rows only and are saved as plain arrays (``.npz`` or ``.json``), never as
pickles; the authors' test code refits k-means on *test* labels when no file is given. k-means
takes an explicit ``n_init`` so results do not depend on the library version's default.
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
CLUSTERINGS = ("ours", "authors")  # see the module docstring


@dataclass
class Centroids:
    """Cluster centres of every scene: ``position`` S×Kx×3 (metres), ``orientation`` S×Kq×4
    (unit for ``clustering="ours"``; raw k-means means for ``"authors"``), and the recipe that
    made them, which also fixes how a pose is assigned to a cluster (module docstring)."""

    scene_names: list[str]
    position: np.ndarray
    orientation: np.ndarray
    clustering: str = "ours"

    def __post_init__(self):
        check_clustering(self.clustering)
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
            "clustering": self.clustering,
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
            clustering = str(data.get("clustering", "ours"))  # files before the authors' recipe: ours
            return cls(scenes, position, orientation, clustering)
        except (KeyError, TypeError, ValueError) as error:
            raise C2FError(f"{source}: not a centroids file ({error})") from None

    def save(self, path) -> Path:
        """Write ``.json`` (readable) or ``.npz`` (compact), chosen by the file's suffix."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".npz":
            np.savez(
                path,
                scene_names=np.array(self.scene_names),
                position=self.position,
                orientation=self.orientation,
                clustering=np.array(self.clustering),
            )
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
                    arrays = {key: data[key] for key in data.files}
                    if "clustering" in arrays:
                        arrays["clustering"] = str(arrays["clustering"])
                    return cls.from_dict(arrays, str(path))
            except (OSError, ValueError) as error:
                raise C2FError(f"{path}: cannot read centroids ({error})") from None
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise C2FError(f"{path}: cannot read centroids ({error})") from None
        return cls.from_dict(data, str(path))


def check_clustering(clustering: str) -> str:
    if clustering not in CLUSTERINGS:
        raise C2FError(f"unknown clustering '{clustering}': choose one of {', '.join(CLUSTERINGS)}")
    return clustering


def _kmeans(points: np.ndarray, clusters: int) -> np.ndarray:
    from sklearn.cluster import KMeans

    return KMeans(n_clusters=clusters, random_state=RANDOM_STATE, n_init=N_INIT).fit(points).cluster_centers_


def fit_centroids(
    labels: Labels,
    position_clusters: int,
    orientation_clusters: int,
    scene_names: list[str] | None = None,
    clustering: str = "ours",
) -> Centroids:
    """One k-means per scene on the training rows of ``labels`` (rows of other splits are ignored).

    ``scene_names`` fixes the scene order (default: the sorted names in ``labels``); every one of
    them needs at least ``max(Kx, Kq)`` training rows. ``K = 0`` gives empty centroid arrays,
    the plain MS-Transformer. ``clustering``: ``"ours"`` (hemisphere-aligned, unit centroids) or
    ``"authors"`` (raw vectors, KMeans' order: the ids the authors' classifiers learned).
    """
    check_clustering(clustering)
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
        if orientation_clusters and clustering == "authors":
            orientations[s] = _kmeans(train.raw_orientation[rows], orientation_clusters)
        elif orientation_clusters:
            aligned = align_hemisphere(train.orientation[rows])
            orientations[s] = _canonical_sign(normalize_quaternion(_kmeans(aligned, orientation_clusters)))
    return Centroids(names, positions, orientations, clustering)


def _canonical_sign(quaternions: np.ndarray) -> np.ndarray:
    return np.where(quaternions[:, :1] < 0, -quaternions, quaternions)


def assign_clusters(labels: Labels, centroids: Centroids) -> tuple[np.ndarray, np.ndarray]:
    """Nearest centroid of each row's own scene: ``(position_ids, orientation_ids)``, int64.

    Positions by Euclidean distance. Orientations by the rule of ``centroids.clustering``:
    ``"ours"``, the largest ``|⟨q, c⟩|`` (smallest angle, sign-invariant); ``"authors"``, the
    Euclidean nearest centroid to the raw quaternion (their ``kmeans.predict``, sign-sensitive).
    With ``K = 0`` the ids are all zero and carry no meaning.
    """
    scene_ids = labels.scene_ids(centroids.scene_names)
    position_ids = np.zeros(len(labels), dtype=np.int64)
    orientation_ids = np.zeros(len(labels), dtype=np.int64)
    if centroids.position_clusters:
        distances = np.linalg.norm(labels.position[:, None, :] - centroids.position[scene_ids], axis=2)
        position_ids = np.argmin(distances, axis=1)
    if centroids.orientation_clusters and centroids.clustering == "authors":
        distances = np.linalg.norm(labels.raw_orientation[:, None, :] - centroids.orientation[scene_ids], axis=2)
        orientation_ids = np.argmin(distances, axis=1)
    elif centroids.orientation_clusters:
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
    :func:`assign_clusters`'s. Under the authors' clustering the target is the label with its
    own sign, as their loss compares it.
    """
    if centroids is None or not centroids.orientation_clusters:
        return canonical_quaternion(labels.orientation)
    if centroids.clustering == "authors":
        return labels.orientation.copy()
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
