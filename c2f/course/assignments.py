"""The nbgrader course of the notebook series: one assignment per notebook, the student release
built by ``nbgrader generate_assignment``, submissions graded by ``nbgrader autograde``.

The notebooks in ``notebooks/`` are the instructor versions, executed and committed. Their
exercises are marked up for nbgrader (metadata ``nbgrader``, schema 3):

* an **answer cell** (``solution``) holds the worked solution between ``### BEGIN SOLUTION`` and
  ``### END SOLUTION``; the release replaces it with ``# YOUR CODE HERE`` / ``raise
  NotImplementedError()``. Its metadata ``c2f.wrong_answer`` is a plausible mistake, the answer our
  tests grade to show that its test cell can fail;
* a **test cell** (``grade``, locked, with points) right after it asserts on the answer's
  variables; checks between ``### BEGIN HIDDEN TESTS`` / ``### END HIDDEN TESTS`` leave the release
  and come back when grading (nbgrader restores locked cells from the source);
* a **questionnaire** question is a markdown cell graded by hand, its model answer in a solution
  region.

:func:`build_course` writes an nbgrader course folder: ``source/NB/NB.ipynb`` (the instructor
versions), ``release/NB/NB.ipynb`` (the student versions: no solution text, no hidden tests,
outputs cleared, answer cells shown), ``nbgrader_config.py`` and the gradebook
``gradebook.db``. :func:`grade_submission` autogrades one filled-in notebook with that course's
nbgrader and returns the points of every graded cell. Nothing here downloads anything.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import re
import shutil
import textwrap
import warnings
from dataclasses import dataclass
from pathlib import Path

import nbformat

from c2f.errors import C2FError, require

REPOSITORY = Path(__file__).resolve().parents[2]
NOTEBOOKS = REPOSITORY / "notebooks"
BEGIN_SOLUTION, END_SOLUTION = "### BEGIN SOLUTION", "### END SOLUTION"
BEGIN_HIDDEN, END_HIDDEN = "### BEGIN HIDDEN TESTS", "### END HIDDEN TESTS"
CODE_STUB = "# YOUR CODE HERE\nraise NotImplementedError()"
TEXT_STUB = "YOUR ANSWER HERE"
# a cell may run for as long as the slowest notebook cell on two cores (a cold cache trains there)
CELL_TIMEOUT_S = 1800
CONFIG = f"""# nbgrader configuration of the c2f course, written by `python -m c2f course build`
c = get_config()  # noqa: F821
c.CourseDirectory.course_id = "c2f"
c.CourseDirectory.root = {{root!r}}
c.ClearSolutions.code_stub = {{{{"python": {CODE_STUB!r}}}}}
c.ClearSolutions.text_stub = {TEXT_STUB!r}
c.Execute.timeout = {CELL_TIMEOUT_S}
"""

__all__ = [
    "CellGrade",
    "assignment_ids",
    "build_course",
    "filled_release",
    "grade_submission",
    "graded_cells",
    "points_markdown",
    "solution_region",
]


@dataclass(frozen=True)
class CellGrade:
    """One graded cell of a graded notebook: ``score`` is None where a person must grade it."""

    grade_id: str
    kind: str  # "autograded" (a test cell) or "manual" (a questionnaire answer)
    score: float | None
    max_score: float


def assignment_ids(notebooks_dir: Path = NOTEBOOKS) -> list[str]:
    """One assignment per notebook of the series, named after the notebook."""
    return [path.stem for path in sorted(Path(notebooks_dir).glob("*.ipynb"))]


def graded_cells(notebook) -> list[dict]:
    """The cells of ``notebook`` (a NotebookNode) that nbgrader grades, in order."""
    return [cell for cell in notebook.cells if cell.metadata.get("nbgrader", {}).get("grade")]


def solution_region(source: str) -> str:
    """The text between the solution markers of a cell (empty when it has none)."""
    match = re.search(rf"^[ \t]*{BEGIN_SOLUTION}[^\n]*\n(.*?)^[ \t]*{END_SOLUTION}", source, re.S | re.M)
    return match.group(1) if match else ""


def build_course(out_dir, notebooks_dir=NOTEBOOKS, assignments=None, log=print) -> dict:
    """Write the nbgrader course folder ``out_dir`` (see the module docstring) for ``assignments``
    (default: every notebook); returns, per assignment, its paths and its points."""
    out_dir, notebooks_dir = Path(out_dir).resolve(), Path(notebooks_dir)
    log = log or (lambda *_: None)
    assignments = list(assignments or assignment_ids(notebooks_dir))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "nbgrader_config.py").write_text(CONFIG.format(root=str(out_dir)))
    summary = {}
    for assignment in assignments:
        notebook_path = notebooks_dir / f"{assignment}.ipynb"
        if not notebook_path.is_file():
            raise C2FError(f"{notebook_path}: no such notebook to make assignment {assignment!r} of")
        notebook = nbformat.read(notebook_path, 4)
        _check_markup(notebook, notebook_path)
        source = out_dir / "source" / assignment / notebook_path.name
        source.parent.mkdir(parents=True, exist_ok=True)
        source.write_text(nbformat.writes(_for_students(notebook)) + "\n")
        _run_nbgrader(out_dir, "generate_assignment", assignment)
        release = out_dir / "release" / assignment / notebook_path.name
        summary[assignment] = {"source": notebook_path, "release": release, **_points(notebook)}
        log(
            f"{assignment}: {summary[assignment]['autograded_points']:g} autograded point(s), "
            f"{summary[assignment]['manual_points']:g} graded by hand"
        )
    return summary


def grade_submission(course_dir, assignment: str, submission, student: str = "student") -> list[CellGrade]:
    """``nbgrader autograde`` of ``submission`` (a filled-in copy of the release of ``assignment``)
    in the course folder ``course_dir`` written by :func:`build_course`: it restores the locked
    cells and the hidden tests from the source, executes the notebook (errors do not stop it) and
    scores every graded cell. Returns the points of each graded cell, in the notebook's order."""
    course_dir, submission = Path(course_dir).resolve(), Path(submission)
    if not (course_dir / "source" / assignment).is_dir():
        raise C2FError(f"{course_dir}: no assignment {assignment!r} (run `python -m c2f course build` first)")
    if not submission.is_file():
        raise C2FError(f"{submission}: no such submission")
    submitted = course_dir / "submitted" / student / assignment
    shutil.rmtree(submitted, ignore_errors=True)
    submitted.mkdir(parents=True)
    shutil.copy(submission, submitted / f"{assignment}.ipynb")
    _run_nbgrader(course_dir, "autograde", assignment, student)
    graded = nbformat.read(course_dir / "autograded" / student / assignment / f"{assignment}.ipynb", 4)
    return _scores(course_dir, assignment, student, graded)


