"""Property tests of GraphDecoder on random small graphs (2-4 actions) and random probability sequences:
the brute-force path enumeration of test_decoder.py on random inputs, and the escape=0 guarantees."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import taskgraph as tg
from taskgraph.decoder import GraphDecoder

from .test_decoder import _graph_valid, assert_steps_match, brute_force


def _expr(draw, pool, depth):
    if depth == 0 or len(pool) == 1 or draw(st.booleans()):
        return draw(st.sampled_from(pool))
    op = draw(st.sampled_from([" & ", " | "]))
    return "(" + op.join(_expr(draw, pool, depth - 1) for _ in range(draw(st.integers(2, 3)))) + ")"


@st.composite
def small_sources(draw, min_actions=2, max_actions=4):
    """2-4 actions in all, at most one of them recurring; preconditions over earlier actions."""
    k = draw(st.integers(min_actions, max_actions))
    recurring = k >= 3 and draw(st.booleans())
    names = [f"a{i}" for i in range(k - recurring)]
    lines = ["task small"] + [f"action {a}" for a in names]
    for i, a in enumerate(names):
        if i and draw(st.booleans()):
            lines.append(f"{a} <- {_expr(draw, names[:i], 1)}")
    lines.append(f"goal <- {_expr(draw, names, 2)}")
    if recurring:
        lines.append("action r")
        triggers = draw(st.lists(st.sampled_from(names), unique=True, min_size=1, max_size=2))
        lines.append(f"recur r after {', '.join(triggers)}")
    return "\n".join(lines) + "\n"


def _probs(draw, k, t, zeros, tiny=False):
    """(t, k) classifier outputs; ``zeros``: entries may be exactly 0; ``tiny``: or any float down to
    the subnormals (a float64 softmax of logits 709+ apart)."""
    if tiny:
        entry = st.floats(0.0, 1.0)
    elif zeros:
        entry = st.one_of(st.just(0.0), st.floats(1e-6, 1.0))
    else:
        entry = st.floats(0.01, 1.0)
    rows = []
    for _ in range(t):
        row = draw(st.lists(entry, min_size=k, max_size=k))
        if sum(row) == 0:
            row[0] = 1.0
        rows.append(row)
    return np.array(rows)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(source=small_sources(), data=st.data())
def test_filter_matches_brute_force_on_random_graphs_and_frames(source, data):
    graph = tg.parse(source, "small.aog")
    k = len(graph.actions)
    t = data.draw(st.integers(1, 5))
    probs = _probs(data.draw, k, t, zeros=False)
    phases = data.draw(st.integers(1, 2))
    options = {
        "escape": data.draw(st.sampled_from([0.0, 0.05])),
        "stay": data.draw(st.lists(st.floats(0.05, 0.95), min_size=k, max_size=k)),
        "phases": phases,
        "weight": data.draw(st.sampled_from([1.0, 0.5])),
        "floor": data.draw(st.sampled_from([0.0, 1e-3])),
        "repeat": data.draw(st.booleans()),
    }
    if data.draw(st.booleans()):
        options["decision_weight"] = 2.0
    if data.draw(st.booleans()):
        prior = np.array(data.draw(st.lists(st.floats(0.05, 1.0), min_size=k, max_size=k)))
        options["prior"] = list(prior / prior.sum())
    reference = brute_force(graph, probs, **options)
    decoder = GraphDecoder(graph, **{"decision_weight": None, **options})
    assert_steps_match(decoder, probs, reference, atol=1e-10)


def check_without_escape(source, data, tiny):
    graph = tg.parse(source, "small.aog")
    k = len(graph.actions)
    t = data.draw(st.integers(1, 30))
    probs = _probs(data.draw, k, t, zeros=True, tiny=tiny)
    decoder = GraphDecoder(graph, escape=0.0, phases=data.draw(st.integers(1, 3)),
                           duration=data.draw(st.floats(3.5, 40.0)),
                           floor=data.draw(st.sampled_from([0.0, 1e-6])),
                           weight=data.draw(st.sampled_from([0.3, 1.0])),
                           decision_weight=data.draw(st.sampled_from([None, 2.0])),
                           mask=data.draw(st.sampled_from(["own", "filter"])),
                           confirm=data.draw(st.integers(1, 3)),
                           repeat=data.draw(st.booleans()))
    done_sets, actions = decoder.tables.done_sets, graph.actions
    for p in probs:
        r = decoder.step(p)
        for vec in (r.posterior, r.decision, r.masked, r.raw):
            assert np.all(np.isfinite(vec)) and np.all(vec >= 0)
            assert vec.sum() == pytest.approx(1.0, abs=1e-9)
        assert 0.0 <= r.progress <= 1.0 and 0.0 <= r.progress_with_current <= 1.0
        assert r.progress <= r.progress_with_current + 1e-12
        states = decoder.state_posterior
        assert states.sum() == pytest.approx(1.0, abs=1e-9)
        rows, cols = np.nonzero(states)
        for l, c in zip(rows, cols):
            assert _graph_valid(graph, done_sets[l], actions[c]), (done_sets[l], actions[c])
        # the decoded action is one some state with mass is performing: never one the graph forbids
        assert states[:, r.intention].sum() > 0, (r.action, r.decision, r.posterior)
        assert r.done in set(done_sets)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(source=small_sources(), data=st.data())
def test_without_escape_nothing_forbidden_gets_mass_and_outputs_are_distributions(source, data):
    check_without_escape(source, data, tiny=False)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(source=small_sources(), data=st.data())
def test_without_escape_outputs_stay_distributions_even_for_subnormal_probabilities(source, data):
    check_without_escape(source, data, tiny=True)


def test_a_subnormal_probability_with_floor_0_does_not_turn_the_filter_into_nan():
    """Minimal repro: floor=0, weight=1; a frame whose total evidence is subnormal makes emission / total
    overflow to inf, and 0 * inf = NaN in every state without predicted mass; NaN stays for ever."""
    graph = tg.parse("task t\naction a\naction b\ngoal <- a & b\n")
    decoder = GraphDecoder(graph, escape=0.0, phases=1, duration=4.0, floor=0.0, weight=1.0)
    for p in ([1, 0], [1e-320, 1], [1, 1], [1, 0], [0, 1]):
        r = decoder.step(p)
        assert np.all(np.isfinite(decoder.state_posterior)) and decoder.state_posterior.sum() == pytest.approx(1.0)
        assert np.all(np.isfinite(r.posterior)) and 0.0 <= r.progress <= 1.0


def test_a_subnormal_evidence_spread_over_states_keeps_a_distribution():
    """Found by the property above: with 3 phases, pred * emission of every state underflows to 0 while
    their action's total is 5e-324; the states must still share its posterior."""
    graph = tg.parse("task small\naction a0\naction a1\ngoal <- a0\n")
    decoder = GraphDecoder(graph, escape=0.0, phases=3, duration=5.0, floor=0.0, weight=1.0)
    for p in ([1.0, 0.0], [1.0, 0.0], [5e-324, 1.0]):
        r = decoder.step(p)
        assert decoder.state_posterior.sum() == pytest.approx(1.0) and np.isfinite(r.posterior).all()
    assert r.posterior[0] == 1.0 and r.intention == 0
