"""The torch ``Dataset`` over a labels table, and its image transforms (OpenCV and numpy only).

An item is a dict: ``image`` (3×crop×crop float32, RGB, ImageNet-normalised), ``pose`` (7 float32
[x, y, z, qw, qx, qy, qz], q on its centroid's hemisphere, see
:func:`c2f.clustering.orientation_targets`), ``scene`` (index into ``dataset.scene_names``),
``position_cluster`` / ``orientation_cluster`` (with cluster targets) and ``index`` (the row).

The transforms are the authors' torchvision pipelines rewritten with OpenCV, so the project does
not depend on torchvision: train = shorter side to ``resize`` (256) → random ``crop`` (224) →
colour jitter (brightness, contrast, saturation 0.5, hue 0.2) → normalise; test = resize →
centre crop → normalise. Every random draw uses torch's generator, so ``torch.manual_seed``
makes a run repeatable and DataLoader workers draw different crops.

Differences from the authors' (torchvision) pipeline:

* Shrinking uses ``cv2.INTER_AREA``, enlarging ``cv2.INTER_LINEAR``: OpenCV's bilinear filter
  does not antialias like torchvision's PIL path, and the area filter is its closest match.
  Pixel values differ slightly; the geometry (sizes, crop offsets) is torchvision's exactly.
* Colour jitter works on floats in [0, 1] and clips after each step, where PIL rounds to 8 bits;
  the factors, their ranges and the random order of the four steps are torchvision's.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from c2f.data import IMAGENET_MEAN, IMAGENET_STD
from c2f.data.labels import Labels, check_images_exist, read_labels
from c2f.errors import C2FError
from c2f.geometry import canonical_quaternion

# the normalisation the ImageNet weights expect, defined once in c2f.data
_MEAN = np.array(IMAGENET_MEAN, dtype=np.float32)
_STD = np.array(IMAGENET_STD, dtype=np.float32)
# as 3×1×1 columns: normalising channel planes in place is 7× faster than broadcasting over H×W×3
_MEAN_PLANES = _MEAN.reshape(3, 1, 1)
_STD_PLANES = _STD.reshape(3, 1, 1)
#: ITU-R 601 luma weights, as torchvision's ``rgb_to_grayscale`` uses them.
GRAY_WEIGHTS = np.array([0.2989, 0.587, 0.114], dtype=np.float32)
DEFAULT_JITTER = (0.5, 0.5, 0.5, 0.2)


# ----------------------------------------------------------------------------- geometry of images


def resized_size(height: int, width: int, size: int) -> tuple[int, int]:
    """``(new_height, new_width)`` with the shorter side ``size`` (torchvision's ``Resize(int)``:
    the longer side is ``int(size · long / short)``, truncated)."""
    if width <= height:
        return int(size * height / width), size
    return size, int(size * width / height)


def resize_shorter_side(image: np.ndarray, size: int) -> np.ndarray:
    """Resize an H×W×C image so its shorter side is ``size`` pixels (area filter when shrinking)."""
    height, width = image.shape[:2]
    new_height, new_width = resized_size(height, width, size)
    if (new_height, new_width) == (height, width):
        return image
    shrinking = new_height * new_width < height * width
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(image, (new_width, new_height), interpolation=interpolation)


def _check_crop(image: np.ndarray, size: int) -> None:
    height, width = image.shape[:2]
    if height < size or width < size:
        raise ValueError(f"cannot crop {size}×{size} from a {height}×{width} image")


def center_crop(image: np.ndarray, size: int) -> np.ndarray:
    """The central ``size``×``size`` window; offsets ``round((H − size) / 2)`` as torchvision's."""
    _check_crop(image, size)
    height, width = image.shape[:2]
    top = int(round((height - size) / 2.0))
    left = int(round((width - size) / 2.0))
    return image[top : top + size, left : left + size]


def random_crop(image: np.ndarray, size: int, generator: torch.Generator | None = None) -> np.ndarray:
    """A ``size``×``size`` window at a uniformly random offset (top first, then left, as torchvision)."""
    _check_crop(image, size)
    height, width = image.shape[:2]
    top = int(torch.randint(0, height - size + 1, (1,), generator=generator))
    left = int(torch.randint(0, width - size + 1, (1,), generator=generator))
    return image[top : top + size, left : left + size]


# ----------------------------------------------------------------------------- colour jitter


def grayscale(image: np.ndarray) -> np.ndarray:
    """H×W×1 luma of an RGB float image."""
    return (image @ GRAY_WEIGHTS)[..., None]


def _blend(image: np.ndarray, other, factor: float) -> np.ndarray:
    # factor * image + (1 - factor) * other, clipped: the same float32 operations, in place
    blended = (factor * image).astype(np.float32, copy=False)
    blended += (1.0 - factor) * other
    return np.clip(blended, 0.0, 1.0, out=blended)


def adjust_brightness(image: np.ndarray, factor: float) -> np.ndarray:
    """Scale every value by ``factor`` (blend with black)."""
    return _blend(image, 0.0, factor)


def adjust_contrast(image: np.ndarray, factor: float) -> np.ndarray:
    """Blend with the image's mean grey level (one number for the whole image)."""
    return _blend(image, float(grayscale(image).mean()), factor)


