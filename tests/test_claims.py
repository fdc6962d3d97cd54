"""The claims table: paired differences, their intervals and verdicts on a study whose per-image
errors are made up with known differences, and the paper's evidence as c2f.study.paper gives it."""

import numpy as np
import pytest
from scipy import stats

from c2f.study import paper
from c2f.study.claims import MARGIN_FRACTION, claims, claims_table, scaling_claim, scene_groups, source_text
from c2f.study.claims_report import claims_markdown, format_claims

SCENES = ["office", "plaza", "room"]
EXTENT = {"office": 4.0, "plaza": 80.0, "room": 5.0}


def run(seed, position, orientation, correct, authors=None):
    row = {
        "seed": seed,
        "errors": {"position_m": list(position), "orientation_deg": list(orientation), "scene_correct": list(correct)},
    }
    if authors is not None:
        row["authors"] = {"errors": {**row["errors"], "position_m": list(authors)}}
    return row


def made_up_study():
    """MS-Transformer and the initialised c2f on three seeds: c2f's position is exactly 0.5 m
    lower on every image (ours), 0.7 m lower under the authors' protocol; its orientation
    differs by noise; it classifies 9 of 10 images of every scene correctly."""
    rng = np.random.default_rng(0)
    scene_ids = np.repeat([0, 1, 2], 10)
    runs = {"ms_transformer": [], "c2f_init": []}
    correct = np.tile([1] * 9 + [0], 3)
    for seed in range(3):
        position = rng.gamma(3.0, size=30) + 1.0
        orientation = rng.gamma(3.0, size=30)
        runs["ms_transformer"].append(run(seed, position, orientation, np.ones(30)))
        runs["c2f_init"].append(
            run(seed, position - 0.5, orientation + rng.normal(0, 2.0, 30), correct, authors=position - 0.7)
        )
    return {
        "quick": True,
        "main_clusters": 4,
        "scene_names": SCENES,
        "scene_extent_m": EXTENT,
        "test_scene_ids": scene_ids.tolist(),
        "labels": {"ms_transformer": "MS-T", "c2f_init": "c2f init"},
        "runs": runs,
    }


def by_key(rows):
    return {row["key"]: row for row in rows}


def test_a_constant_improvement_holds_under_every_interval():
    rows = by_key(claims_table(made_up_study()))
    # Only the claims whose two rows the study ran.
    assert set(rows) == {
        "init_position",
        "init_position_most_scenes",
        "init_orientation_most_scenes",
        "scene_classification",
    }
    ours, authors = rows["init_position"]["results"]["ours"], rows["init_position"]["results"]["authors"]
    assert ours["estimate"] == pytest.approx(-0.5) and authors["estimate"] == pytest.approx(-0.7)
    assert ours["seeds"] == [0, 1, 2] and ours["per_seed"] == pytest.approx([-0.5] * 3)
    assert ours["image_interval"]["low"] == pytest.approx(-0.5) and ours["image_interval"]["high"] == pytest.approx(
        -0.5
    )
    assert ours["verdict"] == "holds" and authors["verdict"] == "holds"
    # MS-Transformer has no clusters: its 'authors' errors are its own.
    assert authors["b"] == pytest.approx(ours["b"])
    # every scene is 0.5 m lower on every image: all three scenes hold, and so does "most scenes"
    most = rows["init_position_most_scenes"]["results"]["ours"]
    assert most["verdict_counts"] == {"holds": 3} and most["verdict"] == "holds"
    assert [scene["estimate"] for scene in most["by_scene"].values()] == pytest.approx([-0.5] * 3)


