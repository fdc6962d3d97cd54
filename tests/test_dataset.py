"""The torch Dataset and its OpenCV transforms, checked against hand computations."""

import colorsys

import cv2
import numpy as np
import pytest
import torch
from conftest import random_quaternions

from c2f import geometry as g
from c2f.clustering import Centroids, cluster_targets
from c2f.data import dataset as ds
from c2f.data.dataset import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ColorJitter,
    PoseDataset,
    PoseTransform,
    adjust_contrast,
    adjust_hue,
    adjust_saturation,
    center_crop,
    denormalize,
    normalize,
    random_crop,
    resize_shorter_side,
    resized_size,
)
from c2f.data.labels import Labels, read_labels, write_labels
from c2f.errors import C2FError

HEIGHT, WIDTH = 36, 48


def random_image(rng, height=HEIGHT, width=WIDTH):
    return rng.integers(0, 256, (height, width, 3), dtype=np.uint8)


@pytest.fixture
def data(tmp_path):
    """Six RGB images (two scenes), their labels written as a CSV, and the pixels written."""
    rng = np.random.default_rng(0)
    root = tmp_path / "data"
    scenes = ["b_scene", "a_scene", "b_scene", "a_scene", "b_scene", "b_scene"]
    images, paths = [], []
    for i, scene in enumerate(scenes):
        rgb = random_image(rng)
        path = f"{scene}/seq-01/frame-{i:06d}.color.png"
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        images.append(rgb)
        paths.append(path)
    labels = Labels(
        scenes,
        ["train", "train", "test", "train", "train", "test"],
        ["seq-01"] * 6,
        paths,
        rng.normal(0, 1, (6, 3)),
        random_quaternions(6, rng),
        "made-up",
    )
    csv_path = write_labels(labels, tmp_path / "labels.csv")
    return {"root": root, "csv": csv_path, "images": images, "labels": read_labels(csv_path)}


def make_dataset(data, train=False, **options):
    options = {"resize": 32, "crop": 28, **options}
    return PoseDataset(data["csv"], data["root"], train=train, **options)


# ----------------------------------------------------------------------------- items


def test_item_shapes_dtypes_and_values(data):
    dataset = make_dataset(data)
    assert len(dataset) == 6 and dataset.scene_names == ["a_scene", "b_scene"]
    item = dataset[1]
    assert set(item) == {"image", "pose", "scene", "index"}
    assert item["image"].shape == (3, 28, 28) and item["image"].dtype == torch.float32
    assert item["pose"].dtype == torch.float32 and item["pose"].shape == (7,)
    np.testing.assert_allclose(item["pose"].numpy(), data["labels"].poses[1], rtol=1e-6)
    assert item["scene"].dtype == torch.int64 and int(item["scene"]) == 0  # a_scene
    assert int(dataset[0]["scene"]) == 1 and int(item["index"]) == 1


def test_batches_collate(data):
    loader = torch.utils.data.DataLoader(make_dataset(data), batch_size=4)
    batch = next(iter(loader))
    assert batch["image"].shape == (4, 3, 28, 28) and batch["scene"].tolist() == [1, 0, 1, 0]
    assert batch["index"].tolist() == [0, 1, 2, 3]


def test_split_selection_and_given_scene_order(data):
    dataset = make_dataset(data, split="test", scene_names=["b_scene", "a_scene", "c_scene"])
    assert len(dataset) == 2 and dataset.labels.img_path == [data["labels"].img_path[i] for i in (2, 5)]
    assert [int(dataset[i]["scene"]) for i in range(2)] == [0, 0]
    assert dataset.labels.where(1) == f"{data['csv']}, line 7"
    same = PoseDataset(data["labels"], data["root"], train=False, split="test", resize=32, crop=28)
    assert same.labels.img_path == dataset.labels.img_path


def test_constructor_errors(data):
    with pytest.raises(C2FError, match=r"line 2: scene 'b_scene' is not one of"):
        make_dataset(data, scene_names=["a_scene"])
    (data["root"] / data["labels"].img_path[4]).unlink()
    with pytest.raises(C2FError) as error:
        make_dataset(data)
    assert f"{data['csv']}, line 6" in str(error.value) and data["labels"].img_path[4] in str(error.value)
    with pytest.raises(C2FError, match="crop <= resize"):
        PoseTransform(False, resize=20, crop=28)


