"""Plans, progress, allowed next actions, completion and executions on hand-checked graphs."""

from __future__ import annotations

import copy
import itertools
import random
from collections import Counter

import pytest

import taskgraph as tg

TEA = """
task make_tea
action take_cup action take_teabag action pour_water action add_milk action add_lemon action stir action take_back
pour_water <- take_cup & take_teabag
stir <- pour_water & (add_milk | add_lemon)
add_milk <- pour_water
add_lemon <- pour_water
subtask prepare <- take_cup & take_teabag
goal <- stir
recur take_back after take_cup, take_teabag
"""


@pytest.fixture
def tea():
    return tg.parse(TEA, "tea.aog")


def test_tea_plans_take_one_branch_of_the_or(tea):
    base = {"take_cup", "take_teabag", "pour_water", "stir"}
    assert sorted(map(sorted, tg.plans(tea))) == sorted([sorted(base | {"add_milk"}), sorted(base | {"add_lemon"})])


def test_progress_is_the_best_plan_fraction(tea):
    assert tg.progress(tea, []) == 0.0
    assert tg.progress(tea, ["take_cup"]) == pytest.approx(1 / 5)
    assert tg.progress(tea, ["take_cup", "take_teabag", "pour_water", "add_milk"]) == pytest.approx(4 / 5)
    assert tg.progress(tea, ["take_cup", "take_teabag", "pour_water", "add_milk", "stir"]) == 1.0


def test_allowed_next_follows_preconditions_plans_and_recurring(tea):
    assert tg.allowed_next(tea, []) == ["take_cup", "take_teabag"]
    assert tg.allowed_next(tea, ["take_cup"], last="take_cup") == ["take_back"]
    assert tg.allowed_next(tea, ["take_cup"]) == ["take_teabag"]
    after_pour = ["take_cup", "take_teabag", "pour_water"]
    assert tg.allowed_next(tea, after_pour) == ["add_milk", "add_lemon"]
    # Once milk is in, no plan holds both milk and lemon: lemon is no longer offered.
    assert tg.allowed_next(tea, after_pour + ["add_milk"]) == ["stir"]
    assert tg.allowed_next(tea, after_pour + ["add_milk", "stir"]) == []
    assert tg.is_complete(tea, after_pour + ["add_milk", "stir"])
    assert tg.satisfied_subtasks(tea, ["take_cup", "take_teabag"]) == ["prepare"]


def test_allowed_next_with_no_fitting_plan_falls_back_to_any_plan(tea):
    # milk and lemon both done (a deviation): no plan contains both, so any plan's actions qualify.
    done = ["take_cup", "take_teabag", "pour_water", "add_milk", "add_lemon"]
    assert tg.allowed_next(tea, done) == ["stir"]


def test_tea_execution_count_by_hand(tea):
    # cup/teabag in 2 orders, pour, then one of milk|lemon, then stir: 2 * 2 = 4.
    assert tg.count_executions(tea) == 4
    runs = list(tg.iter_executions(tea, recurring=False))
    assert len(runs) == 4 and len({tuple(r) for r in runs}) == 4
    assert list(tg.iter_executions(tea))[0] == [
        "take_cup", "take_back", "take_teabag", "take_back", "pour_water", "add_milk", "stir"]


def test_card_task_has_one_plan_and_the_linear_extension_count(card_graph):
    assert len(tg.plans(card_graph)) == 1
    assert tg.plans(card_graph)[0] == frozenset(card_graph.steps)
    # Brute force: permutations of the 11 steps respecting the precedence pairs (direct, not via the graph).
    before = {
        "draw_lines": {"take_card", "take_red_sharpie"},
        "cut_baymax": {"take_baymax", "take_scissors"},
        "glue_baymax": {"cut_baymax", "take_glue"},
        "stick_baymax": {"glue_baymax", "draw_lines"},
        "write_birthday": {"take_black_sharpie", "draw_lines"},
    }

    def count(done: frozenset) -> int:
        if len(done) == 11:
            return 1
        return sum(count(done | {a}) for a in card_graph.steps if a not in done and before.get(a, set()) <= done)

    assert tg.count_executions(card_graph) == count(frozenset()) == 25088


def test_card_task_labels_match_the_dataset(card_graph):
    expected = ["take_card", "take_red_sharpie", "draw_lines", "take_baymax", "take_scissors", "cut_baymax",
                "take_glue", "glue_baymax", "stick_baymax", "take_black_sharpie", "write_birthday", "bring_back"]
    assert list(card_graph.actions) == expected and [card_graph.labels[a] for a in expected] == list(range(12))
    assert card_graph.recurring == ("bring_back",)
    assert set(card_graph.node("bring_back").triggers) == {a for a in expected if a.startswith("take_")}
    assert [card_graph.node(s).description for s in card_graph.subtasks] == [
        "Form the base", "Stick Baymax on", "Write Happy Birthday!"]


