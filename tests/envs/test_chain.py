"""Whole-task episodes chained from single-action clips."""

from __future__ import annotations

import numpy as np
import pytest

import taskgraph as tg
from envs.chain import ClipLibrary, _insert_off_graph, chain_episodes, task_episodes, with_clips_chained
from envs.episode import Episode
from envs.errors import StreamError


def clips(graph, per_action=3, seed=0):
    """Straight-line clips of every action, each recorded somewhere else in the room."""
    rng = np.random.default_rng(seed)
    out = []
    for name in graph.actions:
        for _ in range(per_action):
            frames = int(rng.integers(5, 12))
            start, step = rng.normal(size=3), rng.normal(scale=0.01, size=3)
            pos = start + np.arange(frames)[:, None] * step
            out.append(Episode(pos, np.full(frames, graph.labels[name]), np.ones(frames, bool),
                               np.arange(frames) / 20, kind="action", subject="actorA"))
    return out


def test_chained_episodes_are_continuous_valid_executions(card_graph):
    episodes = chain_episodes(clips(card_graph), card_graph, count=4, seed=1)
    assert len(episodes) == 4
    for ep in episodes:
        steps = np.linalg.norm(np.diff(ep.positions[:, 0], axis=0), axis=1)
        # Within a clip a step is ~0.017 m; a jump between clips would be ~1 m.
        assert steps.max() < 0.05
        tracker = tg.ProgressTracker(card_graph, strict=True)
        tracker.observe_all(label for label, _, _ in ep.segments())
        assert tracker.complete and ep.kind == "task" and ep.subject == "actorA"
        assert np.all(np.diff(ep.timestamps) > 0)
    again = chain_episodes(clips(card_graph), card_graph, count=4, seed=1)
    assert all(np.array_equal(a.positions, b.positions) for a, b in zip(episodes, again))


def test_off_graph_insertion_breaks_the_execution_where_it_says(card_graph):
    (ep,) = chain_episodes(clips(card_graph), card_graph, count=1, seed=3, off_graph=True)
    action, frame = ep.meta["off_graph"]
    labels = ep.labels
    assert card_graph.resolve(int(labels[frame])) == action
    tracker = tg.ProgressTracker(card_graph, strict=False)
    tracker.observe_all(label for label, _, _ in ep.segments())
    assert [v.action for v in tracker.violations][:1] == [action]


def test_an_execution_of_one_action_has_no_place_for_an_off_graph_action():
    # it raised numpy's "low >= high" (aog progress --off-graph: an internal error, exit 1)
    graph = tg.parse('task pick_one\naction left\naction right\ngoal <- left | right\n', "or2.aog")
    with pytest.raises(StreamError, match=r"task 'pick_one': an execution of one action \((left|right)\) has no place"):
        chain_episodes(clips(graph), graph, count=1, seed=0, off_graph=True)


def test_missing_action_clips_are_refused(card_graph):
    few = [c for c in clips(card_graph) if c.labels[0] != card_graph.labels["glue_baymax"]]
    with pytest.raises(StreamError, match="no usable clip .* of action\\(s\\) glue_baymax"):
        chain_episodes(few, card_graph, count=1, seed=0)


def test_an_alternative_without_clips_is_left_out_of_the_chained_executions():
    graph = tg.parse("task t\naction a\naction b\naction c\naction d\nb <- a\nc <- a\nd <- b | c\ngoal <- d\n",
                     "alt.aog")
    few = [c for c in clips(graph) if c.labels[0] != graph.labels["c"]]
    episodes = chain_episodes(few, graph, count=6, seed=0, off_graph=True)
    names = {label: name for name, label in graph.labels.items()}
    used = {names[int(label)] for ep in episodes for label in np.unique(ep.labels)}
    assert used == {"a", "b", "d"}  # 'c', never recorded, is neither chained nor inserted off the graph
    with pytest.raises(StreamError, match="no clip of action\\(s\\) c to chain"):
        ClipLibrary(few, graph).episode(graph, np.random.default_rng(0), ["a", "c", "d"])


def test_episode_clips_cut_one_clip_per_run_of_labels():
    labels = np.array([3, 3, 3, 5, 5, 3, 3, 3, 3])
    pos = np.arange(27, dtype=np.float32).reshape(9, 3)
    valid = np.array([True] * 8 + [False])
    ep = Episode(pos, labels, valid, np.arange(9) / 20.0, subject="s1", source="x")
    clips = ep.clips()
    assert [(c.labels.tolist(), c.meta["start"]) for c in clips] == [([3, 3, 3], 0), ([5, 5], 3), ([3, 3, 3, 3], 5)]
    assert all(c.kind == "action" and c.subject == "s1" for c in clips)
    np.testing.assert_array_equal(np.concatenate([c.positions for c in clips]), ep.positions)
    np.testing.assert_array_equal(np.concatenate([c.valid for c in clips]), valid)
    assert clips[2].source == "x#5:9"