def test_orientation_noise_gives_the_textbook_seed_interval_overall_and_per_scene():
    study = made_up_study()
    result = by_key(claims_table(study))["init_orientation_most_scenes"]["results"]["ours"]
    ids = np.asarray(study["test_scene_ids"])

    def average_median(values, scenes=(0, 1, 2)):
        return np.mean([np.median(np.asarray(values)[ids == scene]) for scene in scenes])

    def seed_interval(scenes):
        differences = [
            average_median(a["errors"]["orientation_deg"], scenes)
            - average_median(b["errors"]["orientation_deg"], scenes)
            for a, b in zip(study["runs"]["c2f_init"], study["runs"]["ms_transformer"], strict=True)
        ]
        half = stats.t.ppf(0.975, 2) * np.std(differences, ddof=1) / np.sqrt(3)
        return differences, (np.mean(differences) - half, np.mean(differences) + half)

    differences, (low, high) = seed_interval((0, 1, 2))
    assert result["per_seed"] == pytest.approx(differences)
    assert (result["seed_interval"]["low"], result["seed_interval"]["high"]) == pytest.approx((low, high))
    for scene, name in enumerate(SCENES):
        _, (low, high) = seed_interval((scene,))
        own = result["by_scene"][name]
        assert (own["seed_interval"]["low"], own["seed_interval"]["high"]) == pytest.approx((low, high))
        if low < 0 < high:
            assert own["verdict"] == "inconclusive"
    assert sum(result["verdict_counts"].values()) == 3


def test_most_scenes_counts_each_scenes_own_verdict():
    study = made_up_study()
    ids = np.asarray(study["test_scene_ids"])
    # c2f 0.5 m lower in the office and the plaza, 0.5 m higher in the room: two of three hold
    shift = np.where(ids == 2, 0.5, -0.5)
    for c2f, ms in zip(study["runs"]["c2f_init"], study["runs"]["ms_transformer"], strict=True):
        c2f["errors"]["position_m"] = list(np.asarray(ms["errors"]["position_m"]) + shift)
    result = by_key(claims_table(study))["init_position_most_scenes"]["results"]["ours"]
    assert result["verdict_counts"] == {"holds": 2, "does not hold": 1} and result["verdict"] == "holds"
    assert result["by_scene"]["room"]["estimate"] == pytest.approx(0.5)
    # one better scene of three is not most
    shift = np.where(ids == 0, -0.5, 0.5)
    for c2f, ms in zip(study["runs"]["c2f_init"], study["runs"]["ms_transformer"], strict=True):
        c2f["errors"]["position_m"] = list(np.asarray(ms["errors"]["position_m"]) + shift)
    result = by_key(claims_table(study))["init_position_most_scenes"]["results"]["ours"]
    assert result["verdict_counts"] == {"holds": 1, "does not hold": 2} and result["verdict"] == "does not hold"


def test_parity_is_judged_against_a_margin_of_the_reference_rows_error():
    study = made_up_study()
    study["labels"]["c2f_k4"] = "c2f K=4 w/o init"

    def parity_with(offset):
        study["runs"]["c2f_k4"] = [
            run(ms["seed"], np.asarray(ms["errors"]["position_m"]) + offset, ms["errors"]["orientation_deg"], [1] * 30)
            for ms in study["runs"]["ms_transformer"]
        ]
        row = by_key(claims_table(study))["scratch_position_level"]
        return row, row["results"]["ours"]

    row, level = parity_with(0.01)  # 1 cm on every image: inside a margin of 10 % of MS-T's metres
    assert row["direction"] == "equivalent" and "our reading of Tables II and III" in row["source"]
    assert level["margin"] == pytest.approx(MARGIN_FRACTION * level["b"]) and level["confidence"] == 0.90
    assert level["estimate"] == pytest.approx(0.01) and level["verdict"] == "holds"
    _, apart = parity_with(MARGIN_FRACTION * level["b"] * 3)  # three margins worse on every image
    assert apart["verdict"] == "does not hold"
    assert "margin ±" in format_claims(claims_table(study)) and "margin ±" in claims_markdown(claims_table(study))


def test_scene_accuracy_is_compared_with_its_bar_scene_by_scene():
    result = by_key(claims_table(made_up_study()))["scene_classification"]["results"]
    assert set(result) == {"ours"}
    assert result["ours"]["a"] == pytest.approx(0.9) and result["ours"]["estimate"] == pytest.approx(0.9 - 0.95)
    # 90 % on every scene and seed: no seed spread, so the seed interval sits on −0.05; but ten
    # images a scene are few (a resample is all correct with chance 0.9^10 = 0.35 per scene), so
    # the image interval reaches above the bar and the verdict must stay open.
    assert (result["ours"]["seed_interval"]["low"], result["ours"]["seed_interval"]["high"]) == pytest.approx(
        (-0.05, -0.05)
    )
    assert result["ours"]["image_interval"]["high"] > 0 > result["ours"]["image_interval"]["low"]
    assert result["ours"]["verdict"] == "inconclusive"


