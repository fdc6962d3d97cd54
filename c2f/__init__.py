"""c2f: Coarse-to-Fine Multi-Scene Pose Regression with Transformers, for teaching and reproduction.

The package reads top-down: :mod:`c2f.geometry` (poses), :mod:`c2f.data` (labels, readers,
renderer, Dataset), :mod:`c2f.clustering` (per-scene centroids), :mod:`c2f.backbone`,
:mod:`c2f.transformer`, :mod:`c2f.model`, :mod:`c2f.loss`, :mod:`c2f.checkpoint`,
:mod:`c2f.train`, :mod:`c2f.deploy.inference` and :mod:`c2f.predictor` (running a trained model),
:mod:`c2f.evaluate`, :mod:`c2f.official` (the authors' checkpoints). The names below are
imported on first use, so that ``import c2f`` (and every ``import c2f.x``) stays light.
"""

import importlib

__version__ = "0.1.0"

_LAZY = {
    "load_official": "c2f.official",
    "C2FMSTransformer": "c2f.model",
    "ModelConfig": "c2f.config",
    "Predictor": "c2f.predictor",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'c2f' has no attribute '{name}'")
