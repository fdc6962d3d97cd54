"""The committed accuracy study is today's renderer's and whole, its main rows train as the authors
ran them, its claims follow from its own per-image errors and quote the paper, and the README's
tables and "In short" paragraph are the ones generated from it."""

import json
import re

import numpy as np
import pytest
from conftest import REPO_ROOT

from c2f.data.synthetic import RENDERER_VERSION
from c2f.study import paper
from c2f.study.accuracy import ALL_SEEDS, COMMITTED_RESULTS, METHODS
from c2f.study.claims import claims_table
from c2f.study.claims_report import claims_markdown, cost_markdown, in_short


@pytest.fixture(scope="module")
def committed():
    return json.loads(COMMITTED_RESULTS.read_text())


def test_the_committed_study_is_todays_renderers_with_every_row_on_its_seeds(committed):
    assert committed["renderer_version"] == RENDERER_VERSION
    assert re.fullmatch(r"[0-9a-f]{40}", committed["code"]["commit"]) and committed["code"]["training_code_key"]
    assert committed["seeds"] == [0, 1, 2] and not committed["quick"] and not committed.get("partial")
    assert committed["preset"] == "bench" and committed["methods"] == list(METHODS)
    images = len(committed["test_scene_ids"])
    for method in METHODS:
        runs = committed["runs"][method]
        assert [run["seed"] for run in runs] == (committed["seeds"] if method in ALL_SEEDS else [0])
        for run in runs:
            assert ("authors" in run) == method.startswith("c2f_")
            if "steps" in run:
                assert len(run["errors"]["position_m"]) == images


def test_the_initialised_row_trains_the_from_scratch_schedule_beside_an_equal_budget_control(committed):
    runs = committed["runs"]
    base, scratch, init, longer = (runs[m] for m in ("ms_transformer", "c2f_k4", "c2f_init", "ms_transformer_longer"))
    own = [row["steps"] for row in base]
    assert [row["steps"] for row in scratch] == own == [row["steps"] for row in init] == [r["steps"] for r in longer]
    for rows in (init, longer):
        for row, start in zip(rows, base, strict=True):
            assert row["initialised_from"] == "ms_transformer"
            assert row["total_steps"] == start["steps"] + row["steps"] == 2 * start["steps"]
    assert committed["fine_tune"]["c2f_init"] == [] and committed["fine_tune"]["ms_transformer_longer"] == []
    short = runs["c2f_init_short"][0]
    assert short["initialised_from"] == "ms_transformer" and short["steps"] < base[0]["steps"]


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
            if "by_scene" in result:
                assert new["results"][protocol]["verdict_counts"] == result["verdict_counts"], old["key"]


def test_every_committed_claim_quotes_the_paper_or_names_the_table_it_reads(committed):
    keys = {row["key"] for row in committed["claims"]}
    assert {"single_scene_position", "init_orientation_most_scenes", "outdoor_k4_beats_k2", "outdoor_k2_beats_k4"} <= (
        keys
    )
    for row in committed["claims"]:
        if not row["paper_claim"]:
            continue
        assert row["quotes"] or row["reading"].startswith("our reading of Table"), row["key"]
        for key in row["quotes"]:
            line, _, words = paper.QUOTES[key]
            assert f"“{words}” (line {line}" in row["source"], row["key"]
        if row.get("direction") == "equivalent":
            assert row["margin_rule"] and all(r["margin"] > 0 for r in row["results"].values()), row["key"]
    orientation = next(row for row in committed["claims"] if row["key"] == "init_orientation_most_scenes")
    for result in orientation["results"].values():
        assert sum(result["verdict_counts"].values()) == len(committed["scene_names"])


def test_the_summary_averages_match_the_per_image_errors(committed):
    scene_ids = np.asarray(committed["test_scene_ids"])
    for method in ALL_SEEDS:
        for run in committed["runs"][method]:
            errors = np.asarray(run["errors"]["position_m"])
            medians = [np.median(errors[scene_ids == s]) for s in range(len(committed["scene_names"]))]
            assert np.mean(medians) == pytest.approx(run["average"]["median_position_m"], abs=1e-3)


def between(text: str, start: str, end: str) -> str:
    begin = text.index(start) + len(start)
    return text[begin : text.index(end, begin)]


def test_the_readme_tables_and_in_short_are_generated_from_the_committed_study(committed):
    readme = (REPO_ROOT / "README.md").read_text()
    claims_part = between(readme, "by c2f.study.claims_report.claims_markdown -->\n", "\n<!-- end of claims table -->")
    assert claims_part == claims_markdown(committed["claims"])
    cost_part = between(readme, "by c2f.study.claims_report.cost_markdown -->\n", "\n<!-- end of cost table -->")
    assert cost_part == cost_markdown(committed)
    short = between(readme, "by c2f.study.claims_report.in_short -->\n", "\n<!-- end of in short -->")
    assert short == in_short(committed)