def test_one_seed_leaves_only_the_image_interval():
    study = made_up_study()
    study["runs"] = {name: rows[:1] for name, rows in study["runs"].items()}
    result = by_key(claims_table(study))["init_position"]["results"]["ours"]
    assert result["seeds"] == [0] and result["seed_interval"] is None and result["verdict"] == "holds"
    assert "n/a (1 seed)" in format_claims(claims_table(study))


def test_scene_groups_split_by_extent():
    groups = scene_groups(made_up_study())
    assert groups == {"all": [0, 1, 2], "outdoor": [1], "indoor": [0, 2]}


def test_the_claims_quote_the_paper_or_name_the_table_they_read():
    rows = {claim.key: claim for claim in claims(4)}
    cambridge = paper.MEDIAN_ERRORS["cambridge"]
    assert (
        f"{cambridge['c2f-MS-Transformer']['average'][0]:.2f} m vs {cambridge['MS-Transformer']['average'][0]:.2f} m"
        in (rows["init_position"].evidence)
    )
    assert "Table II" in rows["init_position"].evidence and "Table III" in rows["init_position"].evidence
    for claim in rows.values():
        # a claim of the paper is either quoted or marked as our reading of a named table
        if claim.paper_claim:
            assert claim.quotes or claim.reading.startswith("our reading of Table"), claim.key
        assert all(key in paper.QUOTES for key in claim.quotes), claim.key
    line, _, words = paper.QUOTES["most_scenes"]
    assert f"“{words}” (line {line}, IV-B)" == source_text(rows["init_orientation_most_scenes"])
    # "in most of the scenes": Tables II and III give c2f the lower orientation error in 6 of 11 scenes
    assert "lower in 6 of 11 scenes" in rows["init_orientation_most_scenes"].evidence
    # Table X on Cambridge: the text's k = 4 and the table's 2/2, each its own claim, the same pair reversed
    text, table = rows["outdoor_k4_beats_k2"], rows["outdoor_k2_beats_k4"]
    assert (text.a, text.b) == (table.b, table.a) and text.quotes == ("k4_best",) and not table.quotes
    assert f"2/2: {paper.CLUSTER_ABLATION[(2, 2)]['cambridge'][0]:.2f} m" in table.evidence
    assert (
        "(+33% of 4/4)" in rows["outdoor_k8_similar"].evidence
        and "(-14% of 4/4)" in rows["outdoor_k2_similar"].evidence
    )
    # Table X's settings: one position cluster indoors is Kx/Kq = 1/2, not 1/1
    assert rows["indoor_one_cluster_beats_k4"].a == "c2f_k1q2"
    assert rows["single_scene_position"].b == "posenet" and "Table V" in rows["single_scene_position"].evidence
    assert str(paper.SCENE_CLASSIFICATION_ACCURACY_PERCENT) in rows["scene_classification"].evidence


def test_flat_scaling_holds_and_steep_scaling_does_not():
    def scaling(low, high, size):
        return {
            "runtime_growth_100": {"estimate": (low + high) / 2, "low": low, "high": high},
            "size_growth_100": size,
            "repeats": 30,
        }

    assert scaling_claim(scaling(-0.02, 0.05, 0.01))["results"]["ours"]["verdict"] == "holds"
    assert scaling_claim(scaling(0.2, 0.3, 0.01))["results"]["ours"]["verdict"] == "inconclusive"  # size flat
    assert scaling_claim(scaling(0.2, 0.3, 0.5))["results"]["ours"]["verdict"] == "does not hold"
    assert "Table XI" in scaling_claim(scaling(0.0, 0.0, 0.0))["evidence"]
