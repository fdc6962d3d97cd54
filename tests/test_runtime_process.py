"""Runs tests/test_runtime.py in a Python process of its own and asserts that all of it passes.

OpenVINO and NNCF load native thread pools (TBB) beside PyTorch's OpenMP. After the runtime tests
ran inside the one long pytest process, a later, unrelated test once died of a segmentation
fault; in a fresh process of their own they cannot take the rest of the suite down with them.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import CHILD_PROCESS

RUNTIME_TESTS = Path(__file__).with_name("test_runtime.py")
pytestmark = pytest.mark.slow  # a few minutes: it may train the tiny model first


def test_the_runtime_tests_pass_in_a_process_of_their_own():
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs", str(RUNTIME_TESTS)]
    result = subprocess.run(
        command, env={**os.environ, CHILD_PROCESS: "1"}, capture_output=True, text=True, cwd=RUNTIME_TESTS.parent
    )
    report = result.stdout[-4000:] + result.stderr[-2000:]
    assert result.returncode == 0, report
    summary = result.stdout.strip().splitlines()[-1]
    # every test ran and passed: none failed, none was skipped (a missing package would skip all)
    assert re.search(r"\b\d+ passed\b", summary) and not re.search(r"failed|skipped|error", summary), report