def test_unreadable_image_names_the_image_and_the_labels_line(data):
    dataset = make_dataset(data)
    bad = data["root"] / data["labels"].img_path[3]
    bad.write_bytes(b"this is not a PNG")
    dataset[2]  # the others still load
    with pytest.raises(C2FError) as error:
        dataset[3]
    assert str(bad) in str(error.value) and f"{data['csv']}, line 5" in str(error.value)
    bad.write_bytes(b"")
    with pytest.raises(C2FError, match=f"{data['csv']}, line 5"):
        dataset[3]


def test_images_are_rgb_and_grey_files_become_three_channels(tmp_path):
    root = tmp_path
    red_bgr = np.zeros((8, 8, 3), np.uint8)
    red_bgr[..., 2] = 255  # OpenCV writes BGR
    cv2.imwrite(str(root / "red.png"), red_bgr)
    cv2.imwrite(str(root / "grey.png"), np.full((8, 8), 77, np.uint8))
    labels = Labels(
        ["s", "s"], ["test", "test"], ["q", "q"], ["red.png", "grey.png"], np.zeros((2, 3)), [[1, 0, 0, 0]] * 2, "t.csv"
    )
    dataset = PoseDataset(labels, root, train=False, resize=8, crop=8)
    assert (denormalize(dataset[0]["image"]) == [255, 0, 0]).all()
    assert (denormalize(dataset[1]["image"]) == 77).all()


# ----------------------------------------------------------------------------- normalisation


def test_normalisation_uses_imagenet_statistics_and_denormalize_inverts_it():
    rng = np.random.default_rng(1)
    image = random_image(rng)
    tensor = normalize(image / 255.0)
    assert tensor.shape == (3, HEIGHT, WIDTH) and tensor.dtype == torch.float32
    expected = (image[5, 7] / 255.0 - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]
    np.testing.assert_allclose(tensor[:, 5, 7].numpy(), expected, rtol=1e-5)
    np.testing.assert_array_equal(denormalize(tensor), image)
    np.testing.assert_array_equal(denormalize(tensor.numpy()), image)
    # an image equal to the mean is zero after normalisation
    assert torch.allclose(normalize(np.broadcast_to(IMAGENET_MEAN, (2, 2, 3))), torch.zeros(3, 2, 2), atol=1e-7)
    np.testing.assert_allclose(IMAGENET_STD, [0.229, 0.224, 0.225])


def test_normalising_channel_planes_in_place_gives_the_float32_formula_bit_for_bit_and_keeps_the_input():
    rng = np.random.default_rng(2)
    image = rng.random((HEIGHT, WIDTH, 3), dtype=np.float32)
    kept = image.copy()
    mean, std = np.float32(IMAGENET_MEAN), np.float32(IMAGENET_STD)
    formula = torch.from_numpy(((image - mean) / std).transpose(2, 0, 1).copy())
    assert torch.equal(normalize(image), formula) and normalize(image).is_contiguous()
    np.testing.assert_array_equal(image, kept)
    pixel = image[:1, :1]  # a 1x1 image: its transpose is contiguous, still a copy is normalised
    normalize(pixel)
    np.testing.assert_array_equal(pixel, kept[:1, :1])


# ----------------------------------------------------------------------------- geometry of the transforms


def test_resize_sizes_follow_torchvision():
    assert resized_size(480, 640, 256) == (256, 341)  # 7-Scenes
    assert resized_size(1080, 1920, 256) == (256, 455)  # Cambridge
    assert resized_size(640, 480, 256) == (341, 256)
    assert resized_size(100, 100, 64) == (64, 64)
    assert resize_shorter_side(np.zeros((480, 640, 3), np.uint8), 128).shape == (128, 170, 3)


def test_test_transform_is_a_centre_crop_of_a_resize(data):
    rng = np.random.default_rng(2)
    image = random_image(rng, 48, 64)
    transform = PoseTransform(False, resize=24, crop=20)
    out = transform(image)
    torch.manual_seed(123)
    assert torch.equal(transform(image), out)  # deterministic, no matter the RNG
    resized = cv2.resize(image, (32, 24), interpolation=cv2.INTER_AREA)
    top, left = 2, 6  # (24 - 20) / 2, (32 - 20) / 2
    np.testing.assert_array_equal(denormalize(out), resized[top : top + 20, left : left + 20])
    # no resize needed: the crop alone, with torchvision's rounding ((37 - 30) / 2 = 3.5 → 4)
    image = random_image(rng, 30, 37)
    np.testing.assert_array_equal(denormalize(PoseTransform(False, 30, 30)(image)), image[:, 4:34])
    np.testing.assert_array_equal(center_crop(image, 11), image[10:21, 13:24])


