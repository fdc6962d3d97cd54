"""The command line: every subcommand has --help; user errors are one line and exit code 2."""

import subprocess
import sys

import pytest
from conftest import REPO_ROOT

COMMANDS = [
    "synth",
    "prepare",
    "cluster",
    "convert-official",
    "train",
    "evaluate",
    "predict",
    "demo",
    "bench",
    "export",
]


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "c2f", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=300
    )


def test_help_lists_every_subcommand():
    result = run("--help")
    assert result.returncode == 0
    for command in COMMANDS:
        assert command in result.stdout


@pytest.mark.parametrize("command", COMMANDS)
def test_each_subcommand_has_help(command):
    result = run(command, "--help")
    assert result.returncode == 0 and "usage:" in result.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (["cluster", "missing.csv", "--kx", "1", "--kq", "1", "--out", "c.json"], "missing.csv: labels file not found"),
        (["evaluate", "--checkpoint", "none.pt", "--data", ".", "--labels", "x.csv"], "none.pt: checkpoint not found"),
        (["prepare", "7scenes", "no_such_folder", "--out", "x.csv"], "no_such_folder: 7-Scenes root is not a folder"),
        (["train", "--preset", "nope", "--data", ".", "--labels", "x.csv", "--out", "run"], "unknown preset 'nope'"),
        (["synth", "--preset", "huge", "--out", "x"], "unknown synthetic preset 'huge'"),
    ],
)
def test_user_errors_are_one_line_without_traceback(args, message, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "c2f", *args], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("c2f: error:") and message in lines[0], result.stderr
