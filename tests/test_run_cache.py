"""The cache of trained runs: keyed by the code that trains, and trained once however many
processes ask for it at the same time."""

import subprocess
import sys
import textwrap
import time

import pytest
from conftest import REPO_ROOT
from filelock import FileLock

import c2f.study.cache as run_cache
from c2f.checkpoint import read_checkpoint
from c2f.data.synthetic import ensure_rendered
from c2f.study.code_version import imported_closure, source_fingerprint

CODE = textwrap.dedent('''
    """A docstring."""
    def step(x):
        """What it does."""
        return x + 1  # a comment
''')


def test_the_code_fingerprint_ignores_comments_docstrings_and_layout_but_not_code():
    key = source_fingerprint(CODE)
    same = CODE.replace("# a comment", "# reworded").replace("What it does.", "Adds one.").replace("x + 1", "x+1")
    assert source_fingerprint(same + "\n\n") == key
    assert source_fingerprint(CODE.replace("x + 1", "x + 2")) != key
    assert source_fingerprint(CODE.replace('"""What it does."""', "x = x")) != key


def test_the_training_code_covers_every_module_that_computes_a_run():
    modules = set(imported_closure("c2f.train"))
    for needed in (
        "c2f.engine.run",
        "c2f.engine.initialise",
        "c2f.model",
        "c2f.transformer",
        "c2f.backbone",
        "c2f.loss",
        "c2f.engine.optim",
        "c2f.clustering",
        "c2f.data.dataset",
        "c2f.data.sampling",
        "c2f.data.labels",
        "c2f.engine.processes",
        "c2f.geometry",
    ):
        assert needed in modules, needed
    # nothing that trains imports the wings, the figures or the cache itself: editing them retrains nothing
    assert not {m for m in modules if m.startswith(("c2f.cli", "c2f.deploy", "c2f.study"))}
    assert "c2f.viz" not in modules and "c2f.data.synthetic" not in modules


def test_a_change_to_the_training_code_moves_the_cached_run(monkeypatch):
    overrides = ["max_steps=1"]
    _, _, run, _ = run_cache.cached_run("tiny", 0, overrides)
    monkeypatch.setattr(run_cache, "code_key", lambda name: "another version of the code")
    _, _, moved, _ = run_cache.cached_run("tiny", 0, overrides)
    assert moved.parent == run.parent and moved != run


ENSURE = textwrap.dedent("""
    import sys
    from c2f.study.cache import ensure_trained
    print("returned", ensure_trained("tiny", overrides=sys.argv[2:], cache_root=sys.argv[1], log=print))
""")


@pytest.mark.slow
def test_processes_asking_for_one_run_at_once_train_it_once(tmp_path):
    rendered = ensure_rendered("tiny")  # the shared cache's data, linked into a cache of our own
    (tmp_path / rendered.name).symlink_to(rendered, target_is_directory=True)
    overrides = ["max_steps=2", "resize=48", "crop=48", "model.d_model=32", "model.feedforward=32", "progress=false"]
    overrides += ["model.head_hidden=32", "model.pretrained_backbone=false"]
    _, _, run, _ = run_cache.cached_run("tiny", 0, overrides, cache_root=tmp_path)
    run.parent.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-c", ENSURE, str(tmp_path), *overrides]
    with FileLock(str(run) + ".lock"):  # both processes reach the lock before either may train
        processes = [
            subprocess.Popen(command, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)
        ]
        time.sleep(8)
        assert all(process.poll() is None for process in processes)  # waiting, not finished
    outputs = [process.communicate(timeout=300) for process in processes]
    assert all(process.returncode == 0 for process in processes), [err[-2000:] for _, err in outputs]
    trained = [out for out, _ in outputs if "into the cache" in out]
    assert len(trained) == 1, [out for out, _ in outputs]
    assert all(f"returned {run / 'last.pt'}" in out for out, _ in outputs)
    assert read_checkpoint(run / "last.pt")["resume"]["step"] == 2
