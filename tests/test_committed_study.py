"""The committed accuracy study is whole, its claims follow from its own per-image errors, and
the README's claims table is the one generated from it."""

import json
import re

import numpy as np
import pytest
from conftest import REPO_ROOT

from c2f.study.accuracy import ALL_SEEDS, COMMITTED_RESULTS, METHODS
from c2f.study.claims import claims_markdown, claims_table


@pytest.fixture(scope="module")
def committed():
    return json.loads(COMMITTED_RESULTS.read_text())


def test_the_committed_study_has_every_row_on_its_seeds_and_both_protocols(committed):
    seeds = committed["seeds"]
    assert seeds == list(range(len(seeds))) and len(seeds) >= 2 and not committed["quick"]
    assert committed["preset"] == "bench" and committed["methods"] == list(METHODS)
    images = len(committed["test_scene_ids"])
    for method in METHODS:
        runs = committed["runs"][method]
        assert [run["seed"] for run in runs] == (seeds if method in ALL_SEEDS else [0])
        for run in runs:
            assert ("authors" in run) == method.startswith("c2f_")
            if "steps" in run:
                assert len(run["errors"]["position_m"]) == images
    init, base = committed["runs"]["c2f_init"], committed["runs"]["ms_transformer"]
    for row, start in zip(init, base, strict=True):
        assert row["initialised_from"] == "ms_transformer"
        assert row["total_steps"] == start["steps"] + row["steps"] > start["steps"]
    # the initialised row and its control train alike; the from-scratch c2f as long as MS-T
    longer = committed["runs"]["ms_transformer_longer"]
    assert [r["total_steps"] for r in init] == [r["total_steps"] for r in longer]
    assert [r["steps"] for r in committed["runs"]["c2f_k4"]] == [r["steps"] for r in base]


@pytest.mark.slow
def test_the_committed_claims_follow_from_the_committed_errors(committed):
    recomputed = claims_table(committed)
    assert [row["key"] for row in recomputed] == [row["key"] for row in committed["claims"]]
    for new, old in zip(recomputed, committed["claims"], strict=True):
        for protocol, result in old["results"].items():
            assert new["results"][protocol]["verdict"] == result["verdict"], (old["key"], protocol)
            if "estimate" in result:
                assert new["results"][protocol]["estimate"] == pytest.approx(result["estimate"], abs=1e-9)
                assert new["results"][protocol]["image_interval"] == pytest.approx(result["image_interval"])


def test_the_summary_averages_match_the_per_image_errors(committed):
    scene_ids = np.asarray(committed["test_scene_ids"])
    for method in ALL_SEEDS:
        for run in committed["runs"][method]:
            errors = np.asarray(run["errors"]["position_m"])
            medians = [np.median(errors[scene_ids == s]) for s in range(len(committed["scene_names"]))]
            assert np.mean(medians) == pytest.approx(run["average"]["median_position_m"], abs=1e-3)


def test_the_readme_claims_table_is_generated_from_the_committed_study(committed):
    readme = (REPO_ROOT / "README.md").read_text()
    start = readme.index("by c2f.study.claims.claims_markdown -->\n") + len("by c2f.study.claims.claims_markdown -->\n")
    end = readme.index("\n<!-- end of claims table -->")
    assert readme[start:end] == claims_markdown(committed["claims"])


def test_the_readmes_reading_matches_the_committed_verdicts(committed):
    # the README's "In short" paragraph and the study's description state these; they must stay
    # true of the committed study
    assert committed["seeds"] == [0, 1, 2]
    claims = {row["key"]: row["results"] for row in committed["claims"]}
    assert claims["init_position"]["authors"]["verdict"] == "inconclusive"
    assert claims["init_position"]["ours"]["verdict"] == "does not hold"
    assert abs(claims["init_position"]["authors"]["estimate"]) < 0.25 < claims["init_position"]["ours"]["estimate"]
    assert all(claims["init_position_same_budget"][p]["verdict"] != "holds" for p in ("authors", "ours"))
    assert claims["init_orientation"]["authors"]["verdict"] == "does not hold"  # better under the oracle
    assert claims["init_orientation"]["ours"]["verdict"] != "does not hold"  # not image only
    init = committed["runs"]["c2f_init"]
    image_only = [run["average"]["median_orientation_deg"] for run in init]
    oracle = [run["authors"]["average"]["median_orientation_deg"] for run in init]
    assert (round(min(image_only)), round(max(image_only))) == (29, 58)
    assert 13 < min(oracle) and max(oracle) < 15
    assert claims["scratch_position"]["ours"]["verdict"] == "inconclusive"
    assert claims["scratch_orientation"]["ours"]["verdict"] == "does not hold"
    assert claims["scratch_orientation"]["ours"]["a"] < 0.5 * claims["scratch_orientation"]["ours"]["b"]
    summary = committed["summary"]
    scene_orientation = {
        m: {n: cell["median_orientation_deg"]["mean"] for n, cell in summary[m]["scenes"].items()}
        for m in ("c2f_k4", "ms_transformer")
    }
    c2f_k4, ms_transformer = scene_orientation["c2f_k4"], scene_orientation["ms_transformer"]
    assert all(c2f_k4[n] < ms_transformer[n] for n in committed["scene_names"])
    assert claims["outdoor_many_clusters_hurt"]["authors"]["verdict"] == "does not hold"
    assert claims["indoor_one_cluster_best"]["authors"]["verdict"] == "does not hold"
    assert claims["scaling"]["ours"]["verdict"] == "holds"
    longer, base = (
        summary[m]["average"]["median_orientation_deg"]["mean"] for m in ("ms_transformer_longer", "ms_transformer")
    )
    assert longer > base


def test_the_readmes_training_times_are_the_committed_ones(committed):
    readme = (REPO_ROOT / "README.md").read_text()
    # retrieval's two rows share one computation, counted once
    rows = [run for method, runs in committed["runs"].items() if method != "retrieval_interpolated" for run in runs]
    hours = sum(run["train_s"] for run in rows) / 3600
    stated = re.search(r"([\d.]+) hours of training-run time", readme)
    assert stated and float(stated.group(1)) == round(hours, 1)
    minutes = committed["runs"]["ms_transformer"][2]["train_s"] / 60
    stated = re.search(r"took ([\d.]+) minutes", readme)
    assert stated and float(stated.group(1)) == round(minutes, 1)
