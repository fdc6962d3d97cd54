"""Imports point one way: the layers of the library, from the foundations up, and no module
imports one of a higher layer. Training loads nothing of the deployment, study or command-line
wings, nor the optional packages (checked in a fresh process)."""

import ast
import fnmatch
import subprocess
import sys

from conftest import REPO_ROOT

# Lowest first. A module may import modules of lower layers, and of its own layer when both sit
# in the same package (the renderer's files, the engine's, the studies').
LAYERS = (
    ("c2f", "c2f.errors", "c2f.files", "c2f.geometry", "c2f.pool"),
    ("c2f.config", "c2f.checkpoint", "c2f.data", "c2f.data.*", "c2f.depthwise", "c2f.pointwise"),
    ("c2f.backbone", "c2f.transformer", "c2f.loss", "c2f.clustering"),
    ("c2f.model",),
    ("c2f.official",),
    ("c2f.engine", "c2f.engine.*", "c2f.evaluate"),
    ("c2f.train",),
    ("c2f.deploy", "c2f.deploy.*"),
    ("c2f.predictor", "c2f.viz"),
    ("c2f.study", "c2f.study.*", "c2f.course", "c2f.course.*"),
    ("c2f.cli", "c2f.cli.*", "c2f.__main__"),
)
OPTIONAL = ("onnx", "onnxruntime", "openvino", "nncf", "pycolmap")


def module_name(path) -> str:
    parts = list(path.relative_to(REPO_ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(module: str) -> int:
    for index, patterns in enumerate(LAYERS):
        if any(fnmatch.fnmatchcase(module, pattern) for pattern in patterns):
            return index
    raise AssertionError(f"{module} is in no layer of LAYERS: add it")


def c2f_imports(path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "c2f":
            found.add(node.module)
            # `from c2f.study import paper` imports the module c2f.study.paper
            found.update(
                f"{node.module}.{alias.name}"
                for alias in node.names
                if (REPO_ROOT / node.module.replace(".", "/") / f"{alias.name}.py").is_file()
            )
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.split(".")[0] == "c2f")
    return found


def package(module: str) -> str:
    return module.rpartition(".")[0]


def test_no_module_imports_a_higher_layer():
    upward = []
    for path in sorted((REPO_ROOT / "c2f").rglob("*.py")):
        source = module_name(path)
        for target in c2f_imports(path):
            if target == source or target.startswith(source + "."):
                continue
            same_layer_same_package = layer(target) == layer(source) and (
                package(target).startswith(package(source) or "c2f") or package(source).startswith(package(target))
            )
            if layer(target) > layer(source) or (layer(target) == layer(source) and not same_layer_same_package):
                upward.append(f"{source} (layer {layer(source)}) imports {target} (layer {layer(target)})")
    assert not upward, "\n".join(upward)


def test_the_layers_are_not_empty_and_name_real_modules():
    modules = {module_name(path) for path in (REPO_ROOT / "c2f").rglob("*.py")}
    for patterns in LAYERS:
        for pattern in patterns:
            assert any(fnmatch.fnmatchcase(module, pattern) for module in modules), pattern


def test_training_loads_no_wing_and_no_optional_package():
    probe = (
        "import sys, c2f.train\n"
        "print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] in "
        f"{OPTIONAL!r} or m.startswith(('c2f.deploy', 'c2f.study', 'c2f.course', 'c2f.cli')))))"
    )
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split()
    assert loaded == []


def test_the_command_line_parses_without_torch():
    # --help must be quick: torch alone takes about two seconds to import
    probe = "import sys, c2f.cli.main; c2f.cli.main.build_parser(); print('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.strip() == (
        "False"
    )
