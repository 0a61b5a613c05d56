"""Fixtures of the predictor tests: tiny configs and models, hand-made episodes."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def tiny_config():
    from predictor.config import PredictorConfig

    return PredictorConfig(n_history=5, horizon=3, hidden=8, classifier_hidden=6, min_history=2)


@pytest.fixture
def tiny_model(tiny_config, seed):
    from predictor.model import MultiTaskPredictor

    return MultiTaskPredictor(tiny_config, 4)


def make_episode(labels, *, seed=0, valid=None, step=0.01):
    """An Episode of a random walk (metres) with the given per-frame labels."""
    from envs.episode import Episode

    labels = np.asarray(labels, dtype=np.int64)
    rng = np.random.default_rng(seed)
    positions = np.cumsum(rng.normal(0, step, size=(len(labels), 3)), axis=0) + np.array([0.0, 0.0, 0.8])
    valid = np.ones(len(labels), bool) if valid is None else np.asarray(valid, bool)
    return Episode(positions=positions.astype(np.float32), labels=labels, valid=valid,
                   timestamps=np.arange(len(labels)) / 20.0, subject="test", kind="task", source=f"test:{seed}")
