"""A key for the code that computes something: a hash of the c2f modules a module imports.

The cache of trained runs (:func:`c2f.study.cache.cached_run`) is keyed by it, so that a change to
the model, the loss, the data pipeline or the training loop trains again instead of handing
back a model that the current code would not produce. The hash is of each module's syntax tree
without docstrings, so comments, docstrings and formatting change nothing.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import subprocess
from pathlib import Path

PACKAGE = "c2f"
PACKAGE_DIR = Path(__file__).resolve().parents[1]  # c2f/ (this file is c2f/study/code_version.py)


def source_fingerprint(source: str) -> str:
    """A hash of Python ``source`` that ignores comments, docstrings and layout."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
            value = body[0].value
            if isinstance(value, ast.Constant) and isinstance(value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return hashlib.sha256(ast.dump(tree, annotate_fields=False).encode()).hexdigest()


def _module_file(name: str) -> Path | None:
    """The source file of c2f module ``name``, found without importing it; None if no such module."""
    folder = PACKAGE_DIR.joinpath(*name.split(".")[1:])
    for path in (folder / "__init__.py", folder.with_suffix(".py")):
        if path.is_file() and (path.name == "__init__.py" or folder != PACKAGE_DIR):
            return path
    return None


def _imported_modules(name: str, tree: ast.AST, is_package: bool) -> set[str]:
    """The c2f modules that module ``name`` imports (absolute or relative), by its syntax tree."""
    found = set()
    package = name if is_package else name.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)  # `from c2f.data import labels`
    return {module for module in found if module == PACKAGE or module.startswith(PACKAGE + ".")}


def imported_closure(name: str) -> list[str]:
    """``name`` and every c2f module it imports, directly or not (sorted)."""
    seen, todo = set(), [name]
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        path = _module_file(module)
        if path is None:
            continue  # a name imported from a module, not a module
        seen.add(module)
        tree = ast.parse(path.read_text())
        todo.extend(_imported_modules(module, tree, path.name == "__init__.py") - seen)
    return sorted(seen)


@functools.cache
def code_key(name: str) -> str:
    """A hash of the code of module ``name`` and every c2f module it imports."""
    digest = hashlib.sha256()
    for module in imported_closure(name):
        digest.update(f"{module}:{source_fingerprint(_module_file(module).read_text())}\n".encode())
    return digest.hexdigest()


def code_record() -> dict:
    """Which code computed a result, for the results' JSON: the git commit of this checkout (None
    outside a git checkout), whether c2f/ differed from it, and :func:`code_key` of the training code."""
    record = {"commit": None, "c2f_modified": None, "training_code_key": code_key("c2f.train")}
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=PACKAGE_DIR, capture_output=True, text=True, timeout=30, check=True
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--", "."], cwd=PACKAGE_DIR, capture_output=True, text=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return record
    return {**record, "commit": commit, "c2f_modified": bool(status.strip())}
