"""``c2f.study.paper`` against the paper: the tables are read again, independently, from the LaTeX source
(skipped when ``../shared`` is absent) and compared cell by cell; then the data's own consistency:
scene names, averages against their scenes, and the tables that repeat each other."""

import re

import pytest
from conftest import REPO_ROOT, absent_shared

from c2f.study import paper

PAPER_TEX = REPO_ROOT.parent / "shared" / "paper" / "c2f-ms-transformer.tex"
LABELS = {"cambridge": "tb:cambridge_rank", "7scenes": "tb:7scenes_rank"}
# The tables' row texts that c2f.study.paper spells differently (everything else is used as printed).
RENAMED = {
    "ActiveSearch": "Active Search",
    "MS-Trans": "MS-Transformer",
    "c2f-MS-Trans w/o init (ours)": "c2f-MS-Transformer w/o init",
    "c2f-MS-Trans w/o init. (ours)": "c2f-MS-Transformer w/o init",
    "c2f-MS-Trans (ours)": "c2f-MS-Transformer",
}
# Rows whose printed average is not the mean of their own scenes, beyond the rounding of the
# printed digits (kept as printed in c2f.study.paper; see its comments). The last test checks that each
# really disagrees, so this list cannot hide a transcription error.
AVERAGE_DISAGREES = {("cambridge", "InLoc"), ("cambridge", "LSTM-PN"), ("7scenes", "InLoc"), ("7scenes", "MSPN")}


@pytest.fixture(scope="module")
def tex() -> str:
    if not PAPER_TEX.is_file():
        absent_shared("paper")
    # A "%" at the end of a line joins it to the next (cells are broken across lines that way).
    return re.sub(r"%[ \t]*\n", "", PAPER_TEX.read_text())


def clean(cell: str) -> str:
    """A cell's text without citations, formatting commands and braces."""
    cell = re.sub(r"\\cite\{[^}]*\}", "", cell)
    cell = cell.replace(r"\textsuperscript{*}", "*")
    cell = re.sub(r"\\(textbf|underline|protect|degree|midrule|bottomrule|toprule)", "", cell)
    cell = cell.replace("{", "").replace("}", "").replace("~", " ")
    return " ".join(cell.split())


def numbers(cell: str) -> list[float]:
    return [float(x) for x in re.findall(r"\d+(?:\.\d+)?", clean(cell).replace(",", " "))]


def table_rows(tex: str, label: str) -> list[list[str]]:
    """The raw cells of each row of the tabular that follows ``\\label{label}``."""
    start = tex.index(f"\\label{{{label}}}")
    body = tex[tex.index("\\begin{tabular}", start) : tex.index("\\end{tabular}", start)]
    return [row.split("&") for row in body.split("\\\\")]


def accuracy_rows(tex: str, dataset: str) -> list[tuple[str, str, list[tuple[float, float]]]]:
    """(family, method as c2f.study.paper names it, (m, deg) per column) for every row of Table II/III."""
    rows, family = [], None
    for cells in table_rows(tex, LABELS[dataset]):
        group = re.search(r"\\rotatebox\[origin=c\]\{90\}\{([^}]*)\}", cells[0])
        family = group.group(1) if group else family
        values = [numbers(cell) for cell in cells[2:]]
        if len(cells) < 3 or any(len(pair) != 2 for pair in values):
            continue  # a header row
        label = clean(cells[1])
        name = "MapNet (Seq.)" if (label, family) == ("MapNet", "Seq.") else RENAMED.get(label, label)
        rows.append((family, name, [tuple(pair) for pair in values]))
    return rows


def as_dict(dataset: str, values) -> dict:
    return dict(zip((*paper.SCENES[dataset], paper.AVERAGE), values, strict=True))


@pytest.mark.parametrize(
    "dataset, method",
    [
        (dataset, method)
        for dataset in ("cambridge", "7scenes")
        for method in ("c2f-MS-Transformer", "c2f-MS-Transformer w/o init", "MS-Transformer", "PoseNet", "VLAD")
    ]
    + [("cambridge", "GeoPoseNet"), ("7scenes", "AttLoc"), ("cambridge", "VLAD+Inter"), ("7scenes", "MSPN")],
)
def test_a_row_matches_the_latex_in_every_scene(tex, dataset, method):
    found = [values for _, name, values in accuracy_rows(tex, dataset) if name == method]
    assert len(found) == 1, f"{method!r} found {len(found)} times in {paper.TABLE[dataset]}"
    assert paper.MEDIAN_ERRORS[dataset][method] == as_dict(dataset, found[0])


@pytest.mark.parametrize("dataset", ["cambridge", "7scenes"])
def test_every_row_of_the_table_is_there_in_order_with_its_family(tex, dataset):
    rows = accuracy_rows(tex, dataset)
    assert [name for _, name, _ in rows] == list(paper.MEDIAN_ERRORS[dataset])
    for family, name, values in rows:
        assert paper.FAMILY[name] == family, name
        assert paper.MEDIAN_ERRORS[dataset][name] == as_dict(dataset, values), name


