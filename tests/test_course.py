"""The nbgrader course built from the notebooks: what students get, and how it grades.

The fast tests read the course folder ``python -m c2f course build`` writes; the slow ones grade
submissions with nbgrader's autograde, which executes whole notebooks.
"""

import re

import nbformat
import pytest
from nbgrader.utils import determine_grade

from c2f.course.assignments import (
    BEGIN_HIDDEN,
    BEGIN_SOLUTION,
    CODE_STUB,
    END_HIDDEN,
    END_SOLUTION,
    NOTEBOOKS,
    assignment_ids,
    build_course,
    filled_release,
    grade_submission,
    graded_cells,
    points_markdown,
    solution_region,
)
from c2f.errors import C2FError

README = NOTEBOOKS.parent / "README.md"

SERIES = [stem for stem in assignment_ids() if stem[:2].isdigit()]  # 01 … 08: the appendix has no exercises
MARKERS = (BEGIN_SOLUTION, END_SOLUTION, BEGIN_HIDDEN, END_HIDDEN)


def _meta(cell) -> dict:
    return cell.metadata.get("nbgrader", {})


def _is_answer(cell) -> bool:
    return _meta(cell).get("solution", False) and cell.cell_type == "code"


def _is_test(cell) -> bool:
    return _meta(cell).get("grade", False) and not _meta(cell).get("solution", False)


def _source(stem):
    return nbformat.read(NOTEBOOKS / f"{stem}.ipynb", 4)


def _hidden_tests(source: str) -> str:
    match = re.search(rf"{BEGIN_HIDDEN}\n(.*?){END_HIDDEN}", source, re.S)
    return match.group(1) if match else ""


@pytest.fixture(scope="module")
def course(tmp_path_factory):
    root = tmp_path_factory.mktemp("course")
    return root, build_course(root, log=None)


@pytest.mark.parametrize("stem", SERIES)
def test_every_exercise_is_an_answer_cell_graded_by_the_locked_test_cell_after_it(stem):
    cells = _source(stem).cells
    answers = [i for i, cell in enumerate(cells) if _is_answer(cell)]
    assert answers, f"{stem}: no autograded exercise"
    for index in answers:
        test = cells[index + 1]
        assert _is_test(test) and _meta(test)["locked"] and _meta(test)["points"] > 0, (stem, index)
        assert cells[index].metadata.get("c2f", {}).get("wrong_answer"), f"{stem} cell {index}: no wrong answer"
        assert cells[index].metadata["c2f"]["wrong_answer"].strip() != solution_region(cells[index].source).strip()
    for index, cell in enumerate(cells):
        if "solution" in cell.metadata.get("tags", []) or "edit me" in cell.source or BEGIN_SOLUTION in cell.source:
            assert _meta(cell).get("solution"), f"{stem} cell {index}: a worked or typed-in answer outside nbgrader"


@pytest.mark.parametrize("stem", SERIES)
def test_each_notebook_closes_with_five_to_ten_questions_graded_by_hand(stem):
    questions = [c for c in _source(stem).cells if c.cell_type == "markdown" and _meta(c).get("solution")]
    assert 5 <= len(questions) <= 10, f"{stem}: {len(questions)} questions"
    for cell in questions:
        assert _meta(cell)["grade"] and _meta(cell)["points"] > 0 and solution_region(cell.source).strip()


@pytest.mark.parametrize("stem", SERIES)
def test_the_release_holds_no_solution_text_no_hidden_test_and_no_output(course, stem):
    root, _ = course
    source = _source(stem)
    release_text = (root / "release" / stem / f"{stem}.ipynb").read_text()
    release = nbformat.reads(release_text, 4)
    for marker in MARKERS:
        assert marker not in release_text, f"{stem}: {marker!r} left in the release"
    assert "wrong_answer" not in release_text
    # lines a student may see anyway: those of the notebook outside every solution region
    outside = set()
    for cell in source.cells:
        region = solution_region(cell.source) + _hidden_tests(cell.source)
        outside |= {line.strip() for line in cell.source.splitlines() if line not in region.splitlines()}
    released = {line.strip() for cell in release.cells for line in cell.source.splitlines()}
    for cell in source.cells:
        secret = solution_region(cell.source) + _hidden_tests(cell.source)
        for line in secret.splitlines():
            line = line.strip()
            if len(line) >= 8 and not line.startswith("#") and line not in outside:
                assert line not in released, f"{stem} {_meta(cell).get('grade_id')}: {line!r} is in the release"
    for cell in release.cells:
        assert cell.cell_type != "code" or not cell.outputs, f"{stem}: outputs left in the release"


