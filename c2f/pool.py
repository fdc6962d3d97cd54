"""Worker processes for independent jobs: the renderer's walks, the SfM check's scenes.

Jobs that do many small numpy or single-threaded library operations gain nothing from threads,
so they run in processes, one a usable core. Spawn, not fork: the caller may hold torch's thread
pools (a notebook kernel, a test run). Spawn imports the caller's main module in every worker, so
where that would run a script's top level again (:func:`main_runs_again`) the jobs stay in this
process.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def usable_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class InProcess:
    """What :func:`process_pool` gives for one worker: ``map`` in this process."""

    def map(self, function, jobs):
        return map(function, jobs)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def process_pool(workers: int | None, jobs: int):
    """A spawned process pool of ``workers`` (None: one a usable core), at most one a job; this
    process alone (:class:`InProcess`) for one worker or where a worker would run the caller's
    script again. Use it as a context manager; its ``map`` yields results in the jobs' order."""
    if workers is None:
        workers = usable_cores()
    workers = max(1, min(int(workers), jobs))
    if workers == 1 or main_runs_again():
        return InProcess()
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


def main_runs_again(main=None) -> bool:
    """Whether a spawned worker would run the main module's top level again: a script (or a module
    run with ``python -m``, not a package's ``__main__``) with no ``if __name__ == "__main__"`` in
    its source. Spawn imports such a main module in every worker, so a script that renders at its
    top level would render again there (and its workers would fail to start); a notebook kernel,
    ``python -c``, ``python -m c2f`` and a guarded script (pytest's) are safe."""
    main = sys.modules.get("__main__") if main is None else main
    spec_name = getattr(getattr(main, "__spec__", None), "name", None)
    if spec_name is not None and (spec_name == "__main__" or spec_name.endswith(".__main__")):
        return False
    path = getattr(main, "__file__", None)
    if path is None or Path(path).stem == "ipython":  # spawn skips these too
        return False
    try:
        source = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return True
    return "__main__" not in source
