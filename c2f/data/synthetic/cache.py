"""The render cache: one render per (preset, seed), made once and reused.

:func:`ensure_rendered` keeps renders in a cache folder (``$C2F_DATA_CACHE`` or
``<repository>/data/cache``). A cached render is used while its manifest matches the preset's
settings and :data:`~c2f.data.synthetic.settings.RENDERER_VERSION`; otherwise it is rendered again.
"""

import os
import shutil
import uuid
from pathlib import Path

from filelock import FileLock

from c2f.data.synthetic.settings import read_manifest, render_manifest, resolve_settings
from c2f.data.synthetic.writer import render_dataset
from c2f.errors import C2FError


def default_cache_root() -> Path:
    """``$C2F_DATA_CACHE`` if set, else ``<repository>/data/cache``."""
    if os.environ.get("C2F_DATA_CACHE"):
        return Path(os.environ["C2F_DATA_CACHE"])
    return (
        Path(__file__).resolve().parents[3] / "data" / "cache"
    )  # __file__ is <repository>/c2f/data/synthetic/cache.py


def ensure_rendered(preset="tiny", seed=0, cache_root=None, progress=False) -> Path:
    """The folder of preset ``preset`` rendered with ``seed``, rendering it only if the cache
    lacks it (or holds it from another renderer version or other settings).

    The render goes into a temporary sibling folder that is renamed into place at the end, so an
    interrupted render never leaves a half-written cache; its ``synthetic.json`` is the marker. A
    file lock makes processes that ask for the same render at once (``pytest -n``, two notebooks)
    render it once: the others wait and read it.
    """
    settings = resolve_settings(preset)
    root = Path(cache_root) if cache_root is not None else default_cache_root()
    target = root / f"synthetic-{preset}-seed{int(seed)}"
    if _cache_is_valid(target, preset, seed, settings):
        return target
    root.mkdir(parents=True, exist_ok=True)
    with FileLock(str(root / f".{target.name}.lock")):
        if _cache_is_valid(target, preset, seed, settings):  # another process rendered it while this one waited
            return target
        return _render_into(target, preset, seed, progress)


def _render_into(target: Path, preset, seed, progress) -> Path:
    """Render into a temporary sibling of ``target``, then rename it into place (replacing a stale
    render of another renderer version or other settings)."""
    temporary = target.parent / f".{target.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        render_dataset(temporary, preset=preset, seed=seed, progress=progress)
        if target.exists():
            shutil.rmtree(target)
        os.replace(temporary, target)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    return target


def _cache_is_valid(folder: Path, preset, seed, settings) -> bool:
    try:
        manifest = read_manifest(folder)
    except C2FError:  # a damaged render is rendered again
        return False
    return manifest is not None and manifest == render_manifest(preset, seed, settings, manifest["scene_names"])