def test_sampling_is_uniform_over_executions(tea):
    rng = random.Random(1)
    draws = Counter(tuple(tg.sample_execution(tea, rng, recurring=False)) for _ in range(4000))
    assert len(draws) == 4
    # Each of the 4 has probability 1/4: 1000 expected, sd ~27; 6 sd is a bound a correct sampler never hits.
    assert all(abs(n - 1000) < 165 for n in draws.values())


def test_sampling_weights_by_counts_not_by_branching():
    # After 'a', 'b' then 'c' (1 way); after 'c', 'a' then 'b' in 1 way, ... a sampler choosing
    # uniformly among allowed actions would not be uniform here.
    g = tg.parse("task t action a action b action c action d\nd <- a\ngoal <- a & b & c & d\n")
    total = tg.count_executions(g)
    assert total == len(list(tg.iter_executions(g)))
    rng = random.Random(3)
    draws = Counter(tuple(tg.sample_execution(g, rng)) for _ in range(200 * total))
    assert len(draws) == total
    assert max(draws.values()) / min(draws.values()) < 1.6


def test_sampling_avoiding_actions_is_uniform_over_the_executions_without_them(tea):
    every = [tuple(e) for e in tg.iter_executions(tea)]
    without = [e for e in every if "add_lemon" not in e]
    assert tg.count_executions(tea, avoid=["add_lemon"]) == len(without) == 2
    rng = random.Random(2)
    draws = Counter(tuple(tg.sample_execution(tea, rng, avoid=["add_lemon"])) for _ in range(2000))
    assert sorted(draws) == sorted(without)
    assert all(abs(n - 1000) < 135 for n in draws.values())  # sd ~22: 6 sd


def test_avoiding_a_recurring_action_avoids_its_triggers(tea):
    # Every execution takes the cup, which take_back must follow.
    assert tg.count_executions(tea, avoid=["take_back"]) == 0
    with pytest.raises(tg.TaskGraphError, match="'make_tea' has no complete execution without take_back"):
        tg.sample_execution(tea, 0, avoid=["take_back"])
    assert tg.count_executions(tea, avoid=["add_milk", "add_lemon"]) == 0
    assert tg.count_executions(tea) == 4  # the avoided counts are memoised apart


def test_sampling_with_avoid_never_walks_into_a_dead_end():
    # Avoiding a: b and c are still allowed, but lead nowhere; only d and e complete the task.
    g = tg.parse("task t\naction a\naction b\naction c\naction d\naction e\ngoal <- (a & b & c) | (d & e)\n")
    draws = Counter(tuple(tg.sample_execution(g, seed, avoid=["a"])) for seed in range(60))
    assert set(draws) == {("d", "e"), ("e", "d")}
    chain = tg.parse("task t\naction a\naction b\nb <- a\ngoal <- a & b\n")  # every execution needs b
    with pytest.raises(tg.TaskGraphError, match="has no complete execution without b"):
        tg.sample_execution(chain, 0, avoid=["b"])


def test_sample_inserts_recurring_after_each_trigger(card_graph):
    run = tg.sample_execution(card_graph, 5)
    for i, a in enumerate(run):
        if a.startswith("take_"):
            assert run[i + 1] == "bring_back"
    assert run.count("bring_back") == 6 and len(run) == 17


def test_explain_not_allowed_names_the_missing_precondition(card_graph):
    why = tg.explain_not_allowed(card_graph, "draw_lines", ["take_card"])
    assert why == "the precondition of 'draw_lines' is not satisfied: missing take_red_sharpie"
    assert tg.explain_not_allowed(card_graph, "take_card", ["take_card"]) == "'take_card' was already done"
    assert tg.explain_not_allowed(card_graph, "take_card", []) is None
    assert "may only follow one of its triggers" in tg.explain_not_allowed(card_graph, "bring_back", [])


def test_brute_force_progress_on_small_or_graph():
    g = tg.parse("task t action a action b action c\ngoal <- a & b | c\n")
    assert sorted(map(sorted, tg.plans(g))) == [["a", "b"], ["c"]]
    for done in itertools.chain.from_iterable(itertools.combinations("abc", k) for k in range(4)):
        expected = max(len({"a", "b"} & set(done)) / 2, len({"c"} & set(done)))
        assert tg.progress(g, done) == expected


