"""Writing result files: one JSON writer for reports, settings, manifests and studies."""

from __future__ import annotations

import json
from pathlib import Path


def write_json(path, data, indent: int = 1, sort_keys: bool = False) -> Path:
    """``data`` as JSON text with a final newline (LF line ends, UTF-8), parent folders made.
    ``sort_keys`` makes the bytes depend on the content only (the renderer's manifests)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=indent, sort_keys=sort_keys) + "\n", encoding="utf-8", newline="\n")
    return path
