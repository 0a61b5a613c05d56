"""Errors of the demonstration datasets. Each carries ``exit_code = 2`` for the CLI."""

from __future__ import annotations

__all__ = ["DatasetError", "GraphMismatchError", "MissingSplitError", "EpisodeRejected", "StreamError"]


class DatasetError(Exception):
    """A dataset folder, manifest or episode file is unusable. The CLI maps it to exit 2."""

    exit_code = 2


class MissingSplitError(DatasetError):
    """The Kinect file has no split of that name (the shared actor A file has no ``test``); ``splits``
    are those it has."""

    def __init__(self, message: str, splits=()):
        super().__init__(message)
        self.splits = list(splits)


class GraphMismatchError(DatasetError):
    """The dataset was recorded for a task graph other than the one given."""


class EpisodeRejected(DatasetError):
    """An episode breaks a rule of the task graph or of the format.

    ``frame`` and ``label`` locate the problem where it has a place (else ``None``);
    ``reason`` is the one-line message without any episode prefix.
    """

    def __init__(self, reason: str, frame: int | None = None, label: int | None = None):
        super().__init__(reason)
        self.reason = reason
        self.frame = frame
        self.label = label


class StreamError(ValueError):
    """Bad arguments or actions for a task-stream environment, or clips that cannot be chained."""

    exit_code = 2