def test_a_clip_of_a_label_the_task_lacks_is_refused_not_left_out(card_graph):
    stray = clips(card_graph)
    stray[0].labels[:] = 99
    with pytest.raises(StreamError, match=r"^kinect.pkl \(split 'train'\): error: episode .*: label\(s\) \[99\] are "
                                          r"not actions of task 'card_making'"):
        chain_episodes(stray, card_graph, count=1, seed=0, where="kinect.pkl (split 'train')")


def test_only_clips_of_two_or_more_valid_frames_are_chained():
    graph = tg.parse("task t\naction a\naction b\naction c\nb <- a\nc <- b\ngoal <- c\n", "abc.aog")
    base = clips(graph)
    b = graph.labels["b"]
    one_frame = [c for c in base if c.labels[0] != b] + [Episode(np.ones((1, 3)), [b], [True], [0.0], kind="action")]
    with pytest.raises(StreamError, match=r"no usable clip \(>= 2 frames, all valid\) of action\(s\) b"):
        chain_episodes(one_frame, graph, count=1, seed=0)
    holey = [c for c in base if c.labels[0] != b]
    pos = np.ones((4, 3))
    pos[2] = np.nan
    holey.append(Episode(pos, [b] * 4, [True, True, False, True], np.arange(4) / 20, kind="action"))
    with pytest.raises(StreamError, match=r"of action\(s\) b"):
        chain_episodes(holey, graph, count=1, seed=0)


def test_chained_clips_join_without_a_repeated_frame_and_name_every_subject(card_graph):
    mixed = clips(card_graph)
    for clip in mixed[::2]:
        clip.subject = "actorB"
    (ep,) = chain_episodes(mixed, card_graph, count=1, seed=2)
    steps = np.linalg.norm(np.diff(ep.positions[:, 0], axis=0), axis=1)
    assert steps.min() > 0  # each later clip drops its first frame: the hand's position is not repeated
    assert ep.subject == "actorA+actorB" and ep.meta == {}  # nothing left out: no 'left_out' key
    from envs.chain import left_out_note

    assert left_out_note([ep], "clips") is None


def test_an_off_graph_action_goes_between_two_actions_and_never_between_a_trigger_and_its_recurring(card_graph):
    from envs.chain import _insert_off_graph

    rng = np.random.default_rng(0)
    for seed in range(200):
        execution = tg.sample_execution(card_graph, seed)
        out, at = _insert_off_graph(card_graph, execution, rng)
        assert 1 <= at < len(execution) and out[:at] + out[at + 1:] == execution
        assert execution[at - 1] not in card_graph.recur_after


def test_an_inserted_action_is_never_allowed_where_it_goes(card_graph):
    rng = np.random.default_rng(0)
    for seed in range(200):
        execution = tg.sample_execution(card_graph, seed)
        out, at = _insert_off_graph(card_graph, execution, rng)
        done = {a for a in execution[:at] if a not in card_graph.recurring}
        assert out[at] not in tg.allowed_next(card_graph, done)


def test_an_off_graph_action_can_go_before_the_last_action():
    # executions are [a, b]: the only place is before b, where c (after b) is not allowed
    graph = tg.parse("task t\naction a\naction b\naction c\nb <- a\nc <- b\ngoal <- b | c\n", "abc.aog")
    (ep,) = chain_episodes(clips(graph), graph, count=1, seed=0, off_graph=True)
    assert ep.meta["off_graph"][0] == "c" and [graph.resolve(s[0]) for s in ep.segments()] == ["a", "c", "b"]


def test_a_count_below_one_is_refused(card_graph):
    with pytest.raises(StreamError, match="count must be >= 1; got 0"):
        chain_episodes(clips(card_graph), card_graph, count=0, seed=0)


def test_a_synthetic_off_graph_action_starts_where_the_meta_says(card_graph):
    for ep in task_episodes(card_graph, "lefty", count=3, seed=0, off_graph=True):
        action, frame = ep.meta["off_graph"]
        assert card_graph.resolve(int(ep.labels[frame])) == action and ep.labels[frame - 1] != ep.labels[frame]


def test_the_task_episodes_come_first_then_the_chained_ones(card_graph):
    (task,) = chain_episodes(clips(card_graph), card_graph, count=1, seed=5)
    out = with_clips_chained([task] + clips(card_graph), card_graph, count=2, seed=0)
    assert len(out) == 3 and out[0] is task and all(e.source.startswith("chained:0/") for e in out[1:])


def test_each_action_draws_among_all_its_clips(card_graph):
    episodes = chain_episodes(clips(card_graph), card_graph, count=12, seed=0)
    starts = {}  # the first clip stays where it was recorded: its first position names the clip
    for ep in episodes:
        starts.setdefault(int(ep.labels[0]), set()).add(tuple(ep.positions[0, 0]))
    assert max(len(s) for s in starts.values()) > 1


def test_chained_frames_are_stamped_at_the_frame_rate(card_graph):
    (ep,) = chain_episodes(clips(card_graph), card_graph, count=1, seed=0, fps=20.0)
    assert ep.timestamps[0] == 0.0 and np.allclose(np.diff(ep.timestamps), 1 / 20)
