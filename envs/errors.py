"""Errors of the demonstration datasets. Each carries ``exit_code = 2`` for the CLI."""

from __future__ import annotations

__all__ = ["DatasetError", "GraphMismatchError", "EpisodeRejected"]


class DatasetError(Exception):
    """A dataset folder, manifest or episode file is unusable. The CLI maps it to exit 2."""

    exit_code = 2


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
