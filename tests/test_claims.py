"""The claims table: paired differences, their intervals and verdicts on a study whose per-image
errors are made up with known differences, and the paper's evidence as c2f.study.paper gives it."""

import numpy as np
import pytest
from scipy import stats

from c2f.study import paper
from c2f.study.claims import claims, claims_table, format_claims, scaling_claim, scene_groups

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
    assert set(rows) == {"init_position", "init_orientation", "scene_classification"}
    ours, authors = rows["init_position"]["results"]["ours"], rows["init_position"]["results"]["authors"]
    assert ours["estimate"] == pytest.approx(-0.5) and authors["estimate"] == pytest.approx(-0.7)
    assert ours["seeds"] == [0, 1, 2] and ours["per_seed"] == pytest.approx([-0.5] * 3)
    assert ours["image_interval"]["low"] == pytest.approx(-0.5) and ours["image_interval"]["high"] == pytest.approx(
        -0.5
    )
    assert ours["verdict"] == "holds" and authors["verdict"] == "holds"
    # MS-Transformer has no clusters: its 'authors' errors are its own.
    assert authors["b"] == pytest.approx(ours["b"])


def test_orientation_noise_gives_the_textbook_seed_interval():
    study = made_up_study()
    result = by_key(claims_table(study))["init_orientation"]["results"]["ours"]
    ids = np.asarray(study["test_scene_ids"])

    def average_median(values):
        return np.mean([np.median(np.asarray(values)[ids == scene]) for scene in range(3)])

    differences = [
        average_median(a["errors"]["orientation_deg"]) - average_median(b["errors"]["orientation_deg"])
        for a, b in zip(study["runs"]["c2f_init"], study["runs"]["ms_transformer"], strict=True)
    ]
    half = stats.t.ppf(0.975, 2) * np.std(differences, ddof=1) / np.sqrt(3)
    assert result["per_seed"] == pytest.approx(differences)
    assert result["seed_interval"]["low"] == pytest.approx(np.mean(differences) - half)
    assert result["seed_interval"]["high"] == pytest.approx(np.mean(differences) + half)
    low, high = result["seed_interval"]["low"], result["seed_interval"]["high"]
    assert result["verdict"] == ("inconclusive" if low < 0 < high else result["verdict"])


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


def test_the_claims_quote_the_papers_tables():
    rows = {claim.key: claim for claim in claims(4)}
    cambridge = paper.MEDIAN_ERRORS["cambridge"]
    assert (
        f"{cambridge['c2f-MS-Transformer']['average'][0]:.2f} m vs {cambridge['MS-Transformer']['average'][0]:.2f} m"
        in (rows["init_position"].evidence)
    )
    assert "Table II" in rows["init_position"].evidence and "Table III" in rows["init_position"].evidence
    assert f"2/2: {paper.CLUSTER_ABLATION[(2, 2)]['cambridge'][0]:.2f} m" in rows["outdoor_clusters_help"].evidence
    assert rows["scratch_position"].a == "c2f_k4" and rows["scratch_position"].direction == "not negative"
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