@pytest.mark.parametrize("stem", SERIES)
def test_every_answer_cell_of_the_release_is_blank_and_graded(course, stem):
    root, summary = course
    release = nbformat.read(root / "release" / stem / f"{stem}.ipynb", 4)
    answers = [i for i, cell in enumerate(release.cells) if _is_answer(cell)]
    assert len(answers) == summary[stem]["autograded_cells"]
    for index in answers:
        lines = [line.strip() for line in release.cells[index].source.splitlines()]
        assert all(stub in lines for stub in CODE_STUB.splitlines()), f"{stem} cell {index}: no code stub"
        assert not release.cells[index].metadata.get("jupyter", {}).get("source_hidden"), "students must see it"
        assert _is_test(release.cells[index + 1]) and _meta(release.cells[index + 1])["points"] > 0


@pytest.mark.parametrize("stem", SERIES)
def test_the_committed_instructor_version_scores_full_marks(stem):
    """nbgrader's own rule, on the outputs nbval re-executes and compares: no error, no stderr."""
    for cell in graded_cells(_source(stem)):
        if _is_test(cell):
            score, max_score = determine_grade(cell)
            assert score == max_score > 0, f"{stem} {_meta(cell)['grade_id']}: {score} of {max_score}"


def test_the_readme_course_table_is_the_notebooks_markup():
    readme = README.read_text()
    start = readme.index("<!-- course table: generated from notebooks/ by c2f.course.assignments.points_markdown -->\n")
    start = readme.index("\n", start) + 1
    assert readme[start : readme.index("\n<!-- end of course table -->")] == points_markdown()


def test_markup_that_nbgrader_would_grade_wrongly_is_refused(tmp_path):
    notebook = nbformat.v4.new_notebook()
    notebook.cells = [nbformat.v4.new_code_cell(f"{BEGIN_SOLUTION}\nx = 1\n{END_SOLUTION}")]
    (tmp_path / "nb" / "99_bad.ipynb").parent.mkdir()
    (tmp_path / "nb" / "99_bad.ipynb").write_text(nbformat.writes(notebook))
    with pytest.raises(C2FError, match="99_bad.ipynb, cell 0: a solution region in a cell without nbgrader"):
        build_course(tmp_path / "course", notebooks_dir=tmp_path / "nb", log=None)
    notebook.cells[0].metadata["nbgrader"] = {"grade": True, "solution": False, "locked": False, "grade_id": "t"}
    notebook.cells[0].source = "assert True"
    (tmp_path / "nb" / "99_bad.ipynb").write_text(nbformat.writes(notebook))
    with pytest.raises(C2FError, match="a test cell must be locked and worth points"):
        build_course(tmp_path / "course", notebooks_dir=tmp_path / "nb", log=None)


def _autograded(grades) -> dict:
    return {grade.grade_id: (grade.score, grade.max_score) for grade in grades if grade.kind == "autograded"}


ANSWER_KINDS = ("unfilled", "wrong", "right")


@pytest.mark.slow
@pytest.mark.parametrize("stem", SERIES)
def test_an_unfilled_or_wrong_answer_scores_zero_on_its_cell_a_right_one_full_marks_and_the_notebook_runs_on(
    course, stem, tmp_path
):
    """One submission a notebook, its answer cells in turn left as released (the stub), filled with
    the cell's deliberate mistake, and filled with the worked solution; the turn starts one further
    in each notebook, so that every notebook grades all three kinds. Each answer costs or earns its
    own cell's points and nothing else's, and no cell outside the exercises fails: a student who
    skips or botches one exercise still gets the rest graded. One execution a notebook, so that the
    series is executed once here (and once by nbval)."""
    root, _ = course
    source, release = _source(stem), nbformat.read(root / "release" / stem / f"{stem}.ipynb", 4)
    filled = {"unfilled": release, "wrong": filled_release(release, source, "wrong")}
    filled["right"] = submission = filled_release(release, source, "solution")
    answers = [i for i, cell in enumerate(release.cells) if _is_answer(cell)]
    offset = SERIES.index(stem)
    kinds = {index: ANSWER_KINDS[(k + offset) % len(ANSWER_KINDS)] for k, index in enumerate(answers)}
    for index, kind in kinds.items():
        submission.cells[index] = filled[kind].cells[index]
    path = tmp_path / f"{stem}.ipynb"
    path.write_text(nbformat.writes(submission))
    scores = _autograded(grade_submission(root, stem, path))
    assert len(scores) == len(answers), scores
    for index, kind in kinds.items():
        score, max_score = scores[_meta(release.cells[index + 1])["grade_id"]]
        assert score == (max_score if kind == "right" else 0), f"{stem} cell {index}: {score} of {max_score} ({kind})"
    graded = nbformat.read(root / "autograded" / "student" / stem / f"{stem}.ipynb", 4)
    for index, cell in enumerate(graded.cells):
        if cell.cell_type != "code":
            continue
        assert cell.execution_count is not None, f"{stem} cell {index} never ran: the notebook stopped"
        errors = [o for o in cell.outputs if o.output_type == "error"]
        assert not errors or _meta(cell), f"{stem} cell {index} failed outside the exercises: {errors[0].ename}"