def adjust_saturation(image: np.ndarray, factor: float) -> np.ndarray:
    """Blend with the image's own greyscale version (pixel by pixel)."""
    return _blend(image, grayscale(image), factor)


def adjust_hue(image: np.ndarray, shift: float) -> np.ndarray:
    """Rotate every pixel's hue by ``shift`` turns (``0.5`` takes red to cyan), keeping S and V."""
    if not -0.5 <= shift <= 0.5:
        raise ValueError(f"hue shift must be in [-0.5, 0.5] turns, got {shift}")
    hsv = cv2.cvtColor(np.ascontiguousarray(image, dtype=np.float32), cv2.COLOR_RGB2HSV)
    hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * shift, 360.0)  # OpenCV's float hue is in degrees
    return np.clip(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), 0.0, 1.0)


class ColorJitter:
    """torchvision-style colour jitter on RGB float images in [0, 1].

    ``brightness``, ``contrast``, ``saturation`` = j draw a factor uniformly in
    ``[max(0, 1 − j), 1 + j]``; ``hue`` = h draws a shift uniformly in ``[−h, h]`` turns
    (``h <= 0.5``). The four adjustments run in a random order (``torch.randperm(4)``). A zero
    component is skipped and draws no number, as in torchvision.
    """

    def __init__(self, brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0):
        for name, value in (("brightness", brightness), ("contrast", contrast), ("saturation", saturation)):
            if value < 0:
                raise C2FError(f"colour jitter {name} must be >= 0, got {value}")
        if not 0 <= hue <= 0.5:
            raise C2FError(f"colour jitter hue must be in [0, 0.5], got {hue}")
        self.ranges = [
            (max(0.0, 1.0 - brightness), 1.0 + brightness) if brightness else None,
            (max(0.0, 1.0 - contrast), 1.0 + contrast) if contrast else None,
            (max(0.0, 1.0 - saturation), 1.0 + saturation) if saturation else None,
            (-hue, hue) if hue else None,
        ]
        self.steps = [adjust_brightness, adjust_contrast, adjust_saturation, adjust_hue]

    def draw(self, generator: torch.Generator | None = None) -> tuple[list[int], list[float | None]]:
        """The order of the four steps and each step's factor (``None``: step skipped)."""
        order = torch.randperm(4, generator=generator).tolist()
        factors = []
        for span in self.ranges:
            if span is None:
                factors.append(None)
            else:
                low, high = span
                factors.append(low + (high - low) * float(torch.rand(1, generator=generator)))
        return order, factors

    def __call__(self, image: np.ndarray, generator: torch.Generator | None = None) -> np.ndarray:
        order, factors = self.draw(generator)
        for step in order:
            if factors[step] is not None:
                image = self.steps[step](image, factors[step])
        return image


# ----------------------------------------------------------------------------- normalisation


def normalize(image: np.ndarray) -> torch.Tensor:
    """H×W×3 RGB float image in [0, 1] → 3×H×W float32 tensor ``(x − mean) / std``."""
    planes = np.array(np.asarray(image).transpose(2, 0, 1), dtype=np.float32, order="C")  # a copy, always
    planes -= _MEAN_PLANES  # the same float32 subtraction and division as (image - mean) / std
    planes /= _STD_PLANES
    return torch.from_numpy(planes)


def denormalize(image_tensor) -> np.ndarray:
    """3×H×W normalised image (tensor or array) → H×W×3 RGB uint8, for showing in notebooks."""
    if isinstance(image_tensor, torch.Tensor):
        image_tensor = image_tensor.detach().cpu().float().numpy()
    image = np.asarray(image_tensor, dtype=np.float32)
    if image.ndim != 3 or image.shape[0] != 3:
        raise ValueError(f"denormalize takes a 3×H×W image, got shape {image.shape}")
    rgb = image.transpose(1, 2, 0) * _STD + _MEAN
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


