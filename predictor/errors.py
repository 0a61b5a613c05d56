"""Errors of the predictor package. The CLI prints ``str(exc)`` and exits with ``exit_code``."""

from __future__ import annotations

__all__ = ["ConfigError", "DataError", "ModelFileError", "PredictorError", "ShapeError", "check_predictor",
           "load_model_pair_hint"]


class PredictorError(Exception):
    """Root of the predictor's errors: invalid input, a bad model file or a bad config (exit 2)."""

    exit_code = 2


class ShapeError(PredictorError, ValueError):
    """A tensor handed to the predictor has the wrong shape; the message says what was expected."""


class ConfigError(PredictorError, ValueError):
    """A configuration value or file is invalid."""


class ModelFileError(PredictorError):
    """A model file is missing, truncated, corrupted, or belongs to another task graph."""


class DataError(PredictorError, ValueError):
    """Episodes cannot be turned into training windows (unknown label, too short, NaN...)."""


def load_model_pair_hint(model) -> str:
    """The usual slip behind a model that is not one: ``load_model`` returns a (model, header) pair."""
    if isinstance(model, tuple) and len(model) == 2 and isinstance(model[1], dict) and hasattr(model[0], "config"):
        return (": that is the (model, header) pair load_model returns; pass the model "
                "(model, header = load_model(path, graph))")
    return ""


def check_predictor(model, where: str, error: type[PredictorError] | None = None) -> None:
    """Raise ``error`` (default :class:`DataError`) unless ``model`` is a trained predictor."""
    cfg = getattr(model, "config", None)
    if hasattr(cfg, "n_history") and hasattr(model, "num_actions"):
        return
    raise (error or DataError)(f"{where}: model must be a trained predictor (predictor.io.load_model(path, "
                               f"graph)); got {type(model).__name__}{load_model_pair_hint(model)}")
