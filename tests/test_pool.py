"""Worker processes for independent jobs (c2f.pool): one a job at most, results in the jobs' order."""

import os
from concurrent.futures import ProcessPoolExecutor

from c2f.pool import InProcess, process_pool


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