def test_multi_dataset_table(tex):
    names = {
        "Single-scene": "Single-scene APR (PoseNetLearn)",
        "Multi-scene (Ours)": "MS-Transformer multi-scene",
        "Multi-dataset (Ours)": "MS-Transformer multi-dataset",
        "c2f-Multi-scene (Ours)": "c2f-MS-Transformer multi-scene",
        "c2f-Multi-dataset (Ours)": "c2f-MS-Transformer multi-dataset",
    }
    parsed = {}
    for cells in table_rows(tex, "tb:multi_dataset"):
        label = clean(cells[0])
        if label in names:
            cambridge, seven = numbers(cells[1]), numbers(cells[2])
            parsed[names[label]] = {"cambridge": tuple(cambridge), "7scenes": tuple(seven)}
    assert parsed == paper.MULTI_DATASET
    assert re.search(r"accuracy\s+of\s+\$98\.9\\%", tex) and paper.SCENE_CLASSIFICATION_ACCURACY_PERCENT == 98.9


def test_cluster_ablation_table(tex):
    parsed = {}
    for cells in table_rows(tex, "table:ablation-num-clusters"):
        kx, kq = (clean(cell) for cell in cells[:2]) if len(cells) == 4 else ("", "")
        if kx.isdigit() and kq.isdigit():
            columns = zip(("cambridge", "7scenes"), cells[2:], strict=True)
            parsed[int(kx), int(kq)] = {dataset: tuple(numbers(c)) for dataset, c in columns if numbers(c)}
    assert parsed == paper.CLUSTER_ABLATION
    assert paper.CLUSTER_ABLATION[4, 4]["cambridge"] == (1.27, 3.01)
    assert "cambridge" not in paper.CLUSTER_ABLATION[1, 2]


def test_scalability_and_runtime_tables(tex):
    scalability = {}
    for cells in table_rows(tex, "tb:scalability"):
        values = [clean(cell) for cell in cells]
        if len(values) == 5 and all(re.fullmatch(r"\d+(\.\d+)?", v) for v in values):
            scenes, ms2, ms6, mb2, mb6 = (float(v) for v in values)
            scalability[int(scenes)] = {2: (ms2, mb2), 6: (ms6, mb6)}
    assert scalability == paper.SCALABILITY
    assert paper.SCALABILITY[1000][6] == (58.6, 76.7)
    assert paper.MODEL_SIZE_MB == {6: 74.6, 2: 40.8}

    runtime = []
    for cells in table_rows(tex, "table:model_size"):
        values = [clean(cell) for cell in cells]
        if len(values) == 4 and re.fullmatch(r"[\d.]+", values[1]):
            size = None if values[2] == "--" else float(values[2])
            runtime.append((float(values[1]), size, values[3]))
    assert runtime == list(paper.RUNTIME_AND_SIZE.values())
    for text in ("{6.1}ms", "{5.77}", "{48.2}MB", "{27}\\%", "{4.9} faster"):
        assert text in tex, text


def test_training_time_table(tex):
    parsed = {}
    for cells in table_rows(tex, "tb:training_time"):
        values = [clean(cell) for cell in cells]
        if len(values) == 4 and values[0] in ("Cambridge", "7Scenes"):
            images, epochs, hours = (int(v.replace(",", "")) for v in values[1:])
            parsed[values[0].lower()] = {"images": images, "epochs": epochs, "hours": hours}
    assert parsed == paper.TRAINING_TIME


def test_tables_are_numbered_in_order_of_appearance(tex):
    labels = re.findall(r"\\begin\{table\*?\}.*?\\label\{([^}]*)\}", tex, flags=re.S)
    assert len(labels) == 13 and labels.index("tb:training_time") == 0
    assert labels.index(LABELS["cambridge"]) + 1 == 2 and paper.TABLE["cambridge"] == "Table II"
    assert labels.index(LABELS["7scenes"]) + 1 == 3 and paper.TABLE["7scenes"] == "Table III"
    assert labels.index("tb:multi_dataset") + 1 == 5
    assert labels.index("table:ablation-num-clusters") + 1 == 10
    assert labels.index("tb:scalability") + 1 == 11 and labels.index("table:model_size") + 1 == 12


def test_every_method_uses_only_the_data_sets_scene_names():
    for dataset, rows in paper.MEDIAN_ERRORS.items():
        known = {*paper.SCENES[dataset], paper.AVERAGE}
        for method, scenes in rows.items():
            assert set(scenes) <= known, (dataset, method)
            assert method in paper.FAMILY, method
    assert set(paper.SCENES["7scenes"]) == {"chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs"}


def half_unit(value: float) -> float:
    """Half the last printed digit's unit. Trailing zeros are lost in a float, so this is at least
    the true half-unit (0.40 reads as 0.4): the tolerance it gives errs on the generous side."""
    decimals = len(repr(value).partition(".")[2])
    return 0.5 * 10.0**-decimals


