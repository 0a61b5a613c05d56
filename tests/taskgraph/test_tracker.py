"""The online progress tracker and the masking of intention distributions."""

from __future__ import annotations

import numpy as np
import pytest

import taskgraph as tg


def test_strict_tracker_follows_an_execution(small_graph):
    t = tg.ProgressTracker(small_graph)
    assert t.allowed_next() == ["a", "b"] and t.progress == 0.0
    t.observe("a")
    assert t.pending_recurring == "back" and t.allowed_next() == ["back"]
    t.observe(3)  # by label: 'back'
    assert t.allowed_next() == ["b"] and t.progress == pytest.approx(1 / 3)
    t.observe("b")
    assert t.subtasks_satisfied() == ["ab"] and t.allowed_next() == ["c"]
    t.observe("c")
    assert t.complete and t.progress == 1.0 and t.allowed_next() == []
    assert t.history == ["a", "back", "b", "c"]


def test_strict_tracker_refuses_with_the_reason(small_graph):
    t = tg.ProgressTracker(small_graph)
    t.observe("a")
    with pytest.raises(tg.ActionNotAllowedError, match=r"action 'b' is not allowed after \['a'\]: "
                       r"'back' must come right after 'a'; allowed next: back"):
        t.observe("b")
    t.observe("back")
    with pytest.raises(tg.ActionNotAllowedError, match=r"precondition of 'c' is not satisfied: missing b"):
        t.observe("c")
    with pytest.raises(tg.ActionNotAllowedError, match=r"'a' was already done"):
        t.observe("a")
    with pytest.raises(tg.UnknownActionError, match=r"'zz' is not an action of task 'small'"):
        t.observe("zz")


def test_streaming_tracker_records_violations_and_carries_on(small_graph):
    t = tg.ProgressTracker(small_graph, strict=False)
    assert t.observe("a") is None
    v = t.observe("a")  # a repeat while 'back' is owed: recorded, nothing changes
    assert (v.index, v.action, v.reason) == (1, "a", "'back' must come right after 'a'")
    assert t.pending_recurring == "back"
    assert t.observe("back") is None
    v = t.observe("c")  # precondition missing: recorded, but the person did it
    assert "missing b" in v.reason and "c" in t.done
    assert t.progress == pytest.approx(2 / 3)  # the one plan is {a, b, c}
    t.observe("back")  # a recurring action with no trigger before it: ignored
    assert [x.action for x in t.violations] == ["a", "c", "back"]
    assert t.state()["violations"][2] == {"index": 4, "action": "back",
                                          "reason": "recurring action 'back' may only follow one of its triggers (a)"}
    assert t.history == ["a", "a", "back", "c", "back"]
    t.reset()
    assert t.history == [] and t.violations == [] and t.done == set()


def test_restrict_distribution_hard_and_soft(small_graph):
    t = tg.ProgressTracker(small_graph)
    p = np.array([0.1, 0.2, 0.3, 0.4])  # a, b, c, back
    hard = tg.restrict_distribution(p, t)
    np.testing.assert_allclose(hard, [1 / 3, 2 / 3, 0, 0])
    soft = tg.restrict_distribution(p, t, soft=0.1)
    np.testing.assert_allclose(soft, [0.9 / 3, 1.8 / 3, 0.1 * 3 / 7, 0.1 * 4 / 7])
    assert soft.sum() == pytest.approx(1.0)
    kept = tg.restrict_distribution(p, t, keep=("c",))
    np.testing.assert_allclose(kept, [1 / 6, 2 / 6, 3 / 6, 0])
    # No mass on any allowed action: they share it uniformly.
    np.testing.assert_allclose(tg.restrict_distribution([0, 0, 0.5, 0.5], t), [0.5, 0.5, 0, 0])


@pytest.mark.parametrize("probs,soft,match", [
    ([0.5, 0.5], 0.0, r"shape \(4,\) for task 'small'; got \(2,\)"),
    ([np.nan, 0, 0, 1], 0.0, "finite and non-negative"),
    ([-0.1, 0, 0, 1.1], 0.0, "finite and non-negative"),
    ([0.25] * 4, 1.0, r"soft must be a number in \[0, 1\)"),
    ([0.25] * 4, "a", r"soft must be a number in \[0, 1\); got 'a'"),
    (["x", 0, 0, 1], 0.0, "probabilities must be numbers"),
    ([1j, 0, 0, 1], 0.0, "probabilities must be numbers"),
])
def test_restrict_distribution_refuses_bad_input(small_graph, probs, soft, match):
    with pytest.raises(tg.TaskGraphError, match=match):
        tg.restrict_distribution(probs, tg.ProgressTracker(small_graph), soft=soft)


