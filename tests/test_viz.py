"""The figures' promises, checked on the figures themselves: one style (fonts of at least 9 pt even
when the global settings are smaller, one dpi, a title on every panel), 3-D trajectories at one
scale on every axis, split colours, one colour scale for attention maps, and an architecture
diagram whose shapes are those of a real forward pass."""

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch
from conftest import SMALL_MODEL
from matplotlib.image import AxesImage
from matplotlib.text import Text

from c2f import viz
from c2f.model import C2FMSTransformer, ModelConfig

matplotlib.use("Agg", force=True)  # no window, whatever the environment says

CAMERA = {"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0}
# Global settings a figure must not inherit: every size below the style's minimum.
SMALL_GLOBAL_SETTINGS = {
    "figure.dpi": 37,
    "font.size": 4,
    "axes.titlesize": 4,
    "axes.labelsize": 4,
    "xtick.labelsize": 4,
    "ytick.labelsize": 4,
    "legend.fontsize": 4,
    "legend.title_fontsize": 4,
    "figure.titlesize": 4,
}


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def flat_loop(count=60, seed=0):
    """A room-sized loop: 4 m by 3 m wide, 0.2 m high (the default 3-D box would stretch z ~10×)."""
    angle = np.linspace(0, 2 * np.pi, count)
    noise = np.random.default_rng(seed).normal(0, 0.01, count)
    positions = np.stack([2 * np.cos(angle), 1.5 * np.sin(angle), 1.2 + 0.1 * np.sin(3 * angle) + noise], 1)
    return positions, np.tile([1.0, 0.0, 0.0, 0.0], (count, 1))


def small_model(**changes):
    return C2FMSTransformer(ModelConfig(**{**SMALL_MODEL, **changes})).eval()


def every_figure():
    rng = np.random.default_rng(1)
    positions, quaternions = flat_loop()
    half = len(positions) // 2
    metrics = [
        {"step": s, "total": 1 / (s + 1), "pose": 0.5, "position": 0.3, "orientation": 0.2, "s_x": 0.0, "s_q": -1.0}
        for s in range(10)
    ]
    return {
        "trajectories": lambda: viz.trajectories_figure({"a": (positions, positions + 0.1)}, ["a"]),
        "error_cdf": lambda: viz.error_cdf_figure({"a": (rng.random(20) + 0.01, rng.random(20) * 10)}),
        "loss_curves": lambda: viz.loss_curves_figure(metrics),
        "image_grid": lambda: viz.image_grid_figure([np.zeros((8, 8, 3), np.uint8)] * 5, cols=3),
        "camera_trajectories": lambda: viz.camera_trajectories_figure(
            positions,
            quaternions,
            ["seq-01"] * half + ["seq-02"] * half,
            CAMERA,
            splits=["train"] * half + ["test"] * half,
        ),
        "clusters": lambda: viz.clusters_figure(positions, np.arange(len(positions)) % 3, positions[:3]),
        "attention_maps": lambda: viz.attention_maps_figure(
            rng.random((5, 12)), np.zeros((30, 40, 3), np.uint8), [f"scene {i}" for i in range(5)], (3, 4)
        ),
        "architecture": lambda: viz.architecture_figure(small_model(), image_size=(64, 64)),
    }


def is_colour_bar(ax) -> bool:
    return ax.get_label() == "<colorbar>"


@pytest.mark.parametrize("name", list(every_figure()))
def test_every_figure_has_the_series_style_whatever_the_global_settings(name):
    with plt.rc_context(SMALL_GLOBAL_SETTINGS):
        figure = every_figure()[name]()
        figure.canvas.draw()  # ticks are created here, with the small global settings in force
    assert figure.dpi == viz.STYLE["figure.dpi"]
    panels = [ax for ax in figure.axes if not is_colour_bar(ax)]
    assert panels and all(ax.get_title().strip() for ax in panels), [ax.get_title() for ax in panels]
    texts = [t for t in figure.findobj(Text) if t.get_visible() and t.get_text().strip()]
    assert len(texts) > len(panels)  # titles and more: the check below is not vacuous
    too_small = {t.get_text(): t.get_fontsize() for t in texts if t.get_fontsize() < viz.MIN_FONT_SIZE}
    assert not too_small


def test_use_style_applies_the_style_to_the_global_settings():
    with plt.rc_context(SMALL_GLOBAL_SETTINGS):
        viz.use_style()
        assert {key: plt.rcParams[key] for key in viz.STYLE} == viz.STYLE


def test_3d_trajectory_box_has_the_proportions_of_the_data():
    positions, quaternions = flat_loop()
    figure = viz.camera_trajectories_figure(positions, quaternions, ["seq-01 (train)"] * len(positions), CAMERA)
    ax3d = next(ax for ax in figure.axes if ax.name == "3d")
    spans = np.array([np.ptp(ax3d.get_xlim3d()), np.ptp(ax3d.get_ylim3d()), np.ptp(ax3d.get_zlim3d())])
    box = np.asarray(ax3d.get_box_aspect())
    np.testing.assert_allclose(box / box[0], spans / spans[0], rtol=1e-6)
    # The limits hold every camera centre, and a metre of height is drawn as long as a metre of x:
    # the box is about as flat as the loop (0.2 m plus the frustums' depth against 4 m).
    for axis, (low, high) in enumerate([ax3d.get_xlim3d(), ax3d.get_ylim3d(), ax3d.get_zlim3d()]):
        assert low <= positions[:, axis].min() and positions[:, axis].max() <= high
    assert box[2] / box[0] < 0.25


def test_equal_3d_scale_keeps_a_flat_trajectory_visible():
    figure = plt.figure()
    ax = figure.add_subplot(projection="3d")
    flat = np.array([[0.0, 0.0, 1.0], [4.0, 2.0, 1.0]])
    spans = viz.set_equal_3d_scale(ax, flat, min_fraction=0.05, margin=0.0)
    np.testing.assert_allclose(spans, [4.0, 2.0, 0.2])
    box = np.asarray(ax.get_box_aspect())
    np.testing.assert_allclose(box / box[0], spans / 4.0)
    np.testing.assert_allclose(ax.get_zlim3d(), (0.9, 1.1))


def trajectory_line_colours(ax) -> dict:
    """Legend label -> colour of the trajectory lines (frustum lines carry no label)."""
    handles, labels = ax.get_legend_handles_labels()
    return {label: matplotlib.colors.to_hex(handle.get_color()) for handle, label in zip(handles, labels, strict=True)}


@pytest.mark.parametrize("explicit_splits", [True, False], ids=["splits", "from sequence labels"])
def test_train_and_test_have_the_documented_colours_in_every_scene(explicit_splits):
    expected = {split: matplotlib.colors.to_hex(colour) for split, colour in viz.SPLIT_COLOURS.items()}
    for scene, sequences in {"one": ["seq-01", "seq-02", "seq-03"], "two": ["seq-04", "seq-07", "seq-02"]}.items():
        positions, quaternions = flat_loop(seed=len(scene))
        rows = np.arange(len(positions)) % 3
        splits = ["test" if r == 1 else "train" for r in rows]
        labels = [f"{sequences[r]} ({split})" for r, split in zip(rows, splits, strict=True)]
        figure = viz.camera_trajectories_figure(
            positions, quaternions, labels, CAMERA, title=scene, splits=splits if explicit_splits else None
        )
        for ax in figure.axes:
            assert trajectory_line_colours(ax) == expected
            colours = {matplotlib.colors.to_hex(line.get_color()) for line in ax.get_lines()}
            assert colours == set(expected.values())  # frustums too: nothing but the two split colours
        top = next(ax for ax in figure.axes if ax.name != "3d")
        test_line = next(line for line in top.get_lines() if line.get_label() == "test")
        np.testing.assert_allclose(test_line.get_xdata(), positions[rows == 1, 0])


def test_rows_of_an_unknown_split_are_grey():
    positions, quaternions = flat_loop()
    figure = viz.camera_trajectories_figure(positions, quaternions, ["seq-01"] * len(positions), CAMERA)
    colours = {matplotlib.colors.to_hex(line.get_color()) for line in figure.axes[1].get_lines()}
    assert colours == {matplotlib.colors.to_hex(viz.UNKNOWN_SPLIT_COLOUR)}


def test_attention_maps_share_one_colour_scale_with_a_colour_bar():
    # Maps of very different ranges: per-panel scales would make them all look alike.
    maps = [np.linspace(0, 1, 196) * scale for scale in (0.01, 0.1, 1.0)]
    image = np.full((112, 112, 3), 128, np.uint8)
    figure = viz.attention_maps_figure(maps, image, ["a", "b", "c"], (14, 14))
    heats = [im for ax in figure.axes for im in ax.get_images() if im.get_array().ndim == 2]
    assert len(heats) == 3
    assert len({id(im.norm) for im in heats}) == 1
    assert (heats[0].norm.vmin, heats[0].norm.vmax) == (0.0, 1.0)
    np.testing.assert_allclose(heats[0].get_array(), maps[0].reshape(14, 14))  # row-major cells
    colour_bars = [ax for ax in figure.axes if is_colour_bar(ax)]
    assert len(colour_bars) == 1
    assert "14×14 cells" in colour_bars[0].get_ylabel()
    np.testing.assert_allclose(colour_bars[0].get_ylim(), (0.0, 1.0))
    backgrounds = [im for ax in figure.axes for im in ax.get_images() if im.get_array().ndim == 3]
    assert len(backgrounds) == 3 and all(isinstance(im, AxesImage) for im in backgrounds)


def test_attention_maps_need_one_title_and_at_most_one_image_per_map():
    maps = np.ones((2, 4))
    with pytest.raises(ValueError, match="titles"):
        viz.attention_maps_figure(maps, None, ["only one"], (2, 2))
    with pytest.raises(ValueError, match="images"):
        viz.attention_maps_figure(maps, [np.zeros((4, 4, 3))] * 3, ["a", "b"], (2, 2))


def test_architecture_shapes_are_those_of_a_forward_pass():
    model = small_model(position_clusters=2, orientation_clusters=3, num_scenes=4).train()
    shapes = viz.architecture_shapes(model, image_size=(64, 96), batch=2)
    assert model.training  # the mode is given back
    model.eval()
    with torch.no_grad():
        endpoints = model.backbone(torch.zeros(2, 3, 64, 96))
        embeddings = model.embed(endpoints)
        outputs = model.select_and_regress(embeddings)
    d = model.config.d_model
    assert shapes["A_x (reduction_4)"] == tuple(endpoints["reduction_4"].shape) == (2, 112, 4, 6)
    assert shapes["A_q (reduction_3)"] == tuple(endpoints["reduction_3"].shape) == (2, 40, 8, 12)
    assert shapes["position tokens"] == (2, 4 * 6, d)
    assert shapes["orientation positional encoding"] == (1, *model.positional_encoding(8, 12).shape)
    assert shapes["X (position embeddings)"] == tuple(embeddings["position"].shape) == (2, 4, d)
    assert shapes["Q (orientation embeddings)"] == tuple(embeddings["orientation"].shape)
    assert shapes["fused [X_i; Q_i]"] == (2, 4, 2 * d)
    assert shapes["scene log-probs"] == tuple(outputs["scene_log_probs"].shape)
    assert shapes["position cluster scores"] == tuple(outputs["position_cluster_log_probs"].shape) == (2, 2)
    assert shapes["orientation cluster scores"] == (2, 3)
    assert shapes["Δq residual"] == tuple(outputs["orientation_residual"].shape)
    assert shapes["pose"] == tuple(outputs["pose"].shape) == (2, 7)


def test_architecture_figure_prints_the_measured_shapes():
    model = small_model()
    shapes = viz.architecture_shapes(model, image_size=(64, 64))
    figure = viz.architecture_figure(model, image_size=(64, 64))
    texts = "\n".join(t.get_text() for t in figure.findobj(Text))
    for key in ("image", "A_x (reduction_4)", "orientation tokens", "X (position embeddings)", "fused [X_i; Q_i]"):
        assert str(shapes[key]) in texts, key
    assert "(1, 112, 4, 4)" in texts and "(1, 40, 8, 8)" in texts  # stride 16 and 8 of a 64-pixel image
    # Without clusters there is no cluster box: the diagram follows the model, not a fixed picture.
    plain_config = {**SMALL_MODEL, "position_clusters": 0, "orientation_clusters": 0}
    plain = viz.architecture_figure(plain_config, image_size=(64, 64))  # a config dict: the figure builds the model
    plain_texts = "\n".join(t.get_text() for t in plain.findobj(Text))
    assert "cluster scores" in texts and "cluster scores" not in plain_texts
