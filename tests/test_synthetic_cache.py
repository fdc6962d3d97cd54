"""The render cache: one render per preset and seed, no half-written cache, and where it lives."""

import json
import threading
import time
from pathlib import Path

import pytest

import c2f
from c2f.data.labels import read_labels
from c2f.data.synthetic import SYNTH_PRESETS, cache, default_cache_root, ensure_rendered, writer

LOCKS = [".synthetic-unit-seed0.lock", ".synthetic-unit-seed1.lock"]  # they stay, as the trained-run cache's do


@pytest.fixture
def unit_preset(monkeypatch):
    monkeypatch.setitem(
        SYNTH_PRESETS,
        "unit",
        {
            "scenes": ["office"],
            "sequences": 2,
            "test_sequences": 1,
            "frames": 2,
            "width": 32,
            "height": 24,
            "photometric": False,
        },
    )
    calls = []
    real = cache.render_dataset

    def counting(*args, **kwargs):
        calls.append(kwargs.get("seed"))
        return real(*args, **kwargs)

    monkeypatch.setattr(cache, "render_dataset", counting)
    return calls


def test_ensure_rendered_renders_once_per_preset_and_seed(tmp_path, unit_preset):
    calls = unit_preset
    first = ensure_rendered("unit", seed=0, cache_root=tmp_path)
    marker = first / "synthetic.json"
    stamp = marker.stat().st_mtime_ns
    assert ensure_rendered("unit", seed=0, cache_root=tmp_path) == first
    assert calls == [0] and marker.stat().st_mtime_ns == stamp
    other = ensure_rendered("unit", seed=1, cache_root=tmp_path)
    assert other != first and calls == [0, 1]
    assert len(read_labels(first / "train.csv")) == 2 and len(read_labels(first / "test.csv")) == 2
    # no temporary leftovers: the two renders and their lock files
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.name, other.name, *LOCKS])
    # a cache from other settings (here: another renderer version) is rendered again
    manifest = json.loads(marker.read_text())
    manifest["renderer_version"] = -1
    marker.write_text(json.dumps(manifest))
    assert ensure_rendered("unit", seed=0, cache_root=tmp_path) == first and calls == [0, 1, 0]
    # and so is a damaged one
    marker.write_text("{not json")
    assert ensure_rendered("unit", seed=0, cache_root=tmp_path) == first and calls == [0, 1, 0, 0]
    assert json.loads(marker.read_text())["seed"] == 0


def test_an_interrupted_render_leaves_no_cache(tmp_path, unit_preset, monkeypatch):
    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(writer, "write_frame", lambda *a, **k: crash())
    with pytest.raises(KeyboardInterrupt):
        ensure_rendered("unit", seed=0, cache_root=tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == [LOCKS[0]]


def test_processes_that_ask_for_one_render_at_once_render_it_once(tmp_path, unit_preset, monkeypatch):
    calls, real, started = unit_preset, cache.render_dataset, threading.Event()

    def slow(*args, **kwargs):
        started.set()
        time.sleep(0.5)  # the other caller arrives while this one renders
        return real(*args, **kwargs)

    monkeypatch.setattr(cache, "render_dataset", slow)
    results = []
    first = threading.Thread(target=lambda: results.append(ensure_rendered("unit", seed=0, cache_root=tmp_path)))
    first.start()
    started.wait(timeout=30)
    second = ensure_rendered("unit", seed=0, cache_root=tmp_path)
    first.join()
    assert results == [second] and (second / "synthetic.json").is_file()
    assert calls == [0]


def test_default_cache_root_honours_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("C2F_DATA_CACHE", str(tmp_path / "cache"))
    assert default_cache_root() == tmp_path / "cache"
    monkeypatch.delenv("C2F_DATA_CACHE")
    assert default_cache_root() == Path(c2f.__file__).resolve().parents[1] / "data" / "cache"