def filled_release(release, source, answer: str = "solution"):
    """A submission: the student release ``release`` with every answer cell filled in from the
    instructor version ``source`` (NotebookNodes): its worked solution (``answer="solution"``) or
    its deliberate mistake (``"wrong"``, the cell's ``c2f.wrong_answer``)."""
    if answer not in ("solution", "wrong"):
        raise ValueError(f"answer must be 'solution' or 'wrong', not {answer!r}")
    answers = {}
    for cell in source.cells:
        meta = cell.metadata.get("nbgrader", {})
        if meta.get("solution") and cell.cell_type == "code":
            region = solution_region(cell.source)
            if answer == "wrong":
                region = cell.metadata.get("c2f", {}).get("wrong_answer")
                if region is None:
                    raise C2FError(f"answer cell {meta['grade_id']!r} has no c2f.wrong_answer")
            answers[meta["grade_id"]] = region
    submission = nbformat.from_dict(json.loads(json.dumps(release)))
    for cell in submission.cells:
        grade_id = cell.metadata.get("nbgrader", {}).get("grade_id")
        if grade_id in answers:
            cell.source = _replace_stub(cell.source, answers[grade_id], grade_id)
    return submission


def _replace_stub(source: str, answer: str, grade_id: str) -> str:
    stub_start = source.find(CODE_STUB.split("\n")[0])
    if stub_start < 0:
        raise C2FError(f"answer cell {grade_id!r} of the release has no code stub to fill in")
    line_start = source.rfind("\n", 0, stub_start) + 1
    indent = source[line_start:stub_start]
    stub = "\n".join(indent + line for line in CODE_STUB.split("\n"))
    # the answer's own indentation is dropped and the stub's given: regions may sit inside a block
    lines = textwrap.dedent(answer).rstrip("\n").split("\n")
    filled = "\n".join(indent + line if line else line for line in lines)
    return source[:line_start] + source[line_start:].replace(stub, filled, 1)


def points_markdown(notebooks_dir: Path = NOTEBOOKS) -> str:
    """The README's table of what each notebook grades: exercises and their points (autograded),
    questions and theirs (graded by hand)."""
    lines = [
        "| notebook | exercises (autograded) | points | questions (graded by hand) | points |",
        "|---|---|---|---|---|",
    ]
    total = dict.fromkeys(("autograded_cells", "autograded_points", "manual_cells", "manual_points"), 0.0)
    for stem in assignment_ids(notebooks_dir):
        row = _points(nbformat.read(Path(notebooks_dir) / f"{stem}.ipynb", 4))
        total = {key: total[key] + row[key] for key in total}
        lines.append(
            f"| `{stem}` | {row['autograded_cells']} | {row['autograded_points']:g} | {row['manual_cells']} "
            f"| {row['manual_points']:g} |"
        )
    lines.append(
        f"| all | {total['autograded_cells']:g} | {total['autograded_points']:g} | {total['manual_cells']:g} "
        f"| {total['manual_points']:g} |"
    )
    return "\n".join(lines)