class PoseTransform:
    """The train (random crop + jitter) or test (centre crop) pipeline: RGB uint8 H×W×3 → 3×crop×crop."""

    def __init__(self, train: bool, resize: int = 256, crop: int = 224, jitter=DEFAULT_JITTER):
        if crop < 1 or resize < crop:
            raise C2FError(f"image sizes: need 1 <= crop <= resize, got resize {resize}, crop {crop}")
        if len(jitter) != 4:
            raise C2FError(f"colour jitter needs 4 values (brightness, contrast, saturation, hue), got {jitter}")
        self.train = bool(train)
        self.resize = int(resize)
        self.crop = int(crop)
        self.jitter = ColorJitter(*jitter) if train else None

    def __call__(self, image: np.ndarray, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.augment(self.resized(image), generator)

    def resized(self, image: np.ndarray) -> np.ndarray:
        """The deterministic first step: the shorter side resized to ``resize`` (uint8 stays uint8)."""
        return resize_shorter_side(image, self.resize)

    def augment(self, image: np.ndarray, generator: torch.Generator | None = None) -> torch.Tensor:
        """The rest, from a :meth:`resized` image: the crop, the jitter (training), normalisation."""
        if self.train:
            image = random_crop(image, self.crop, generator)
        else:
            image = center_crop(image, self.crop)
        image = image.astype(np.float32) / 255.0
        if self.jitter is not None:
            image = self.jitter(image, generator)
        return normalize(image)

    def __repr__(self) -> str:
        kind = "train" if self.train else "test"
        return f"PoseTransform({kind}, resize={self.resize}, crop={self.crop})"


# ----------------------------------------------------------------------------- the dataset


def read_rgb(path: Path) -> np.ndarray | None:
    """H×W×3 RGB uint8 of an image file, or ``None`` when OpenCV cannot decode it."""
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    except (OSError, cv2.error):
        return None
    if image is None:
        return None
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class PoseDataset(Dataset):
    """Images and poses of a labels table under ``data_root``.

    ``labels`` is a table or a CSV path (read with :func:`~c2f.data.labels.read_labels`);
    ``split`` keeps one split. ``scene_names`` fixes the scene order, i.e. what ``scene`` index
    means: by default the targets' scene names when ``targets`` are given (the model's order),
    else the table's sorted unique names (the authors' convention). Every row's scene must be
    among them. ``targets`` (:func:`c2f.clustering.cluster_targets` of the same rows) add each
    row's position / orientation cluster and put its quaternion on its centroid's hemisphere;
    without them the quaternion is made canonical (w >= 0), so the label file's sign never
    matters. Every image file must exist when the dataset is made.
    """

    def __init__(
        self,
        labels: Labels | str | Path,
        data_root,
        train: bool,
        scene_names=None,
        targets=None,
        resize: int = 256,
        crop: int = 224,
        color_jitter=DEFAULT_JITTER,
        split: str | None = None,
        cache_mb: float = 0,
    ):
        if isinstance(labels, Labels):
            table = labels.select(split=split) if split is not None else labels
        else:
            table = read_labels(labels, split=split)
        if len(table) == 0:
            what = f" in split '{split}'" if split else ""
            raise C2FError(f"{table.source}: no rows{what}")
        if targets is not None:
            if len(targets) != len(table):
                raise ValueError(
                    f"cluster targets of {len(targets)} rows for a table of {len(table)}: "
                    "compute them on the dataset's own rows"
                )
            if scene_names is not None and list(scene_names) != list(targets.scene_names):
                raise C2FError(
                    f"scene names {list(scene_names)} differ from the centroids' scene names "
                    f"{list(targets.scene_names)}: scene indices would not match the centroids"
                )
        if scene_names is None:
            scene_names = targets.scene_names if targets is not None else table.scene_names
        self.labels = table
        self.data_root = Path(data_root)
        self.scene_names = list(scene_names)
        self.scene_ids = table.scene_ids(self.scene_names)
        check_images_exist(table, self.data_root)
        self.position_clusters = None if targets is None else targets.position_cluster
        self.orientation_clusters = None if targets is None else targets.orientation_cluster
        orientation = canonical_quaternion(table.orientation) if targets is None else targets.orientation
        self.poses = np.concatenate([table.position, orientation], axis=1).astype(np.float32)
        self.transform = PoseTransform(train, resize, crop, color_jitter)
        # decoded and resized images kept in memory, up to cache_mb: an epoch after the first
        # decodes nothing, and what follows the resize draws exactly what it drew before
        self._cache, self._cache_budget = {}, int(cache_mb * 1e6)

    def __len__(self) -> int:
        return len(self.labels)

    def load_image(self, row: int) -> np.ndarray:
        """The row's image as RGB uint8; a file OpenCV cannot decode is a :class:`C2FError`."""
        path = self.data_root / self.labels.img_path[row]
        image = read_rgb(path)
        if image is None:
            raise C2FError(
                f"{self.labels.where(row)}: cannot read image {path} "
                f"(missing, unreadable or not an image OpenCV can decode)"
            )
        return image

    def resized_image(self, row: int) -> np.ndarray:
        """The row's image decoded and resized (the transform's deterministic part), from the
        in-memory cache when it holds it; kept there while the budget (``cache_mb``) allows."""
        image = self._cache.get(row)
        if image is None:
            image = self.transform.resized(self.load_image(row))
            if image.nbytes <= self._cache_budget:
                self._cache[row] = image
                self._cache_budget -= image.nbytes
        return image

    def __getitem__(self, row: int) -> dict:
        return self.item(row)

    def item(self, row: int, generator: torch.Generator | None = None) -> dict:
        """Row ``row``, its augmentation drawn from ``generator`` (None: torch's global one)."""
        row = int(row)
        item = {
            "image": self.transform.augment(self.resized_image(row), generator),
            "pose": torch.from_numpy(self.poses[row].copy()),
            "scene": torch.tensor(self.scene_ids[row], dtype=torch.int64),
        }
        if self.position_clusters is not None:
            item["position_cluster"] = torch.tensor(self.position_clusters[row], dtype=torch.int64)
            item["orientation_cluster"] = torch.tensor(self.orientation_clusters[row], dtype=torch.int64)
        item["index"] = torch.tensor(row, dtype=torch.int64)
        return item
