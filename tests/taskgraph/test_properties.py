"""Property tests over random task graphs, against a brute-force reading of the spec."""

from __future__ import annotations

import itertools
import random

from hypothesis import given, settings
from hypothesis import strategies as st

import taskgraph as tg
from taskgraph.model import GOAL


@st.composite
def task_specs(draw):
    """A random task: actions a0..a{n-1}, preconditions over earlier actions (so no cycle), an
    optional subtask, a goal, and an optional recurring action. Expressions are nested tuples."""
    n = draw(st.integers(2, 5))
    names = [f"a{i}" for i in range(n)]

    def expr(pool, depth):
        if depth == 0 or len(pool) == 1 or draw(st.booleans()):
            return ("act", draw(st.sampled_from(pool)))
        op = draw(st.sampled_from(["and", "or"]))
        return (op, [expr(pool, depth - 1) for _ in range(draw(st.integers(2, 3)))])

    pre = {a: expr(names[:i], 2) for i, a in enumerate(names) if i and draw(st.booleans())}
    sub = expr(names, 1) if draw(st.booleans()) else None
    goal = expr(names + (["s"] if sub else []), 2)
    triggers = draw(st.lists(st.sampled_from(names), unique=True, max_size=3))
    return {"names": names, "pre": pre, "sub": sub, "goal": goal, "triggers": triggers}


def text(expr):
    if expr[0] == "act":
        return expr[1]
    return "(" + (" & " if expr[0] == "and" else " | ").join(text(c) for c in expr[1]) + ")"


def source(spec, rng):
    stmts = [f"action {a}" for a in spec["names"]]
    stmts += [f"{a} <- {text(e)}" for a, e in spec["pre"].items()]
    if spec["sub"]:
        stmts.append(f"subtask s <- {text(spec['sub'])}")
    stmts.append(f"goal <- {text(spec['goal'])}")
    if spec["triggers"]:
        stmts.append("action r")
        stmts.append(f"recur r after {', '.join(spec['triggers'])}")
    actions = [s for s in stmts if s.startswith("action")]
    rest = [s for s in stmts if not s.startswith("action")]
    rng.shuffle(rest)  # statements may refer to names declared later
    return "task rand\n" + "\n".join(actions + rest) + "\n"


# --- the spec, read literally -------------------------------------------------------------------


def holds(spec, expr, done):
    op = expr[0]
    if op == "act":
        return holds(spec, spec["sub"], done) if expr[1] == "s" else expr[1] in done
    parts = [holds(spec, c, done) for c in expr[1]]
    return all(parts) if op == "and" else any(parts)


def pre_holds(spec, a, done):
    return a not in spec["pre"] or holds(spec, spec["pre"][a], done)


def brute_plans(spec):
    """Minimal sets of actions that satisfy the goal and contain every done action's precondition."""
    names = spec["names"]
    closed = [
        set(c)
        for k in range(len(names) + 1)
        for c in itertools.combinations(names, k)
        if holds(spec, spec["goal"], set(c)) and all(pre_holds(spec, a, set(c)) for a in c)
    ]
    return [p for p in closed if not any(q < p for q in closed)]


def brute_allowed(spec, plans, done):
    if holds(spec, spec["goal"], done):
        return []
    fitting = [p for p in plans if done <= p] or plans
    return [a for a in spec["names"] if a not in done and pre_holds(spec, a, done) and any(a in p for p in fitting)]


def brute_count(spec, plans, done=frozenset()):
    if holds(spec, spec["goal"], done):
        return 1
    return sum(brute_count(spec, plans, done | {a}) for a in brute_allowed(spec, plans, set(done)))


@settings(max_examples=150, deadline=None)
@given(spec=task_specs(), order_seed=st.integers(0, 1000))
def test_plans_and_counts_match_brute_force(spec, order_seed):
    g = tg.parse(source(spec, random.Random(order_seed)))
    plans = brute_plans(spec)
    assert sorted(map(sorted, tg.plans(g))) == sorted(map(sorted, plans))
    assert tg.count_executions(g) == brute_count(spec, plans)
    assert tg.count_executions(g) == sum(1 for _ in tg.iter_executions(g))


@settings(max_examples=150, deadline=None)
@given(spec=task_specs(), seed=st.integers(0, 10_000))
def test_sampled_executions_are_accepted_and_progress_is_monotone(spec, seed):
    g = tg.parse(source(spec, random.Random(seed)))
    run = tg.sample_execution(g, seed)
    tracker = tg.ProgressTracker(g, strict=True)
    previous = 0.0
    assert tracker.progress == 0.0
    for i, action in enumerate(run):
        assert action in tracker.allowed_next()
        tracker.observe(action)
        assert tracker.progress >= previous
        previous = tracker.progress
        last_step = all(a in g.recurring for a in run[i + 1:])
        assert (tracker.progress == 1.0) == last_step == tracker.complete
    assert tracker.allowed_next() == [] and tracker.violations == []
    for action in g.recurring:
        triggers = set(g.node(action).triggers)
        assert all(run[i - 1] in triggers for i, a in enumerate(run) if a == action)


@settings(max_examples=150, deadline=None)
@given(spec=task_specs(), seed=st.integers(0, 10_000), data=st.data())
def test_allowed_next_never_offers_a_done_action(spec, seed, data):
    g = tg.parse(source(spec, random.Random(seed)))
    plans = brute_plans(spec)
    tracker = tg.ProgressTracker(g, strict=False)
    for _ in range(len(g.actions) + 2):
        allowed = tracker.allowed_next()
        assert not set(allowed) & tracker.done
        if tracker.pending_recurring is None:
            assert allowed == brute_allowed(spec, plans, tracker.done)
        # Any action at all, allowed or not: a streaming tracker must carry on.
        tracker.observe(data.draw(st.sampled_from(g.actions)))


@settings(max_examples=100, deadline=None)
@given(spec=task_specs(), seed=st.integers(0, 1000))
def test_canonical_text_round_trips(spec, seed):
    g = tg.parse(source(spec, random.Random(seed)))
    again = tg.parse(tg.to_aog(g))
    assert tg.to_aog(again) == tg.to_aog(g)
    assert again.canonical_hash == g.canonical_hash
    for done in itertools.chain.from_iterable(itertools.combinations(g.steps, k) for k in range(len(g.steps) + 1)):
        assert tg.is_satisfied(again, GOAL, done) == tg.is_satisfied(g, GOAL, done)
