"""Checks of one episode against a task graph, before anything is written."""

from __future__ import annotations

import numpy as np

from .episode import Episode
from .errors import EpisodeRejected

__all__ = ["MAX_POSITION_M", "MAX_SECONDS", "check_recording", "validate_episode"]

MAX_POSITION_M = 1e4  #: a valid position further than this from the origin (10 km) is garbage, not a wrist
MAX_SECONDS = 1e10  #: ~317 years: room for Unix times in seconds; a timestamp past it is not seconds


def validate_episode(graph, episode: Episode, *, allow_partial: bool = False) -> None:
    """Check one episode against a task graph; raise :class:`EpisodeRejected` if it breaks a rule.

    The rules, checked in this order:

    1. at least one frame;
    2. timestamps finite seconds (at most :data:`MAX_SECONDS` from 0) and strictly increasing;
    3. every label is an action of the task;
    4. positions finite in every frame where ``valid`` is true;
    5. an ``"action"`` episode holds one action (one label throughout);
    6. a ``"task"`` episode's sequence of label segments is an execution the graph allows
       (followed by a strict :class:`taskgraph.ProgressTracker`) and, unless ``allow_partial``,
       a complete one: the goal holds and no recurring action is still owed.

    The message is one line naming the frame, the label or action, and what was wrong (for
    rule 6, the missing precondition as :func:`taskgraph.explain_not_allowed` states it).
    """
    import taskgraph as tg

    frames = episode.frames
    if frames == 0:
        raise EpisodeRejected("the episode has no frames")
    _check_timestamps(episode)
    known = np.array(sorted(graph.labels.values()), dtype=np.int64)
    bad = np.flatnonzero(~np.isin(episode.labels, known))
    if bad.size:
        i = int(bad[0])
        label = int(episode.labels[i])
        raise EpisodeRejected(
            f"frame {i}: label {label} is not an action of task {graph.name!r} "
            f"(its labels are {', '.join(map(str, known))})",
            frame=i,
            label=label,
        )
    _check_positions(episode)
    segments = episode.segments()
    if episode.kind == "action":
        if len(segments) > 1:
            (first, _, _), (second, at, _) = segments[0], segments[1]
            raise EpisodeRejected(
                f"frame {at}: an 'action' episode holds one action, but the label changes from "
                f"{graph.resolve(first)!r} ({first}) to {graph.resolve(second)!r} ({second}); "
                "record it as kind 'task' or split it",
                frame=at,
                label=second,
            )
        return
    tracker = tg.ProgressTracker(graph, strict=True)
    for label, start, _stop in segments:
        name = graph.resolve(label)
        try:
            tracker.observe(name)
        except tg.ActionNotAllowedError as exc:
            raise EpisodeRejected(
                f"frame {start}: action {name!r} (label {label}) is not allowed here: {exc.reason}",
                frame=start,
                label=label,
            ) from None
    if allow_partial:
        return
    end = frames - 1
    if not tracker.complete:
        allowed = ", ".join(tracker.allowed_next())
        raise EpisodeRejected(
            f"frame {end}: the execution ends incomplete (progress {tracker.progress:.2f}) after "
            f"{tracker.history[-1]!r}; next allowed: {allowed} (record partial executions with --allow-partial)",
            frame=end,
            label=int(episode.labels[end]),
        )
    if tracker.pending_recurring:
        raise EpisodeRejected(
            f"frame {end}: the execution ends right after {tracker.history[-1]!r} but "
            f"{tracker.pending_recurring!r} must follow it",
            frame=end,
            label=int(episode.labels[end]),
        )


def check_recording(episode: Episode) -> None:
    """The rules that need no task graph (2 and 4 of :func:`validate_episode`); raise :class:`EpisodeRejected`."""
    _check_timestamps(episode)
    _check_positions(episode)


def _check_timestamps(episode: Episode) -> None:
    t = episode.timestamps
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        i = int(bad[0])
        raise EpisodeRejected(f"frame {i}: timestamp {t[i]} is not a finite number of seconds", frame=i)
    bad = np.flatnonzero(np.abs(t) > MAX_SECONDS)
    if bad.size:
        i = int(bad[0])
        raise EpisodeRejected(f"frame {i}: timestamp {t[i]:.6g} is not seconds: a timestamp is at most "
                              f"{MAX_SECONDS:g} (about 300 years)", frame=i)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise EpisodeRejected(
            f"frame {i}: timestamp {t[i]:.6g} s is not after frame {i - 1}'s {t[i - 1]:.6g} s; "
            "timestamps must strictly increase",
            frame=i,
        )


def _check_positions(episode: Episode) -> None:
    with np.errstate(invalid="ignore"):
        ok = np.abs(episode.positions) <= MAX_POSITION_M  # (T, J, 3); NaN compares False
    bad = np.flatnonzero(episode.valid & ~ok.all(axis=(1, 2)))
    if bad.size:
        i = int(bad[0])
        j = int(np.flatnonzero(~ok[i].all(axis=1))[0])
        xyz = ", ".join(f"{v:.4g}" for v in episode.positions[i, j].tolist())
        problem = ("is not finite" if not np.isfinite(episode.positions[i, j]).all()
                   else f"is more than {MAX_POSITION_M:g} m from the origin (positions are in metres)")
        raise EpisodeRejected(
            f"frame {i}: joint {j} position ({xyz}) {problem} although the frame is marked valid; "
            "mark the frame invalid or drop it",
            frame=i,
            label=int(episode.labels[i]),
        )
