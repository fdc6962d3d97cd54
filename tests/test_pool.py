"""Worker processes for independent jobs (c2f.pool): one a job at most, results in the jobs' order."""

import importlib.machinery
import os
import types
from concurrent.futures import ProcessPoolExecutor

from c2f.pool import InProcess, main_runs_again, process_pool


def pid_and_square(number: int) -> tuple[int, int]:
    return os.getpid(), number * number


def test_one_worker_or_one_job_runs_in_this_process():
    for workers, jobs in ((1, 5), (4, 1)):
        with process_pool(workers, jobs) as pool:
            assert isinstance(pool, InProcess)
            assert list(pool.map(pid_and_square, [3])) == [(os.getpid(), 9)]


def test_workers_run_the_jobs_in_other_processes_and_return_them_in_order():
    with process_pool(2, 6) as pool:
        assert isinstance(pool, ProcessPoolExecutor)
        results = list(pool.map(pid_and_square, range(6)))
    assert [square for _, square in results] == [0, 1, 4, 9, 16, 25]
    assert os.getpid() not in {pid for pid, _ in results}


def test_a_script_that_a_worker_would_run_again_keeps_the_jobs_in_its_own_process(tmp_path):
    # spawn imports the main module in every worker: an unguarded script would render again there
    unguarded, guarded = tmp_path / "unguarded.py", tmp_path / "guarded.py"
    unguarded.write_text("from c2f.data.synthetic import ensure_rendered\nensure_rendered('tiny')\n")
    guarded.write_text(
        "from c2f.data.synthetic import ensure_rendered\nif __name__ == '__main__':\n    ensure_rendered('tiny')\n"
    )

    def main_module(name, **attributes):
        module = types.ModuleType(name)
        module.__dict__.update(attributes)
        return module

    assert main_runs_again(main_module("__main__", __file__=str(unguarded), __spec__=None))
    assert not main_runs_again(main_module("__main__", __file__=str(guarded), __spec__=None))
    package_main = importlib.machinery.ModuleSpec("c2f.__main__", None)  # python -m c2f
    assert not main_runs_again(main_module("__main__", __file__=str(unguarded), __spec__=package_main))
    plain_module = importlib.machinery.ModuleSpec("my_script", None)  # python -m my_script
    assert main_runs_again(main_module("__main__", __file__=str(unguarded), __spec__=plain_module))
    assert not main_runs_again(main_module("__main__", __spec__=None))  # python -c, a notebook kernel
