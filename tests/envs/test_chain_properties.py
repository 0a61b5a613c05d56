"""Property tests of envs.chain on random small task graphs and random clip libraries: every chained
episode is a valid execution of the graph, made of whole clips joined without a jump."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import taskgraph as tg
from envs.chain import ClipLibrary, chain_episodes
from envs.episode import Episode
from envs.errors import StreamError

from ..taskgraph.test_decoder_properties import _expr


@st.composite
def graphs(draw):
    k = draw(st.integers(2, 5))
    names = [f"a{i}" for i in range(k)]
    labels = draw(st.lists(st.integers(0, 50), min_size=k + 1, max_size=k + 1, unique=True))
    lines = ["task t"] + [f"action {a} = {labels[i]}" for i, a in enumerate(names)] + [f"action r = {labels[-1]}"]
    for i, a in enumerate(names):
        if i and draw(st.booleans()):
            lines.append(f"{a} <- {_expr(draw, names[:i], 1)}")
    lines.append(f"goal <- {_expr(draw, names, 2)}")
    triggers = draw(st.lists(st.sampled_from(names), unique=True, max_size=2))
    if triggers:
        lines.append(f"recur r after {', '.join(triggers)}")
    return tg.parse("\n".join(lines) + "\n", "rand.aog")


@st.composite
def libraries(draw, graph):
    """Recorded episodes of 1-3 segments each; some frames lost; some actions maybe never recorded."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    unrecorded = set(draw(st.lists(st.sampled_from(graph.actions), unique=True, max_size=1)))
    out = []
    for name in graph.actions:
        if name in unrecorded:
            continue
        for _ in range(draw(st.integers(1, 3))):
            parts = [name] + draw(st.lists(st.sampled_from([a for a in graph.actions if a not in unrecorded]),
                                           max_size=2))
            lengths = [draw(st.integers(1, 8)) for _ in parts]
            frames = sum(lengths)
            pos = rng.normal(size=3) + np.cumsum(rng.normal(scale=0.01, size=(frames, 3)), axis=0)
            labels = np.concatenate([np.full(n, graph.labels[a]) for a, n in zip(parts, lengths)])
            valid = rng.random(frames) > 0.1
            pos[~valid] = np.nan
            out.append(Episode(pos, labels, valid, np.arange(frames) / 20, kind="action", subject="s"))
    return out


def library_clips(episodes, graph):
    """Every usable clip, recomputed from the ClipLibrary docstring: a run of one label, all frames valid, >= 2."""
    names = {v: k for k, v in graph.labels.items()}
    clips = {a: [] for a in graph.actions}
    for ep in episodes:
        for label, a, b in ep.segments():
            if b - a >= 2 and ep.valid[a:b].all():
                clips[names[label]].append(ep.positions[a:b, 0].astype(np.float64))
    return clips


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), seed=st.integers(0, 10_000), off_graph=st.booleans())
def test_chained_episodes_are_valid_executions_of_whole_clips_joined_without_a_jump(data, seed, off_graph):
    graph = data.draw(graphs())
    episodes = data.draw(libraries(graph))
    clips = library_clips(episodes, graph)
    missing = [a for a, c in clips.items() if not c]
    possible = tg.count_executions(graph, avoid=missing) > 0
    try:
        chained = chain_episodes(episodes, graph, count=3, seed=seed, off_graph=off_graph)
    except StreamError as exc:
        if not possible:
            assert "no usable clip" in str(exc)
            return
        if off_graph and ("no place" in str(exc) or "found no place" in str(exc)):
            return  # an execution of one action, or none forbidden anywhere
        raise
    assert possible
    names = {v: k for k, v in graph.labels.items()}
    for ep in chained:
        assert np.isfinite(ep.positions).all() and ep.valid.all()
        segments = ep.segments()
        actions = [names[label] for label, _, _ in segments]
        assert not set(actions) & set(missing)
        if off_graph:
            extra, frame = ep.meta["off_graph"]
            at = [a for _, a, _ in segments].index(frame)
            assert actions[at] == extra
            tracker = tg.ProgressTracker(graph, strict=False)
            tracker.observe_all(actions)
            assert tracker.violations and tracker.violations[0].index == at
            actions = actions[:at] + actions[at + 1:]
        tracker = tg.ProgressTracker(graph, strict=True)
        tracker.observe_all(actions)  # raises at the first action the graph does not allow
        assert tracker.complete and tracker.pending_recurring is None
        wrist = ep.positions[:, 0].astype(np.float64)
        for k, (label, a, b) in enumerate(segments):
            name = names[label]
            if k == 0:  # the first clip stays where it was recorded
                assert any(len(c) == b - a and np.allclose(wrist[a:b], c, atol=1e-6) for c in clips[name])
            else:  # a later clip drops its first frame and continues from the hand: its own steps, no jump
                steps = np.diff(wrist[a - 1:b], axis=0)
                assert any(len(c) == b - a + 1 and np.allclose(steps, np.diff(c, axis=0), atol=1e-5)
                           for c in clips[name]), (name, k)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), seed=st.integers(0, 10_000))
def test_the_library_finds_the_clips_its_docstring_describes(data, seed):
    graph = data.draw(graphs())
    episodes = data.draw(libraries(graph))
    clips = library_clips(episodes, graph)
    missing = [a for a, c in clips.items() if not c]
    if tg.count_executions(graph, avoid=missing) == 0:
        with pytest.raises(StreamError):
            ClipLibrary(episodes, graph)
        return
    lib = ClipLibrary(episodes, graph)
    assert lib.missing == missing
    for a in graph.actions:
        assert len(lib.clips[a]) == len(clips[a])
        for mine, ref in zip(lib.clips[a], clips[a]):
            np.testing.assert_array_equal(mine, ref)
    rng = np.random.default_rng(seed)
    execution = lib.execution(graph, rng)
    assert not set(execution) & set(missing)
    positions, labels, same, lengths = lib.episode(graph, rng, execution)
    assert same == execution and sum(lengths) == len(positions) == len(labels)
