"""The command line: every subcommand has --help; user errors are one line and exit code 2."""

import subprocess
import sys

import pytest
from conftest import REPO_ROOT, run_cli

COMMANDS = [
    "synth",
    "prepare",
    "reconstruct",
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
        (["bench", "sfm", "--preset", "tiny", "--scenes", "lobby"], "no scene lobby in the tiny preset"),
        # an integer argparse accepts, below the renderer's own bound
        (["synth", "--out", "x", "--sequences", "1"], "--sequences must be at least 2"),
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


# Each numeric option with the other arguments its command needs, and values it must refuse:
# zero where zero means nothing, negatives, non-integers and, for bounded ones, both sides.
POSITIVE, NON_NEGATIVE = ("0", "-1", "abc", "2.5"), ("-1", "abc", "2.5")
SYNTH_COUNTS = ("--scenes", "--sequences", "--frames", "--width", "--height", "--frame-stride")
NUMERIC_OPTIONS = [
    *[(["synth", "--out", "x"], option, POSITIVE) for option in SYNTH_COUNTS],
    (["synth", "--out", "x"], "--seed", NON_NEGATIVE),
    (["cluster", "l.csv", "--kq", "1", "--out", "c.json"], "--kx", NON_NEGATIVE),
    (["cluster", "l.csv", "--kx", "1", "--out", "c.json"], "--kq", NON_NEGATIVE),
    (["convert-official", "a.pth", "--out", "c.pt"], "--kx", NON_NEGATIVE),
    (["convert-official", "a.pth", "--out", "c.pt"], "--kq", NON_NEGATIVE),
    (["evaluate", "--checkpoint", "c.pt", "--data", ".", "--labels", "l.csv"], "--batch-size", POSITIVE),
    (["bench", "accuracy"], "--repeats", POSITIVE),
    (["bench", "latency"], "--threads", POSITIVE),
    (["export", "--checkpoint", "c.pt", "--onnx", "m.onnx"], "--image-size", ("0", "-1", "15", "401", "abc")),
    (["export", "--checkpoint", "c.pt", "--onnx", "m.onnx"], "--opset", ("0", "-1", "13", "21", "abc")),
    (["demo", "--out", "run"], "--seed", NON_NEGATIVE),
]


@pytest.mark.parametrize(
    "args",
    [base + [option, value] for base, option, values in NUMERIC_OPTIONS for value in values],
    ids=" ".join,
)
def test_a_bad_number_is_a_usage_error_naming_the_option(args, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written, but if it were, not into the repository
    result = run_cli(*args)
    assert result.returncode == 2 and result.stdout == ""
    assert "Traceback" not in result.stderr and not list(tmp_path.iterdir())
    # argparse prints its usage, then one line: "python -m c2f synth: error: argument --scenes: ..."
    option, value = args[-2:]
    last = result.stderr.strip().splitlines()[-1]
    assert f"error: argument {option}: " in last and value in last, result.stderr


@pytest.mark.parametrize(
    "assignment, field", [("batch_size=0", "batch_size"), ("lr=abc", "lr"), ("epochs=-1", "epochs")]
)
def test_a_bad_training_setting_is_one_line_naming_the_field(assignment, field, tmp_path):
    result = run_cli(
        "train", "--data", tmp_path, "--labels", tmp_path / "l.csv", "--out", tmp_path / "run", "--set", assignment
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("c2f: error:") and f"'{field}'" in lines[0], result.stderr
    assert not (tmp_path / "run").exists()