def test_test_dataset_item_matches_hand_pipeline(data):
    dataset = make_dataset(data, resize=36, crop=30)  # 36×48 images: no resize
    np.testing.assert_array_equal(denormalize(dataset[4]["image"]), data["images"][4][3:33, 9:39])


def test_random_crop_is_a_window_of_the_image_and_covers_all_offsets():
    image = np.arange(10 * 12).reshape(10, 12, 1).astype(np.uint8).repeat(3, axis=2)
    generator = torch.Generator().manual_seed(0)
    offsets = set()
    for _ in range(400):
        crop = random_crop(image, 8, generator)
        top, left = divmod(int(crop[0, 0, 0]), 12)
        np.testing.assert_array_equal(crop, image[top : top + 8, left : left + 8])
        offsets.add((top, left))
    assert offsets == {(top, left) for top in range(3) for left in range(5)}


def test_train_transform_reproducible_with_seed_and_different_across_seeds(data):
    dataset = make_dataset(data, train=True, resize=32, crop=24)
    torch.manual_seed(7)
    first = dataset[0]["image"]
    torch.manual_seed(7)
    again = dataset[0]["image"]
    torch.manual_seed(8)
    other = dataset[0]["image"]
    assert torch.equal(first, again)
    assert not torch.allclose(first, other)


def test_the_image_cache_decodes_each_image_once_and_changes_no_sample(data, monkeypatch):
    decoded = []
    real_read = ds.read_rgb
    monkeypatch.setattr(ds, "read_rgb", lambda path: decoded.append(path) or real_read(path))
    plain = make_dataset(data, train=True, resize=32, crop=24)
    cached = make_dataset(data, train=True, resize=32, crop=24, cache_mb=1)
    for epoch in range(3):
        for row in range(len(plain)):
            seed = 100 * epoch + row  # the same augmentation draw for both
            a = plain.item(row, torch.Generator().manual_seed(seed))["image"]
            b = cached.item(row, torch.Generator().manual_seed(seed))["image"]
            assert torch.equal(a, b)
    rows = len(plain)
    assert len(decoded) == 3 * rows + rows  # the plain dataset every epoch, the cached one once
    # a budget too small for one image caches nothing (and still gives the same samples)
    decoded.clear()
    tight = make_dataset(data, train=True, resize=32, crop=24, cache_mb=1e-4)
    for _ in range(2):
        tight.item(0, torch.Generator().manual_seed(1))
    assert len(decoded) == 2


def test_dataloader_workers_are_reproducible(data):
    dataset = make_dataset(data, train=True)

    def one_epoch():
        torch.manual_seed(3)
        loader = torch.utils.data.DataLoader(dataset, batch_size=3, num_workers=2)
        return torch.cat([batch["image"] for batch in loader])

    first, second = one_epoch(), one_epoch()
    assert torch.equal(first, second)
    assert not torch.allclose(first[:3], first[3:])  # the two workers do not draw the same numbers


def test_zero_jitter_is_just_resize_and_random_crop():
    image = random_image(np.random.default_rng(4), 40, 50)
    torch.manual_seed(11)
    out = PoseTransform(True, resize=32, crop=24, jitter=(0, 0, 0, 0))(image)
    torch.manual_seed(11)
    cropped = random_crop(resize_shorter_side(image, 32), 24)
    np.testing.assert_array_equal(denormalize(out), cropped)
    assert not torch.equal(out, PoseTransform(True, 32, 24, jitter=(0.5, 0, 0, 0))(image))


# ----------------------------------------------------------------------------- colour jitter


def test_hue_half_turn_maps_red_to_cyan_and_matches_colorsys():
    red = np.zeros((1, 1, 3), np.float32)
    red[..., 0] = 1.0
    np.testing.assert_allclose(adjust_hue(red, 0.5)[0, 0], [0, 1, 1], atol=1e-6)
    np.testing.assert_allclose(adjust_hue(red, -0.5)[0, 0], [0, 1, 1], atol=1e-6)
    np.testing.assert_allclose(adjust_hue(red, 1 / 3)[0, 0], [0, 1, 0], atol=1e-5)
    rng = np.random.default_rng(5)
    pixels = rng.uniform(0, 1, (6, 5, 3)).astype(np.float32)
    shifted = adjust_hue(pixels, 0.13)
    for rgb, out in zip(pixels.reshape(-1, 3), shifted.reshape(-1, 3), strict=True):
        h, s, v = colorsys.rgb_to_hsv(*rgb)
        np.testing.assert_allclose(out, colorsys.hsv_to_rgb((h + 0.13) % 1.0, s, v), atol=1e-5)


