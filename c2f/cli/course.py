"""``python -m c2f course``: the classroom edition of the notebook series.

* ``course build --out DIR``: the nbgrader course folder (instructor versions in ``source/``, the
  student release in ``release/``, the gradebook), :func:`c2f.course.assignments.build_course`;
* ``course grade SUBMISSION --course DIR``: ``nbgrader autograde`` of one filled-in notebook, the
  points of every graded cell printed;
* ``course site --out DIR``: the static course book of the executed notebooks (Jupyter Book 1);
* ``course runtimes``: each notebook executed cold and warm, the numbers written into its header.

:data:`COURSE_COMMANDS` lists the parser for :mod:`c2f.cli.main`.
"""

from __future__ import annotations

from pathlib import Path

from c2f.errors import C2FError


def _add_course(commands) -> None:
    course = commands.add_parser(
        "course",
        help="the classroom edition: nbgrader release and autograding, the course site, notebook runtimes",
        description="Build the nbgrader course of the notebook series (student release without solutions, "
        "instructor version), grade a filled-in notebook, build the static course site, or measure the "
        "notebooks' runtimes into their headers.",
    )
    course.add_argument("action", choices=["build", "grade", "site", "runtimes"])
    course.add_argument("submission", nargs="?", type=Path, help="grade: the filled-in notebook")
    course.add_argument("--out", type=Path, help="build, site: the folder to write")
    course.add_argument("--course", type=Path, help="grade: the course folder `course build` wrote")
    course.add_argument("--assignment", help="grade: the assignment (default: the submission's file name)")
    course.add_argument("--student", default="student", help="grade: the student id in the gradebook")
    course.add_argument(
        "--notebooks", nargs="+", type=Path, help="build, runtimes: only these notebooks (default: all of notebooks/)"
    )
    course.add_argument(
        "--save", action="store_true", help="runtimes: save each warm run as the committed, executed notebook"
    )
    course.add_argument(
        "--warm-only",
        action="store_true",
        help="runtimes: one run each with the data cache as it is (no cold run into an empty cache)",
    )
    course.set_defaults(run=_course)


def _course(args) -> None:
    # nbformat (under every course module) takes seconds to import: only when a course command runs
    from c2f.course import assignments, runtimes, site

    if args.action in ("build", "site") and args.out is None:
        raise C2FError(f"course {args.action} needs --out DIR")
    if args.action == "build":
        chosen = [path.stem for path in args.notebooks] if args.notebooks else None
        summary = assignments.build_course(args.out, assignments=chosen)
        print(f"student release: {args.out / 'release'}; instructor versions: {args.out / 'source'}")
        print(f"{sum(row['autograded_points'] for row in summary.values()):g} autograded points in all")
    elif args.action == "grade":
        _grade(args, assignments.grade_submission)
    elif args.action == "site":
        report = site.build_site(args.out, log=print)
        print(f"{report['page_count']} pages in {report['build_seconds']:.0f} s: open {args.out / 'index.html'}")
    else:
        runtimes.write_runtime_headers(
            runtimes.measure_runtimes(args.notebooks, save_warm=args.save, warm_only=args.warm_only)
        )


def _grade(args, grade_submission) -> None:
    if args.submission is None or args.course is None:
        raise C2FError("course grade needs the submission notebook and --course DIR")
    assignment = args.assignment or args.submission.stem
    grades = grade_submission(args.course, assignment, args.submission, args.student)
    print(f"{'cell':24s} {'kind':11s} points")
    for grade in grades:
        score = "by hand" if grade.score is None else f"{grade.score:g}"
        print(f"{grade.grade_id:24s} {grade.kind:11s} {score} / {grade.max_score:g}")
    auto = [g for g in grades if g.kind == "autograded"]
    print(f"autograded: {sum(g.score for g in auto):g} / {sum(g.max_score for g in auto):g}")


COURSE_COMMANDS = (_add_course,)
