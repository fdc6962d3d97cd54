"""The house rules that a reader relies on, checked: ruff, small files and functions, imports at
the top, and one place that unpickles (``torch.load``)."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO_ROOT

PACKAGE = REPO_ROOT / "c2f"
SOURCES = sorted(PACKAGE.rglob("*.py"))
MAX_FILE_LINES = 600
MAX_FUNCTION_LINES = 80
MAX_INNER_IMPORTS = 10


def parsed(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


@pytest.mark.parametrize("command", [["check"], ["format", "--check"]], ids=["check", "format"])
def test_ruff_passes(command):
    result = subprocess.run(
        [sys.executable, "-m", "ruff", *command, "."], cwd=REPO_ROOT, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_no_file_or_function_is_too_long_to_hold_in_ones_head():
    too_long = []
    for path in SOURCES:
        lines = path.read_text().count("\n")
        if lines > MAX_FILE_LINES:
            too_long.append(f"{path.relative_to(REPO_ROOT)}: {lines} lines")
        for node in ast.walk(parsed(path)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    too_long.append(f"{path.relative_to(REPO_ROOT)}:{node.lineno} {node.name}: {length} lines")
    assert not too_long, "\n".join(too_long)


def test_imports_of_c2f_sit_at_the_top_unless_a_comment_says_why():
    inner = []
    for path in SOURCES:
        source_lines = path.read_text().splitlines()
        for function in ast.walk(parsed(path)):
            if not isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(function):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("c2f"):
                    line = source_lines[node.lineno - 1]
                    assert "#" in line or "#" in source_lines[node.lineno - 2], (
                        f"{path.relative_to(REPO_ROOT)}:{node.lineno}: an import inside a function needs a reason"
                    )
                    inner.append(f"{path.relative_to(REPO_ROOT)}:{node.lineno}")
    assert len(inner) <= MAX_INNER_IMPORTS, inner


def test_torch_load_is_called_in_one_place():
    calls = []
    for path in SOURCES:
        for node in ast.walk(parsed(path)):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "load"
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "torch"
            ):
                assert any(k.arg == "weights_only" and getattr(k.value, "value", None) is True for k in node.keywords)
                calls.append(str(path.relative_to(REPO_ROOT)))
    assert calls == ["c2f/checkpoint.py"]