def test_brightness_contrast_saturation_against_closed_forms():
    rng = np.random.default_rng(6)
    image = rng.uniform(0, 1, (5, 7, 3)).astype(np.float32)
    grey = image @ np.array([0.2989, 0.587, 0.114], np.float32)
    np.testing.assert_allclose(ds.adjust_brightness(image, 0.5), image * 0.5, atol=1e-7)
    np.testing.assert_allclose(ds.adjust_brightness(image, 3.0), np.clip(image * 3, 0, 1), atol=1e-7)
    np.testing.assert_allclose(adjust_contrast(image, 0.0), np.full_like(image, grey.mean()), atol=1e-6)
    np.testing.assert_allclose(adjust_contrast(image, 1.5), np.clip(1.5 * image - 0.5 * grey.mean(), 0, 1), atol=1e-6)
    np.testing.assert_allclose(adjust_saturation(image, 0.0), np.repeat(grey[..., None], 3, axis=2), atol=1e-6)
    np.testing.assert_allclose(adjust_saturation(image, 1.0), image, atol=1e-7)


def test_jitter_factors_lie_in_torchvision_ranges_and_order_is_a_permutation():
    jitter = ColorJitter(0.5, 0.25, 1.5, 0.2)
    generator = torch.Generator().manual_seed(0)
    draws = [jitter.draw(generator) for _ in range(500)]
    assert all(sorted(order) == [0, 1, 2, 3] for order, _ in draws)
    assert len({tuple(order) for order, _ in draws}) == 24
    factors = np.array([f for _, f in draws])
    for column, (low, high) in enumerate([(0.5, 1.5), (0.75, 1.25), (0.0, 2.5), (-0.2, 0.2)]):
        assert factors[:, column].min() >= low and factors[:, column].max() <= high
        assert factors[:, column].min() < low + 0.05 * (high - low)  # the whole range is used
        assert factors[:, column].max() > high - 0.05 * (high - low)
    skipped = ColorJitter(0, 0.5, 0, 0).draw(generator)[1]
    assert skipped[0] is None and skipped[2] is None and skipped[3] is None and skipped[1] is not None


def test_jitter_applies_the_drawn_steps_in_the_drawn_order():
    image = np.random.default_rng(7).uniform(0, 1, (6, 6, 3)).astype(np.float32)
    jitter = ColorJitter(0.5, 0.5, 0.5, 0.2)
    order, factors = jitter.draw(torch.Generator().manual_seed(42))
    by_hand = image
    steps = [ds.adjust_brightness, adjust_contrast, adjust_saturation, adjust_hue]
    for step in order:
        by_hand = steps[step](by_hand, factors[step])
    np.testing.assert_allclose(jitter(image, torch.Generator().manual_seed(42)), by_hand, atol=1e-7)
    reverse = image
    for step in reversed(order):
        reverse = steps[step](reverse, factors[step])
    assert not np.allclose(reverse, by_hand, atol=1e-4)  # the order matters, so it is checked


def test_bad_jitter_values():
    with pytest.raises(C2FError, match="hue"):
        ColorJitter(hue=0.6)
    with pytest.raises(C2FError, match="brightness"):
        ColorJitter(brightness=-0.1)
    with pytest.raises(C2FError, match="4 values"):
        PoseTransform(True, jitter=(0.5, 0.5))


# ----------------------------------------------------------------------------- clusters


def test_cluster_ids_are_the_nearest_centroids_of_the_rows_scene(data):
    rng = np.random.default_rng(8)
    centroids = Centroids(
        ["a_scene", "b_scene"], rng.normal(0, 1, (2, 3, 3)), random_quaternions(4, rng).reshape(2, 2, 4)
    )
    dataset = make_dataset(data, targets=cluster_targets(data["labels"], centroids))
    assert dataset.scene_names == ["a_scene", "b_scene"]
    labels = data["labels"]
    for row in range(len(labels)):
        scene = centroids.scene_names.index(labels.scene[row])
        distances = [np.linalg.norm(labels.position[row] - c) for c in centroids.position[scene]]
        angles = [g.orientation_error_deg(labels.orientation[row], c) for c in centroids.orientation[scene]]
        item = dataset[row]
        assert item["position_cluster"].dtype == torch.int64
        assert int(item["position_cluster"]) == int(np.argmin(distances))
        assert int(item["orientation_cluster"]) == int(np.argmin(angles))
        assert int(item["scene"]) == scene
    with pytest.raises(C2FError, match="differ from the centroids"):
        make_dataset(data, targets=cluster_targets(data["labels"], centroids), scene_names=["b_scene", "a_scene"])