def average_gaps(dataset: str, method: str) -> list[tuple[float, float]]:
    """(|printed average - mean of the scenes|, what rounding allows) for metres and degrees."""
    row = paper.MEDIAN_ERRORS[dataset][method]
    scenes = [row[scene] for scene in paper.SCENES[dataset]]
    gaps = []
    for i in (0, 1):
        mean = sum(pair[i] for pair in scenes) / len(scenes)
        allowed = max(half_unit(pair[i]) for pair in scenes) + half_unit(row[paper.AVERAGE][i]) + 1e-9
        gaps.append((abs(row[paper.AVERAGE][i] - mean), allowed))
    return gaps


@pytest.mark.parametrize("dataset", ["cambridge", "7scenes"])
def test_each_average_is_the_mean_of_its_scenes_within_rounding(dataset):
    for method, row in paper.MEDIAN_ERRORS[dataset].items():
        if (dataset, method) in AVERAGE_DISAGREES or not set(paper.SCENES[dataset]) <= set(row):
            continue
        for gap, allowed in average_gaps(dataset, method):
            assert gap <= allowed, (dataset, method, gap)


def test_the_rows_excluded_from_the_average_check_really_disagree():
    for dataset, method in AVERAGE_DISAGREES:
        assert any(gap > allowed for gap, allowed in average_gaps(dataset, method)), (dataset, method)


def test_tables_that_repeat_each_other_agree():
    for dataset in ("cambridge", "7scenes"):
        average = paper.MEDIAN_ERRORS[dataset]
        multi = {method: row[dataset] for method, row in paper.MULTI_DATASET.items()}
        assert multi["MS-Transformer multi-scene"] == average["MS-Transformer"][paper.AVERAGE]
        assert multi["c2f-MS-Transformer multi-scene"] == average["c2f-MS-Transformer"][paper.AVERAGE]
        # The ablations start from the comparison's architecture trained without initialisation.
        chosen = paper.CLUSTER_ABLATION[paper.CHOSEN_CLUSTERS[dataset]][dataset]
        assert chosen == average["c2f-MS-Transformer w/o init"][paper.AVERAGE]
    assert paper.LAYERS_ABLATION[6] == paper.LATENT_DIM_ABLATION[256] == paper.BACKBONE_ABLATION["EfficientNet-B0"]


def test_median_error_helper():
    assert paper.median_error("7scenes", "c2f-MS-Transformer") == (0.17, 7.28)
    assert paper.median_error("cambridge", "MS-Transformer", "ShopFacade") == (0.86, 3.07)
    with pytest.raises(KeyError, match="c2f-MS-Transformer w/o init"):
        paper.median_error("cambridge", "c2f")
    with pytest.raises(KeyError, match="cambridge"):
        paper.median_error("Cambridge", "MSPN")
    assert paper.methods("7scenes", "MS-APR") == [
        "MSPN",
        "MS-Transformer",
        "c2f-MS-Transformer w/o init",
        "c2f-MS-Transformer",
    ]


def test_the_readme_headline_states_the_papers_numbers():
    """The README's headline claims quote c2f.study.paper's values (Tables XI, XII), none typed from memory."""
    readme = (REPO_ROOT / "README.md").read_text()
    headline = readme[readme.index("**The paper's headline claims**") :].split("\n\n")[0]
    at_1000 = paper.SCALABILITY[1000]
    expected = [
        f"{paper.MODEL_SIZE_MB[6]} MB",
        f"{paper.MODEL_SIZE_MB[2]} MB with\n2+2",
        f"{at_1000[6][1]} MB, {at_1000[2][1]} MB at\n1000 scenes",
        f"{paper.TRT_RUNTIME_MS} ms per image",
    ]
    for text in expected:
        assert text in headline, text


def test_every_quoted_sentence_begins_at_its_line_in_its_section():
    if not PAPER_TEX.is_file():
        absent_shared("paper")
    lines = PAPER_TEX.read_text().split("\n")
    # the sections' first lines, from the paper's own README (its table: | IV-B | title | 599 |)
    readme = (PAPER_TEX.parent / "README.md").read_text()
    starts = {
        m.group(1): int(m.group(2)) for m in re.finditer(r"^\| ([IVX]+-?[A-E]?) \|[^|]*\| (\d+) \|", readme, re.M)
    }
    assert {"IV-B", "IV-D", "V"} <= set(starts)
    order = sorted(starts.items(), key=lambda item: item[1])
    for key, (line, section, quote) in paper.QUOTES.items():
        # the quote read as LaTeX reads the source: a "%" at a line's end joins it to the next
        first = " ".join(lines[line - 1].split())
        following = " ".join(re.sub(r"%[ \t]*\n", "", "\n".join(lines[line - 1 : line + 5])).split())
        assert quote in following, key
        assert following.index(quote) < len(first), f"{key}: the quote does not begin on line {line}"
        if section == "Abstract":
            assert line < starts["I"], key
        else:
            assert dict(order)[section] <= line, key
            later = [start for name, start in order if start > starts[section]]
            assert not later or line < later[0], f"{key}: line {line} is past section {section}"