def _points(notebook) -> dict:
    cells = graded_cells(notebook)
    auto = [c for c in cells if not c.metadata["nbgrader"].get("solution")]
    manual = [c for c in cells if c.metadata["nbgrader"].get("solution")]
    return {
        "autograded_cells": len(auto),
        "autograded_points": sum(float(c.metadata["nbgrader"]["points"]) for c in auto),
        "manual_cells": len(manual),
        "manual_points": sum(float(c.metadata["nbgrader"]["points"]) for c in manual),
    }


def _check_markup(notebook, path: Path) -> None:
    """Refuse markup nbgrader would grade wrongly: a solution region outside an answer cell, an
    answer cell without its region, a test cell that is not locked or has no points."""
    ids = set()
    for index, cell in enumerate(notebook.cells):
        meta = cell.metadata.get("nbgrader")
        has_region = BEGIN_SOLUTION in cell.source
        where = f"{path.name}, cell {index}"
        if meta is None:
            if has_region:
                raise C2FError(f"{where}: a solution region in a cell without nbgrader metadata")
            continue
        grade_id = meta.get("grade_id")
        if not grade_id or grade_id in ids:
            raise C2FError(f"{where}: grade_id {grade_id!r} missing or repeated")
        ids.add(grade_id)
        if meta.get("solution") and cell.cell_type == "code" and not solution_region(cell.source).strip():
            raise C2FError(f"{where} ({grade_id}): an answer cell with no solution between its markers")
        if meta.get("grade") and not meta.get("solution") and not (meta.get("locked") and meta.get("points")):
            raise C2FError(f"{where} ({grade_id}): a test cell must be locked and worth points")


def _for_students(notebook):
    """The copy nbgrader releases from: answer cells shown (the instructor version keeps worked
    solutions collapsed), our own metadata (the wrong answers) removed."""
    notebook = nbformat.from_dict(json.loads(json.dumps(notebook)))
    for cell in notebook.cells:
        cell.metadata.pop("c2f", None)
        if "nbgrader" in cell.metadata:
            cell.metadata.get("jupyter", {}).pop("source_hidden", None)
            if not cell.metadata.get("jupyter", True):
                del cell.metadata["jupyter"]
            if "tags" in cell.metadata:
                cell.metadata["tags"] = [tag for tag in cell.metadata["tags"] if tag != "solution"]
    return notebook


def _run_nbgrader(course_dir: Path, command: str, assignment: str, student: str | None = None) -> None:
    """One nbgrader command through its Python API, configured by the course's nbgrader_config.py;
    a failure raises with nbgrader's own log."""
    require("nbgrader", "the nbgrader course")
    from nbgrader.apps import NbGraderAPI
    from nbgrader.coursedir import CourseDirectory
    from traitlets.config import Config
    from traitlets.config.loader import PyFileConfigLoader

    config = Config(PyFileConfigLoader("nbgrader_config.py", path=str(course_dir)).load_config())
    with _quiet_nbgrader():
        api = NbGraderAPI(coursedir=CourseDirectory(config=config), config=config)
        result = getattr(api, command)(assignment, student) if student else getattr(api, command)(assignment)
    if not result["success"]:
        raise C2FError(
            f"nbgrader {command} {assignment} failed in {course_dir}:\n{result.get('log', '')}{result.get('error', '')}"
        )


@contextlib.contextmanager
def _quiet_nbgrader():
    """nbgrader logs every file it touches at INFO and its database layer warns; the API captures
    what matters into its result, so the root logger is kept quiet meanwhile."""
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # SQLAlchemy's session warnings from nbgrader's gradebook
            yield
    finally:
        root.setLevel(level)


def _scores(course_dir: Path, assignment: str, student: str, graded) -> list[CellGrade]:
    from nbgrader.api import Gradebook

    with Gradebook(f"sqlite:///{course_dir / 'gradebook.db'}") as gradebook:
        notebook = gradebook.find_submission_notebook(assignment, assignment, student)
        by_id = {grade.name: grade for grade in notebook.grades}
        grades = []
        for cell in graded_cells(graded):
            grade = by_id[cell.metadata["nbgrader"]["grade_id"]]
            kind = "manual" if cell.metadata["nbgrader"].get("solution") else "autograded"
            score = None if grade.needs_manual_grade else float(grade.score)
            grades.append(CellGrade(grade.name, kind, score, float(grade.max_score)))
    return grades