def test_restrict_distribution_of_huge_values_is_still_a_distribution(small_graph):
    t = tg.ProgressTracker(small_graph)
    allowed = t.allowed_mask()
    out = tg.restrict_distribution([1e308] * 4, t)  # their sum overflows
    np.testing.assert_allclose(out, allowed / allowed.sum())
    np.testing.assert_allclose(tg.restrict_distribution([1e308, 3e307, 1e308, 0], t, soft=0.1),
                               tg.restrict_distribution([1.0, 0.3, 1.0, 0], t, soft=0.1))
    with pytest.raises(tg.TaskGraphError, match="keep must be a collection of actions"):
        tg.restrict_distribution([0.25] * 4, t, keep=3)
    last = small_graph.actions[-1]
    expected = tg.restrict_distribution([0.25] * 4, t, keep=[last])
    for keep in (np.array([last]), {last: 1}.keys(), (a for a in [last])):  # any collection of names
        np.testing.assert_array_equal(tg.restrict_distribution([0.25] * 4, t, keep=keep), expected)


def test_public_functions_refuse_what_is_not_theirs_by_name(small_graph):
    with pytest.raises(tg.TaskGraphError, match="ProgressTracker needs a task graph"):
        tg.ProgressTracker("small.aog")
    with pytest.raises(tg.TaskGraphError, match="needs a ProgressTracker"):
        tg.restrict_distribution([0.25] * 4, small_graph)
    with pytest.raises(tg.TaskGraphError, match="parse takes the text of a .aog file"):
        tg.parse(123)
    action = small_graph.actions[0]
    with pytest.raises(tg.TaskGraphError, match=f"done must be a collection of actions, not the string '{action}'"):
        tg.progress(small_graph, action)
    with pytest.raises(tg.UnknownActionError, match="'zzz' is not an action"):
        tg.is_satisfied(small_graph, "zzz", [])
    assert tg.is_satisfied(small_graph, small_graph.labels[action], [action])  # a label works as the name does
    kept = tg.restrict_distribution([0.25] * 4, tg.ProgressTracker(small_graph), keep=small_graph.actions[-1])
    assert kept[-1] > 0  # one name as keep is that name, not its letters


def test_is_satisfied_on_an_action_and_on_a_recurring_one(card_graph):
    assert not tg.is_satisfied(card_graph, "take_card", []) and tg.is_satisfied(card_graph, "take_card", ["take_card"])
    with pytest.raises(tg.TaskGraphError, match="'bring_back' is a recurring action: it is owed after each"):
        tg.is_satisfied(card_graph, "bring_back", [])  # it was True: its precondition, empty, held


def test_explain_not_allowed_reads_labels_as_names(card_graph):
    by_name = tg.explain_not_allowed(card_graph, "take_card", ["take_card"], last="take_card")
    assert by_name == tg.explain_not_allowed(card_graph, "take_card", [0], last=0)
    assert "must come right after" in by_name


def test_sample_execution_takes_a_numpy_generator_and_refuses_junk(card_graph):
    import random

    a = tg.sample_execution(card_graph, np.random.default_rng(5))
    assert a == tg.sample_execution(card_graph, np.random.default_rng(5))
    assert tg.sample_execution(card_graph, 7) == tg.sample_execution(card_graph, random.Random(7))
    assert tg.sample_execution(card_graph, 0) == tg.sample_execution(card_graph, random.Random(0))  # 0 is a seed
    with pytest.raises(tg.TaskGraphError, match="rng must be"):
        tg.sample_execution(card_graph, "a")


def test_a_repeated_trigger_does_not_owe_its_recurring_action_again(small_graph):
    t = tg.ProgressTracker(small_graph, strict=False)
    t.observe("a")
    t.observe("back")
    violation = t.observe("a")
    assert violation is not None and "already done" in violation.reason
    assert t.pending_recurring is None and t.allowed_next() == ["b"]


def test_a_misplaced_recurring_action_leaves_the_owed_one_owed():
    g = tg.parse("task t\naction a\naction b\naction ra\naction rb\ngoal <- a & b\n"
                 "recur ra after a\nrecur rb after b\n")
    t = tg.ProgressTracker(g, strict=False)
    t.observe("a")
    assert t.observe("rb") is not None  # the wrong recurring action: a violation, and ra is still owed
    assert t.pending_recurring == "ra" and t.allowed_next() == ["ra"]
    assert t.observe("ra") is None and t.pending_recurring is None
