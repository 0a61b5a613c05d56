"""Whole-task episodes chained from single-action clips.

The public recordings are one action per clip. A whole-task episode is built by drawing an
execution uniformly from the task graph and, for each of its actions, a random clip of that
action, moved so that it starts where the hand is.
"""

from __future__ import annotations

import os
import random

import numpy as np

from .episode import Episode
from .errors import StreamError

__all__ = ["ClipLibrary", "chain_episodes", "left_out_note", "task_episodes", "with_clips_chained"]


class ClipLibrary:
    """Clips of every action of a task: every run of one label, all frames valid, >= 2 frames long.

    An action without a clip is listed in ``missing``, and the executions drawn avoid it (an
    ``a | b`` alternative recorded only one way). Raises :class:`StreamError` when every
    execution of the task needs an action that has no clip.
    """

    def __init__(self, episodes, graph, where: str = "clips"):
        import taskgraph as tg

        names = {v: k for k, v in graph.labels.items()}
        self.clips: dict[str, list[np.ndarray]] = {a: [] for a in graph.actions}
        for episode in episodes:
            unknown = sorted(set(np.unique(episode.labels).tolist()) - set(names))
            if unknown:
                raise StreamError(f"{where}: error: episode {episode.source or episode.session}: label(s) {unknown} "
                                  f"are not actions of task {graph.name!r}")
            wrist = episode.positions[:, 0, :].astype(np.float64)  # (T, 3)
            for label, a, b in episode.segments():
                if b - a >= 2 and episode.valid[a:b].all():
                    self.clips[names[label]].append(wrist[a:b])
        self.missing = [a for a, clips in self.clips.items() if not clips]
        if self.missing and tg.count_executions(graph, avoid=self.missing) == 0:
            from . import synthetic

            raise StreamError(
                f"{where}: error: the dataset has no usable clip (>= 2 frames, all valid) of action(s) "
                f"{', '.join(self.missing)}, and every execution of task {graph.name!r} needs one of them; "
                f"record some (aog record) or use a synthetic subject ({', '.join(synthetic.SUBJECTS)})"
            )
        self.where = where
        self.subjects = sorted({e.subject for e in episodes})

    def execution(self, graph, rng: np.random.Generator) -> list[str]:
        """An execution drawn uniformly among those whose actions all have clips."""
        import taskgraph as tg

        return tg.sample_execution(graph, random.Random(int(rng.integers(2**63))), avoid=self.missing)

    @classmethod
    def from_dataset(cls, path: str | os.PathLike, graph) -> ClipLibrary:
        """The clips of a dataset folder (refused if it was recorded for another graph)."""
        from .dataset import load_dataset

        return cls(load_dataset(path, graph).episodes, graph, where=str(path))

    def episode(self, graph, rng: np.random.Generator, execution=None):
        """An execution (drawn uniformly from ``graph`` unless given), one random clip per action,
        each moved so it starts where the hand is. Returns positions (T, 3), labels (T,), the
        execution and each action's frame count."""
        if execution is None:
            execution = self.execution(graph, rng)
        lacking = sorted({a for a in execution if not self.clips.get(a)})
        if lacking:
            raise StreamError(f"{self.where}: error: no clip of action(s) {', '.join(lacking)} to chain")
        chunks, labels, hand = [], [], None
        for name in execution:
            clip = self.clips[name][int(rng.integers(len(self.clips[name])))]
            # The first clip stays where it was recorded; a later one drops its first frame,
            # which would repeat the hand's position, and shifts so that it continues from there.
            moved = clip if hand is None else clip[1:] - clip[0] + hand  # (T_a, 3)
            chunks.append(moved)
            labels.append(np.full(len(moved), graph.labels[name], dtype=np.int64))
            hand = moved[-1]
        return np.concatenate(chunks), np.concatenate(labels), list(execution), [len(c) for c in chunks]


def chain_episodes(episodes, graph, count: int, seed: int, *, fps: float = 20.0, off_graph: bool = False,
                   where: str = "clips"):
    """``count`` whole-task episodes chained from the clips in ``episodes``.

    With ``off_graph=True`` each episode gets one extra action inserted at a random point where
    the graph does not allow it (a deviating person), recorded in ``meta["off_graph"]`` as
    ``(action, first frame)``; such an episode is not a valid execution. ``where`` names the
    clips' source in errors.
    """
    if count < 1:
        raise StreamError(f"count must be >= 1; got {count}")
    library = ClipLibrary(episodes, graph, where=where)
    rng = np.random.default_rng(seed)
    subject = "+".join(library.subjects) or "unknown"
    out = []
    for i in range(count):
        execution = library.execution(graph, rng)
        meta = {"left_out": list(library.missing)} if library.missing else {}
        if off_graph:
            execution, meta["off_graph_index"] = _insert_off_graph(graph, execution, rng, library.missing)
        positions, labels, execution, lengths = library.episode(graph, rng, execution)
        if off_graph:
            at = meta.pop("off_graph_index")
            meta["off_graph"] = (execution[at], int(sum(lengths[:at])))
        out.append(Episode(positions, labels, np.ones(len(labels), bool), np.arange(len(labels)) / fps,
                           subject=subject, session=str(i), kind="task", source=f"chained:{seed}/{i}", meta=meta))
    return out


