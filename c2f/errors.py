"""The one exception type for errors a user can cause.

Bad files, bad rows, bad options: anything the user can fix raises :class:`C2FError` with a
message that names the file, the row or line, the field, and what is wrong. ``python -m c2f``
prints that message on one line and exits with code 2, without a traceback. Programming errors
stay ordinary Python exceptions.
"""

import importlib


class C2FError(Exception):
    """A user-caused error; the message says where (file, row, field) and what is wrong."""


def at(path, what, line=None, field=None):
    """Build an error naming ``path`` (and ``line`` / ``field`` when known) and ``what`` is wrong."""
    where = str(path)
    if line is not None:
        where += f", line {line}"
    if field is not None:
        where += f", field '{field}'"
    return C2FError(f"{where}: {what}")


# the optional packages and the extra of pyproject.toml that installs each (pip install -e ".[EXTRA]")
EXTRAS = {
    "onnx": "deploy",
    "onnxruntime": "deploy",
    "openvino": "deploy",
    "nncf": "deploy",
    "pycolmap": "sfm",
    "nbgrader": "course",
}


def require(module_name: str, purpose: str):
    """Import an optional package where it is used (heavy, and needed by nothing else), or raise a
    one-line C2FError naming the extra that installs it."""
    try:
        return importlib.import_module(module_name)
    except ImportError:
        extra = EXTRAS.get(module_name.split(".")[0])
        how = (
            f"pip install -e '.[{extra}]' (or pip install -r environment.txt)"
            if extra
            else f"pip install {module_name}"
        )
        raise C2FError(f"{purpose} needs the '{module_name}' package, which is not installed: {how}") from None
