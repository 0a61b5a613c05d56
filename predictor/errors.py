"""Errors of the predictor package. The CLI prints ``str(exc)`` and exits with ``exit_code``."""

from __future__ import annotations

__all__ = ["ConfigError", "DataError", "ModelFileError", "PredictorError", "ShapeError"]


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
