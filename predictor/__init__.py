"""The multi-task intention and trajectory predictor, and its online adaptation.

Dimension letters, the same everywhere: B batch, T observed steps, H predicted horizon,
F features per step, D hidden size, K number of intentions.

Modules: ``config`` (PredictorConfig, TrainConfig, AugmentConfig), ``errors``, ``gru`` (a
torch.func-friendly GRU cell), ``attention``, ``model`` (MultiTaskPredictor, PredictorOutput),
``data`` (windows, splits, augmentation), ``train``, ``metrics``, ``io`` (model files),
``evaluate``, ``reproduce`` (the paper's Table 1) and ``adapt`` (online adaptation).

The names below are imported lazily, so ``import predictor`` does not import torch.
"""

from __future__ import annotations

import importlib

__all__ = [
    "AugmentConfig",
    "MultiTaskPredictor",
    "PredictorConfig",
    "PredictorError",
    "PredictorOutput",
    "ShapeError",
    "TrainConfig",
    "Windows",
    "evaluate_model",
    "load_adaptation",
    "load_model",
    "make_windows",
    "mse_cm2",
    "save_adaptation",
    "save_model",
    "train_model",
]

_WHERE = {
    "PredictorConfig": "config", "TrainConfig": "config", "AugmentConfig": "config",
    "PredictorError": "errors", "ShapeError": "errors",
    "MultiTaskPredictor": "model", "PredictorOutput": "model",
    "make_windows": "data", "Windows": "data",
    "train_model": "train", "evaluate_model": "evaluate",
    "save_model": "io", "load_model": "io", "mse_cm2": "metrics",
    "save_adaptation": "io", "load_adaptation": "io",
}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module 'predictor' has no attribute {name!r}")