def test_a_task_past_the_plan_limit_is_refused_quickly_naming_the_file(tmp_path, monkeypatch):
    import time

    from taskgraph import algorithms

    monkeypatch.setattr(algorithms, "MAX_PLANS", 64)
    pairs = 7  # 2^7 = 128 plans
    text = "task t\n" + "".join(f"action a{i}\naction b{i}\n" for i in range(pairs))
    text += "goal <- " + " & ".join(f"(a{i} | b{i})" for i in range(pairs)) + "\n"
    path = tmp_path / "choices.aog"
    path.write_text(text)
    start = time.perf_counter()
    with pytest.raises(tg.AogValidationError) as exc:
        tg.load(path)
    assert str(exc.value).startswith(f"{path}:{2 * pairs + 2}:1: error: the task has more than 64 plans (ways to "
                                     "choose among its '|' alternatives)\n")
    assert time.perf_counter() - start < 5.0
    path.write_text(text.replace(f" & (a{pairs - 1} | b{pairs - 1})", ""))  # 64 plans: at the limit, accepted
    assert len(tg.plans(tg.load(path))) == 64


def test_counting_past_the_done_set_limit_is_refused_naming_the_file(tmp_path, monkeypatch):
    from taskgraph import algorithms

    monkeypatch.setattr(algorithms, "MAX_DONE_SETS", 100)
    path = tmp_path / "wide.aog"
    path.write_text("task t\n" + "".join(f"action a{i}\n" for i in range(8)) + "goal <- "
                    + " & ".join(f"a{i}" for i in range(8)) + "\n")  # 2^8 = 256 done sets
    graph = tg.load(path)
    with pytest.raises(tg.TaskGraphError, match=rf"^{path}: error: task 't' reaches more than 100 sets of done"):
        tg.count_executions(graph)
    monkeypatch.setattr(algorithms, "MAX_DONE_SETS", 255)  # one short of the 256: refused
    with pytest.raises(tg.TaskGraphError, match="reaches more than 255 sets of done"):
        tg.count_executions(tg.load(path))
    monkeypatch.setattr(algorithms, "MAX_DONE_SETS", 256)
    graph = tg.load(path)
    assert tg.count_executions(graph) == 40320  # 8!


def test_a_wide_task_is_refused_before_its_done_sets_are_walked(monkeypatch):
    """The limit counts the done sets reached, not only those counted: 1000 actions in any order
    are refused after a few hundred allowed() calls (before, 200000 of them: 26 s)."""
    from taskgraph import algorithms

    graph = tg.parse("task t\n" + "".join(f"action a{i}\n" for i in range(1000))
                     + "goal <- " + " & ".join(f"a{i}" for i in range(1000)) + "\n")
    an = algorithms._analysis(graph)
    calls = []
    plain = an.allowed
    monkeypatch.setattr(an, "allowed", lambda done: calls.append(done) or plain(done))
    with pytest.raises(tg.TaskGraphError, match="reaches more than 200000 sets of done actions"):
        tg.count_executions(graph)
    assert len(calls) < 1000


def test_allowed_next_of_many_plans_equals_the_plain_loop():
    """With many plans allowed() filters them with numpy: it must give the plain loop's answer."""
    import random

    from taskgraph.algorithms import _analysis

    text = "task t\n" + "".join(f"action a{i}\naction b{i}\n" for i in range(6)) + "action c\nc <- a0 | b1\n"
    text += "goal <- " + " & ".join(f"(a{i} | b{i})" for i in range(6)) + " & c\n"  # c needs a0 or b1
    g = tg.parse(text)
    fast = _analysis(g)
    assert fast._plan_words is not None and len(fast.plans) == 48  # 64 choices, less those c makes not minimal
    slow = copy.copy(fast)
    slow._plan_words = None
    rng = random.Random(0)
    for _ in range(300):
        done = 0
        for a in rng.sample(fast.steps, rng.randint(0, len(fast.steps))):
            done |= fast.bit[a]
        assert fast.allowed(done) == slow.allowed(done)


def test_progress_of_many_done_sets_equals_progress_of_each(monkeypatch):
    """The numpy path (steps in 64 bits) and the plain one (more steps) against tg.progress."""
    import random

    from taskgraph.algorithms import progress_of

    choices = tg.parse("task t\n" + "".join(f"action a{i}\naction b{i}\n" for i in range(6)) + "action c\n"
                       "c <- a0 | b1\ngoal <- " + " & ".join(f"(a{i} | b{i})" for i in range(6)) + " & c\n")
    wide = tg.parse("task w\n" + "".join(f"action x{i}\n" for i in range(70)) + "goal <- (x0 & x1) | ("
                    + " & ".join(f"x{i}" for i in range(2, 70)) + ")\n")  # 70 steps: past 64 bits
    rng = random.Random(1)
    for graph in (choices, wide):
        actions = list(graph.actions)
        done_sets = [rng.sample(actions, rng.randint(0, len(actions))) for _ in range(200)] + [[]]
        assert progress_of(graph, done_sets).tolist() == [tg.progress(graph, d) for d in done_sets]
    import numpy as np

    monkeypatch.delattr(np, "bitwise_count")  # numpy < 2 has none: the plain loop
    done_sets = [["a0", "c"], ["b1"], []]
    assert progress_of(choices, done_sets).tolist() == [tg.progress(choices, d) for d in done_sets]
