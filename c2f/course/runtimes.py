"""How long each notebook takes, measured, and written into its header.

:func:`measure_runtimes` executes every notebook twice top to bottom in a fresh kernel (kernel
start included, as ``jupyter nbconvert --execute`` does): first with an empty data cache of its
own (cold: it renders and trains what it needs), then again with that cache (warm). The warm run
can be saved as the committed, executed notebook. :func:`write_runtime_headers` replaces each
header's runtime paragraph (the one starting ``RUNTIME_MARK``) with the measured numbers, and
:func:`header_runtimes` reads them back (``tests/test_course.py`` compares them with the cell
timings the committed notebooks carry).
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import time
from pathlib import Path

import nbformat

from c2f.course.assignments import NOTEBOOKS
from c2f.data.synthetic.cache import default_cache_root
from c2f.errors import C2FError

RUNTIME_MARK = "**Runtime on 2 CPU cores**"
HEADER = (
    RUNTIME_MARK + " (measured by `python -m c2f course runtimes`: the notebook executed top to bottom in a "
    "fresh kernel, kernel start included, on an otherwise idle machine): cold {cold} with an empty data cache "
    "{cold_note}, warm {warm} once the cache holds them."
)
WARM_ONLY_HEADER = (
    RUNTIME_MARK + " (measured by `python -m c2f course runtimes --warm-only`: the notebook executed top to "
    "bottom in a fresh kernel, kernel start included): warm {warm} with the data cache holding what it needs; "
    "cold not measured on this code (into an empty cache it first renders and trains what it needs)."
)
# cold within this share of warm: the notebook caches nothing that matters, and the header says so
CACHED_NOTHING_SHARE = 0.25
# the paragraph up to a blank line, or up to a "**Cache:**" sentence in it, which is kept
_PARAGRAPH = re.compile(re.escape(RUNTIME_MARK) + r".*?(?=\n\s*\n|\Z|\s\*\*Cache:\*\*)", re.S)
_DURATION = r"\d+ (?:min \d+ s|s)"
_COLD = re.compile(rf"cold (?P<cold>{_DURATION}) with")
_WARM = re.compile(rf"warm (?P<warm>{_DURATION}) (?:once|with)")

__all__ = [
    "RUNTIME_MARK",
    "executed_span_s",
    "format_duration",
    "header_runtimes",
    "measure_runtimes",
    "parse_duration",
    "write_runtime_headers",
]


def format_duration(seconds: float) -> str:
    """``"48 s"``, ``"2 min 05 s"``: whole seconds."""
    seconds = round(seconds)
    return f"{seconds} s" if seconds < 60 else f"{seconds // 60} min {seconds % 60:02d} s"


def parse_duration(text: str) -> float:
    """The seconds of a :func:`format_duration` string."""
    match = re.fullmatch(r"\s*(?:(\d+) min)?\s*(?:(\d+) s)?\s*", text)
    if not match or not any(match.groups()):
        raise ValueError(f"not a duration: {text!r}")
    return 60.0 * int(match.group(1) or 0) + int(match.group(2) or 0)


def execute_notebook(path: Path, cache: Path, timeout_s: int = 1800):
    """``path`` executed in a fresh kernel in its own folder with ``$C2F_DATA_CACHE`` = ``cache``;
    returns (the executed notebook, wall seconds including the kernel's start)."""
    from nbclient import NotebookClient

    notebook = nbformat.read(path, 4)
    previous = os.environ.get("C2F_DATA_CACHE")
    os.environ["C2F_DATA_CACHE"] = str(cache)  # the kernel inherits this process's environment
    try:
        start = time.perf_counter()
        NotebookClient(notebook, timeout=timeout_s, resources={"metadata": {"path": str(path.parent)}}).execute()
        seconds = time.perf_counter() - start
    finally:
        if previous is None:
            os.environ.pop("C2F_DATA_CACHE", None)
        else:
            os.environ["C2F_DATA_CACHE"] = previous
    notebook.metadata.pop("widgets", None)  # widget state is not committed
    return notebook, seconds


def measure_runtimes(notebooks=None, save_warm: bool = False, warm_only: bool = False, log=print) -> dict:
    """Cold and warm seconds of each notebook (default: all of ``notebooks/``); ``save_warm``
    writes each warm run over its notebook (the committed, executed version). ``warm_only``: one
    run with the data cache as it is (``cold_s`` None)."""
    paths = [Path(p) for p in notebooks] if notebooks else sorted(NOTEBOOKS.glob("*.ipynb"))
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:  # before any notebook runs
        raise C2FError(f"no notebook file {', '.join(missing)} (give paths, e.g. notebooks/01_data_loading.ipynb)")
    results = {}
    for path in paths:
        if warm_only:
            cold = None
            executed, warm = execute_notebook(path, default_cache_root())
        else:
            with tempfile.TemporaryDirectory(prefix="c2f-cold-cache-") as cache:
                _, cold = execute_notebook(path, Path(cache))
                executed, warm = execute_notebook(path, Path(cache))
        if save_warm:
            path.write_text(nbformat.writes(executed) + "\n")
        results[path.stem] = {"cold_s": None if cold is None else round(cold, 1), "warm_s": round(warm, 1)}
        cold_text = "not measured" if cold is None else format_duration(cold)
        log(f"{path.stem}: cold {cold_text}, warm {format_duration(warm)}")
    return results


def write_runtime_headers(results: dict, notebooks_dir: Path = NOTEBOOKS) -> None:
    """Replace the runtime paragraph of each measured notebook's first cell with its numbers."""
    for stem, row in results.items():
        path = Path(notebooks_dir) / f"{stem}.ipynb"
        notebook = nbformat.read(path, 4)
        header = notebook.cells[0]
        if _PARAGRAPH.search(header.source) is None:
            raise C2FError(f"{path.name}: its first cell has no paragraph starting {RUNTIME_MARK}")
        if row["cold_s"] is None:
            text = WARM_ONLY_HEADER.format(warm=format_duration(row["warm_s"]))
        else:
            nothing_cached = row["cold_s"] <= (1 + CACHED_NOTHING_SHARE) * row["warm_s"]
            cold_note = "(it needs nothing cached)" if nothing_cached else "(it renders and trains what it needs there)"
            text = HEADER.format(
                cold=format_duration(row["cold_s"]), warm=format_duration(row["warm_s"]), cold_note=cold_note
            )
        found = _PARAGRAPH.search(header.source)
        header.source = header.source[: found.start()] + text + header.source[found.end() :]
        path.write_text(nbformat.writes(notebook) + "\n")


def header_runtimes(path: Path) -> dict:
    """The cold and warm seconds a notebook's header states (cold None where it says it was not
    measured)."""
    header = "".join(json.loads(Path(path).read_text())["cells"][0]["source"])
    found = _PARAGRAPH.search(header)
    warm = _WARM.search(found.group(0)) if found else None
    if warm is None:
        raise C2FError(f"{Path(path).name}: no measured runtime paragraph in its header")
    cold = _COLD.search(found.group(0))
    return {
        "cold_s": parse_duration(cold.group("cold")) if cold else None,
        "warm_s": parse_duration(warm.group("warm")),
    }


def executed_span_s(path: Path) -> float:
    """Seconds from the first cell's start to the last cell's end of a committed, executed
    notebook (its cells' ``execution`` timestamps); kernel start not included."""
    from datetime import datetime

    stamps = []
    for cell in json.loads(Path(path).read_text())["cells"]:
        timing = cell.get("metadata", {}).get("execution", {})
        if "iopub.execute_input" in timing and "shell.execute_reply" in timing:
            stamps.append((timing["iopub.execute_input"], timing["shell.execute_reply"]))
    if not stamps:
        raise C2FError(f"{Path(path).name}: no cell carries execution timestamps (execute it first)")
    parse = lambda stamp: datetime.fromisoformat(stamp.replace("Z", "+00:00"))  # noqa: E731
    return (parse(stamps[-1][1]) - parse(stamps[0][0])).total_seconds()
