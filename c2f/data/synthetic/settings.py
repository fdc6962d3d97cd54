"""Render settings: the size presets, their checked overrides, and the manifest that records them.

A render's ``synthetic.json`` (:data:`MANIFEST_FILE`) holds its preset, seed, settings, scene
names and :data:`RENDERER_VERSION`; the cache compares it to tell a usable render.
"""

import json
from pathlib import Path

from c2f.data.synthetic.layouts import SCENE_KINDS
from c2f.errors import C2FError

#: Bump when the renderer's output changes, so cached renders are redone.
RENDERER_VERSION = 4


#: Size presets. ``scenes`` lists scene kinds (see :data:`SCENE_KINDS`); scene ``i`` is named
#: ``<kind>_<letter i>``. ``test_sequences`` whole sequences per scene are held out for testing,
#: drawn among the first ``held_out_among`` (default: all of them). ``tiny`` renders 22 walks a
#: scene but draws its held-out walk among the first three, so its test walk and those three are
#: the bytes a three-walk render gives: more training walks, the same test set.
SYNTH_PRESETS: dict[str, dict] = {
    "tiny": {
        "scenes": ["office", "courtyard", "lounge", "hall"],
        "sequences": 22,
        "test_sequences": 1,
        "held_out_among": 3,
        "frames": 48,
        "frame_stride": 4,
        "width": 128,
        "height": 96,
        "photometric": True,
    },
    "small": {
        "scenes": ["office", "courtyard", "kitchen", "hall", "plaza"],
        "sequences": 4,
        "test_sequences": 1,
        "frames": 80,
        "frame_stride": 3,
        "width": 160,
        "height": 120,
        "photometric": True,
    },
    "bench": {
        "scenes": ["office", "courtyard", "kitchen", "plaza", "lounge", "street", "hall"],
        "sequences": 5,
        "test_sequences": 2,
        "frames": 120,
        "frame_stride": 2,
        "width": 160,
        "height": 120,
        "photometric": True,
    },
}

#: The settings file at a render's root, written last: it marks a finished render.
MANIFEST_FILE = "synthetic.json"


def render_manifest(preset, seed, settings, names) -> dict:
    """The content of a render's :data:`MANIFEST_FILE`."""
    return {
        "format": "c2f synthetic 7-Scenes layout",
        "renderer_version": RENDERER_VERSION,
        "preset": preset,
        "seed": int(seed),
        "settings": settings,
        "scene_names": names,
    }


def read_manifest(folder) -> dict | None:
    """The :data:`MANIFEST_FILE` of the render in ``folder`` (what :func:`render_manifest` wrote);
    None where the folder has none. One that cannot be read or lacks its settings and scene names
    is a :class:`C2FError` naming the file."""
    manifest = Path(folder) / MANIFEST_FILE
    if not manifest.is_file():
        return None
    try:
        content = json.loads(manifest.read_text(encoding="utf-8"))
        if not isinstance(content.get("settings"), dict) or not isinstance(content.get("scene_names"), list):
            raise ValueError
    except (OSError, ValueError, AttributeError):
        raise C2FError(f"{manifest}: not a readable synthetic render manifest (settings and scene_names)") from None
    return content


def resolve_settings(
    preset="tiny",
    num_scenes=None,
    sequences=None,
    frames=None,
    width=None,
    height=None,
    photometric=None,
    frame_stride=None,
) -> dict:
    """A preset's settings with the given overrides, checked (bad values are user errors)."""
    if preset not in SYNTH_PRESETS:
        raise C2FError(f"unknown synthetic preset '{preset}': expected one of {', '.join(SYNTH_PRESETS)}")
    settings = json.loads(json.dumps(SYNTH_PRESETS[preset]))
    kinds = list(settings["scenes"])
    if num_scenes is not None:
        if int(num_scenes) < 1:
            raise C2FError(f"--scenes must be at least 1, got {num_scenes}")
        order = kinds + [k for k in SCENE_KINDS if k not in kinds]
        settings["scenes"] = [order[i % len(order)] for i in range(int(num_scenes))]
    unknown = [k for k in settings["scenes"] if k not in SCENE_KINDS]
    if unknown:
        raise C2FError(
            f"preset '{preset}': unknown scene kind(s) {', '.join(unknown)} (known: {', '.join(SCENE_KINDS)})"
        )
    if sequences is not None:
        settings["sequences"] = int(sequences)
    if settings["sequences"] < 2:
        raise C2FError(f"--sequences must be at least 2 (one is held out for testing), got {settings['sequences']}")
    settings["test_sequences"] = max(1, min(int(settings["test_sequences"]), settings["sequences"] - 1))
    if "held_out_among" in settings:  # only where a preset sets it, so the others' manifests stay as they were
        among = min(int(settings["held_out_among"]), settings["sequences"])
        settings["held_out_among"] = max(among, settings["test_sequences"])
    if frames is not None:
        settings["frames"] = int(frames)
    if settings["frames"] < 2:
        raise C2FError(f"--frames must be at least 2, got {settings['frames']}")
    if width is not None and height is None:
        height = int(round(int(width) * 3 / 4))
    if height is not None and width is None:
        width = int(round(int(height) * 4 / 3))
    if width is not None:
        settings["width"], settings["height"] = int(width), int(height)
    if not (8 <= settings["width"] <= 4096 and 8 <= settings["height"] <= 4096):
        raise C2FError(
            f"--width/--height must be between 8 and 4096 pixels, got {settings['width']}×{settings['height']}"
        )
    if photometric is not None:
        settings["photometric"] = bool(photometric)
    if frame_stride is not None:
        settings["frame_stride"] = int(frame_stride)
    if settings.setdefault("frame_stride", 1) < 1:
        raise C2FError(f"--frame-stride must be at least 1, got {settings['frame_stride']}")
    return settings
