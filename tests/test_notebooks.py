"""The committed notebooks are teaching material: executed top to bottom, clean, small.

(nbval runs them as tests too; this checks what a hosting site shows.)
"""

import json
import re
from pathlib import Path

import pytest

from c2f.course.runtimes import executed_span_s, header_runtimes

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
EXPECTED = [
    "01_data_loading",
    "02_centroid_clustering",
    "03_architecture",
    "04_training",
    "05_evaluation",
    "06_attention_visualization",
    "07_benchmark",
    "08_your_own_scene",
]
ABSOLUTE_PATH = re.compile(r"(/(root|home|work|tmp|Users|usr|opt|var)/[\w.-]+)|([A-Za-z]:\\\\[\w.-]+)")


def test_the_numbered_series_is_there():
    assert [p.stem for p in NOTEBOOKS][: len(EXPECTED)] == EXPECTED


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_committed_executed_and_clean(path):
    assert path.stat().st_size < 2_000_000, f"{path.name} is {path.stat().st_size} bytes"
    notebook = json.loads(path.read_text())
    assert "widgets" not in notebook.get("metadata", {}), "widget state must be stripped"
    cells = notebook["cells"]
    assert cells[0]["cell_type"] == "markdown" and "teaches" in "".join(cells[0]["source"]).lower()
    assert "summary" in "".join(cells[-1]["source"]).lower()
    counts = [c["execution_count"] for c in cells if c["cell_type"] == "code"]
    assert counts == list(range(1, len(counts) + 1)), "execute from a clean kernel, top to bottom"
    has_output = False
    for cell in cells:
        if cell["cell_type"] != "code":
            continue
        for output in cell["outputs"]:
            has_output = True
            assert output["output_type"] != "error", f"{path.name}: an error output"
            text = "".join(output.get("text", "")) + json.dumps(output.get("data", {}).get("text/plain", ""))
            assert "Traceback" not in text
            match = ABSOLUTE_PATH.search(text)
            assert match is None, f"{path.name}: absolute path {match.group(0)!r} in an output"
    assert has_output


# The committed notebooks are the warm runs of `python -m c2f course runtimes --save`: their cells'
# own timestamps span the header's warm time less the kernel's start. A notebook re-executed after
# the code got slower or faster leaves its header stale; this margin tolerates the start-up and a
# shared machine's noise, not a stale number.
RUNTIME_MARGIN_SHARE, RUNTIME_MARGIN_S = 0.3, 10.0


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_header_runtime_agrees_with_the_committed_cells_timings(path):
    stated = header_runtimes(path)
    span = executed_span_s(path)
    assert abs(stated["warm_s"] - span) <= RUNTIME_MARGIN_SHARE * max(stated["warm_s"], span) + RUNTIME_MARGIN_S, (
        f"{path.name}: the header says warm {stated['warm_s']:.0f} s, its cells ran {span:.0f} s"
    )
    if stated["cold_s"] is not None:
        assert stated["cold_s"] >= stated["warm_s"] - RUNTIME_MARGIN_S, "a cold run does more than a warm one"