def left_out_note(episodes, where) -> str | None:
    """A line saying which actions the chained ``episodes`` leave out for want of clips (None: none)."""
    left = sorted({a for ep in episodes for a in ep.meta.get("left_out", ())})
    if not left:
        return None
    return (f"note: {where} has no usable clip of action(s) {', '.join(left)}: the chained episodes follow only "
            "executions without them")


def _insert_off_graph(graph, execution, rng, missing=()):
    """Insert one non-recurring action somewhere it is not allowed (not right after a trigger),
    none of ``missing``."""
    import taskgraph as tg

    if len(execution) < 2:
        raise StreamError(f"task {graph.name!r}: an execution of one action ({execution[0] if execution else 'none'}) "
                          "has no place between two actions to insert an off-graph action")
    for _ in range(100):
        at = int(rng.integers(1, len(execution)))
        if execution[at - 1] in graph.recur_after:
            continue
        done = {a for a in execution[:at] if a not in graph.recurring}
        forbidden = [a for a in graph.steps
                     if a not in done and a not in missing and a not in tg.allowed_next(graph, done)]
        if forbidden:
            extra = forbidden[int(rng.integers(len(forbidden)))]
            return execution[:at] + [extra] + execution[at:], at
    raise StreamError(f"task {graph.name!r}: found no place to insert an off-graph action")


def with_clips_chained(episodes, graph, *, count: int, seed: int, off_graph: bool = False,
                       where: str = "clips") -> list[Episode]:
    """The ``task`` episodes as they are, then ``count`` whole-task episodes chained from the ``action`` clips
    (none when there are no clips)."""
    tasks = [ep for ep in episodes if ep.kind == "task"]
    clips = [ep for ep in episodes if ep.kind == "action"]
    return tasks + (chain_episodes(clips, graph, count, seed, off_graph=off_graph, where=where) if clips else [])


def task_episodes(graph, source: str, *, count: int, seed: int, off_graph: bool = False,
                  dataset: bool = False) -> list[Episode]:
    """Whole-task episodes to stream from ``source``: a synthetic subject's name, or with ``dataset=True``
    a dataset folder (its ``task`` episodes as they are, and ``count`` episodes chained from its ``action``
    clips). A folder named like a subject is never read as one, nor a subject's name as a folder.

    With ``off_graph=True`` one off-graph action is inserted into each synthesised or chained episode.
    Raises :class:`StreamError` for an unknown subject or a dataset without episodes (naming the
    folder); reading the dataset raises :class:`~envs.dataset.DatasetError` for a label ``graph`` lacks.
    """
    from . import synthetic

    if dataset:
        return _dataset_episodes(graph, source, count=count, seed=seed, off_graph=off_graph)
    if source not in synthetic.SUBJECTS:
        raise StreamError(f"unknown synthetic subject {source!r}; choose one of {', '.join(synthetic.SUBJECTS)}")
    if not off_graph:
        return synthetic.synthesize_episodes(graph, subject=source, episodes=count, seed=seed)
    import taskgraph as tg

    layout = synthetic.resolve_layout(None, graph)
    rng = np.random.default_rng([seed, 1])
    out = []
    for i in range(count):
        execution = tg.sample_execution(graph, random.Random(int(rng.integers(2**63))))
        execution, at = _insert_off_graph(graph, execution, rng)
        ep = synthetic.synthesize_episode(graph, layout, source, rng, execution=execution, session=str(i))
        ep.meta["off_graph"] = (execution[at], int(sum(ep.meta["action_frames"][:at])))
        out.append(ep)
    return out


def _dataset_episodes(graph, path, *, count: int, seed: int, off_graph: bool) -> list[Episode]:
    """The episodes to stream from the dataset folder ``path`` (see :func:`task_episodes`)."""
    from .dataset import load_dataset

    data = load_dataset(path, graph)
    if not data.episodes:
        raise StreamError(f"{path}: error: no episodes in the dataset (record some with 'aog record')")
    return with_clips_chained(data.episodes, graph, count=count, seed=seed, off_graph=off_graph, where=str(path))
