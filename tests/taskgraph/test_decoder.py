"""The graph-aware intention decoder: against brute-force enumeration, its guarantees, its errors."""

from __future__ import annotations

import numpy as np
import pytest

import taskgraph as tg
from taskgraph.decoder import (
    GraphDecoder,
    decoder_tables,
    frame_labels,
    simulate_classifier,
    stay_from_durations,
)

# Two 3-action tasks: one with a recurring action owed after a trigger, one with a choice (OR).
RECUR_AOG = """
task three_recur "three actions, one recurring"
action a "A"
action b "B"
action back "Hand back"
goal <- a & b
recur back after a
"""
CHOICE_AOG = """
task three_choice "three actions, a choice"
action a "A"
action b "B"
action c "C"
c <- a | b
goal <- c
"""


# ---------------------------------------------------------------------------------------------
# A slow, obvious reference: every path of hidden states, never merged
# ---------------------------------------------------------------------------------------------
def brute_force(graph, probs, *, stay, phases, escape, weight=1.0, floor=0.0, prior=None, decision_weight=None,
                repeat=False):
    """Per frame: posterior over actions, expected progress (without / with the current action),
    the joint posterior {(done set, action): p} and the decision distribution, by enumerating every
    state path of the model described in taskgraph.decoder, with taskgraph's public semantics only.

    Each frame first extends every path by one transition (the prediction), then multiplies in the
    frame's emission; the decision is the prediction's action marginal times the scaled likelihood
    raised to ``decision_weight``. With ``repeat``, leaving the last action of a complete execution
    starts the next one from nothing done."""
    acts = graph.actions
    k = len(acts)
    sigma = np.broadcast_to(np.asarray(stay, dtype=float), (k,))
    prior = np.full(k, 1.0 / k) if prior is None else np.asarray(prior, dtype=float)
    decision_weight = weight if decision_weight is None else decision_weight

    def likelihood(t, a):
        p = probs[t] / probs[t].sum()
        return (p[a] + floor) / prior[a]

    def handoff(done, c):
        name = acts[c]
        counted = name in graph.steps and name in tg.allowed_next(graph, done)
        after = done | {name} if counted else done
        return after, tg.allowed_next(graph, after, last=name)

    def move(allowed):
        return [(1 - escape) * (acts[a] in allowed) / len(allowed) + escape / k if allowed else escape / k
                for a in range(k)]

    out, paths = [], []
    for t in range(len(probs)):
        if t == 0:
            predicted = [(q, frozenset(), a, 0) for a, q in enumerate(move(tg.allowed_next(graph, []))) if q > 0]
        else:
            predicted = []
            for w, done, c, j in paths:
                s = sigma[c]
                predicted.append((w * s, done, c, j))
                if j < phases - 1:
                    predicted.append((w * (1 - s), done, c, j + 1))
                    continue
                after, allowed = handoff(done, c)
                if repeat and not allowed:  # the task is complete: the person starts it again
                    after, allowed = frozenset(), tg.allowed_next(graph, [])
                if not allowed:
                    predicted.append((w * (1 - s) * (1 - escape), done, c, j))
                for a, q in enumerate(move(allowed)):
                    if q > 0:
                        predicted.append((w * (1 - s) * q, after, a, 0))
        ahead = np.zeros(k)
        for w, _, c, _ in predicted:
            ahead[c] += w
        decision = ahead * np.array([likelihood(t, a) ** decision_weight for a in range(k)])
        paths = [(w * likelihood(t, c) ** weight, done, c, j) for w, done, c, j in predicted]
        total = sum(w for w, *_ in paths)
        posterior = np.zeros(k)
        joint: dict = {}
        progress = with_current = 0.0
        for w, done, c, _ in paths:
            posterior[c] += w / total
            joint[(done, c)] = joint.get((done, c), 0.0) + w / total
            progress += w / total * tg.progress(graph, done)
            with_current += w / total * tg.progress(graph, handoff(done, c)[0])
        out.append((posterior, progress, with_current, joint, decision / decision.sum()))
    return out


def assert_steps_match(decoder, probs, reference, atol: float) -> list:
    """Step ``decoder`` through ``probs`` and compare each frame with :func:`brute_force`'s ``reference``:
    the posterior, both progress figures, the (done set, action) posterior and the decision. Returns the results."""
    done_sets, k = decoder.tables.done_sets, len(decoder.graph.actions)
    results = []
    for t, (posterior, progress, with_current, joint, decision) in enumerate(reference):
        r = decoder.step(probs[t])
        np.testing.assert_allclose(r.posterior, posterior, rtol=0, atol=atol)
        assert r.progress == pytest.approx(progress, abs=atol)
        assert r.progress_with_current == pytest.approx(with_current, abs=atol)
        states = decoder.state_posterior
        mine = {(done_sets[l], c): states[l, c] for l in range(len(done_sets)) for c in range(k) if states[l, c] > 0}
        assert set(mine) == {key for key, v in joint.items() if v > 0}
        for key, value in joint.items():
            assert mine.get(key, 0.0) == pytest.approx(value, abs=atol)
        np.testing.assert_allclose(r.decision, decision, rtol=0, atol=atol)
        results.append(r)
    return results


@pytest.mark.parametrize("source", [RECUR_AOG, CHOICE_AOG], ids=["recurring", "choice"])
@pytest.mark.parametrize(
    "options",
    [
        {"escape": 0.0, "stay": 0.6, "phases": 1},
        {"escape": 0.05, "stay": [0.5, 0.7, 0.3], "phases": 1},
        {"escape": 0.1, "stay": 0.4, "phases": 2, "weight": 0.5, "floor": 1e-3, "prior": [0.5, 0.3, 0.2]},
        {"escape": 0.0, "stay": [0.2, 0.5, 0.6], "phases": 2},
        {"escape": 0.05, "stay": 0.5, "phases": 2, "weight": 0.3, "decision_weight": 2.0, "floor": 1e-3},
        {"escape": 0.0, "stay": [0.3, 0.6, 0.5], "phases": 1, "weight": 0.5, "decision_weight": 1.5,
         "prior": [0.2, 0.5, 0.3]},
        {"escape": 0.0, "stay": 0.3, "phases": 1, "repeat": True},
        {"escape": 0.05, "stay": [0.2, 0.4, 0.3], "phases": 2, "weight": 0.5, "decision_weight": 2.0,
         "floor": 1e-3, "repeat": True},
    ],
    ids=["geometric", "escape", "phases-weight-prior", "phases-no-escape", "decision", "decision-no-escape",
         "repeat", "repeat-phases-decision"],
)
def test_filter_matches_brute_force_enumeration(source, options):
    graph = tg.parse(source, "three.aog")
    rng = np.random.default_rng(7)
    probs = rng.dirichlet(np.ones(3), size=6)  # (T=6, K=3): a few frames, every path enumerated
    reference = brute_force(graph, probs, **options)
    if options.get("repeat"):  # the frames reach a second execution, so repeating changes the posterior
        once = brute_force(graph, probs, **{**options, "repeat": False})
        assert any(np.abs(a[0] - b[0]).max() > 1e-3 for a, b in zip(reference, once))
    decoder = GraphDecoder(graph, **{"floor": 0.0, "weight": 1.0, "decision_weight": None, **options})
    assert all(v > 0 for *_, joint, _ in reference for v in joint.values())  # every enumerated state is reached
    # 1e-12: both are sums of a few thousand positive float64 products of O(1) factors.
    for r, (*_, decision) in zip(assert_steps_match(decoder, probs, reference, atol=1e-12), reference, strict=True):
        assert r.intention == int(np.argmax(decision))
        if "decision_weight" not in options:  # the decision is the posterior itself
            np.testing.assert_allclose(r.decision, r.posterior, rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# Guarantees
# ---------------------------------------------------------------------------------------------
def _graph_valid(graph, done: frozenset, action: str) -> bool:
    """Whether some graph-valid execution is in ``action`` with ``done`` completed before it."""
    if action in graph.recurring:  # right after one of its triggers, the last action counted
        return any(x in done and x in tg.allowed_next(graph, done - {x}) for x in graph.node(action).triggers)
    return action not in done and action in tg.allowed_next(graph, done)


def test_no_escape_puts_mass_only_on_states_the_graph_allows(card_graph):
    rng = np.random.default_rng(3)
    probs = rng.dirichlet(np.full(12, 0.3), size=400)  # spiky random emissions, most of them off-graph
    for escape, expect_invalid in ((0.0, False), (0.01, True)):
        decoder = GraphDecoder(card_graph, escape=escape, phases=2)
        done_sets, actions = decoder.tables.done_sets, card_graph.actions
        valid: dict[tuple[int, int], bool] = {}
        invalid_mass = 0.0
        for p in probs:
            r = decoder.step(p)
            states = decoder.state_posterior
            rows, cols = np.nonzero(states)
            for key in zip(rows, cols):
                if key not in valid:
                    valid[key] = _graph_valid(card_graph, done_sets[key[0]], actions[key[1]])
            bad = [key for key in zip(rows, cols) if not valid[key]]
            invalid_mass = max(invalid_mass, sum(states[l, c] for l, c in bad))
            if escape == 0.0:
                assert not bad
                support = {actions[c] for c in cols}
                assert r.action in support
            assert r.posterior.sum() == pytest.approx(1.0, abs=1e-12) and np.all(r.posterior >= 0)
            assert 0.0 <= r.progress <= r.progress_with_current <= 1.0
            assert r.masked.sum() == pytest.approx(1.0) and r.raw.sum() == pytest.approx(1.0)
        assert bool(invalid_mass > 0.01) is expect_invalid  # the check can fail: escape does reach them


def test_forbidden_action_is_never_decoded_without_escape(card_graph):
    stick = card_graph.index["stick_baymax"]  # needs glue_baymax and draw_lines: a dozen actions first
    probs = np.full((10, 12), 0.01)
    probs[:, stick] = 0.89
    never = GraphDecoder(card_graph, escape=0.0).decode(probs)
    assert np.all(never.posterior[:, stick] == 0.0) and stick not in never.filtered
    assert stick in GraphDecoder(card_graph, escape=0.01).decode(probs).filtered


def test_clean_emissions_of_sampled_executions_decode_exactly(card_graph):
    for seed in range(8):
        rng = np.random.default_rng(seed)
        execution = tg.sample_execution(card_graph, seed)
        labels = frame_labels(card_graph, execution, list(rng.integers(8, 30, len(execution))))
        trace = GraphDecoder(card_graph).decode(np.eye(12)[labels])
        np.testing.assert_array_equal(trace.filtered, labels)
        assert trace.progress_with_current[-1] == pytest.approx(1.0)
        # Everything but the last action is completed (it is left only after the stream ends).
        # 1e-4: the emission floor leaves about 1e-6 of mass on other states.
        assert trace.progress[-1] == pytest.approx(tg.progress(card_graph, execution[:-1]), abs=1e-4)


def test_recovers_after_an_inserted_off_graph_action(card_graph):
    execution = tg.sample_execution(card_graph, 5)
    cut = execution.index("take_glue")  # insert 'stick_baymax' (glue_baymax missing) just before
    inserted = execution[:cut] + ["stick_baymax"] + execution[cut:]
    lengths = [20] * len(inserted)
    labels = frame_labels(card_graph, inserted, lengths)
    probs = np.full((len(labels), 12), 0.2 / 11)
    probs[np.arange(len(labels)), labels] = 0.8
    start, end = 20 * cut, 20 * (cut + 1)  # the inserted segment
    stick = card_graph.index["stick_baymax"]
    trace = GraphDecoder(card_graph, escape=1e-3).decode(probs)
    assert np.all(trace.filtered[start + 8:end] == stick)  # decoded within 8 frames (measured: 5)
    settled = np.arange(len(labels)) % 20 >= 3  # 3 frames into each action (latency measured: 0)
    settled[:end] = False
    np.testing.assert_array_equal(trace.filtered[settled], labels[settled])  # the execution is followed again
    assert trace.progress_with_current[-1] == pytest.approx(1.0, abs=1e-3)
    blind = GraphDecoder(card_graph, escape=0.0).decode(probs)
    assert stick not in blind.filtered[start:end]  # without escape it cannot see the deviation


def test_own_mask_matches_restrict_distribution_with_a_streaming_tracker(card_graph):
    rng = np.random.default_rng(11)
    probs = rng.dirichlet(np.full(12, 0.5), size=300)
    decoder = GraphDecoder(card_graph, mask="own", confirm=1)
    tracker = tg.ProgressTracker(card_graph, strict=False)
    current = None
    for p in probs:
        r = decoder.step(p)
        expected = tg.restrict_distribution(p, tracker, keep=(current,) if current else ())
        np.testing.assert_allclose(r.masked, expected, rtol=0, atol=1e-12)
        chosen = card_graph.actions[int(np.argmax(expected))]
        assert r.masked_intention == card_graph.index[chosen]
        if chosen != current:
            assert tracker.observe(chosen) is None  # a hard mask never leaves the graph
            current = chosen


def test_filter_mask_follows_the_most_probable_state(card_graph):
    decoder = GraphDecoder(card_graph, mask="filter")
    p = np.full(12, 1 / 12)
    first = decoder.step(p)
    start = tg.allowed_next(card_graph, [])
    assert {card_graph.actions[i] for i in np.flatnonzero(first.masked)} == set(start)
    take = np.full(12, 0.01)
    take[card_graph.index["take_card"]] = 0.89
    for _ in range(30):
        decoder.step(take)
    r = decoder.step(take)
    assert {card_graph.actions[i] for i in np.flatnonzero(r.masked)} == {"take_card", "bring_back"}


def _two_actions(card_graph, first: str, then: str, high: float = 0.5, low: float = 0.3) -> np.ndarray:
    """60 frames: 30 where ``first`` gets ``high`` and ``then`` gets ``low``, then 30 the other way round."""
    a, b = card_graph.index[first], card_graph.index[then]
    probs = np.full((60, 12), (1 - high - low) / 10)
    probs[:30, a], probs[:30, b] = high, low
    probs[30:, b], probs[30:, a] = high, low
    return probs


def test_decision_follows_an_allowed_switch_at_once_and_the_posterior_lags(card_graph):
    probs = _two_actions(card_graph, "take_card", "bring_back")  # bring_back is owed after take_card
    back = card_graph.index["bring_back"]
    decided = GraphDecoder(card_graph).decode(probs).filtered
    posterior = GraphDecoder(card_graph, decision_weight=None).decode(probs).filtered
    assert np.all(decided[:30] == card_graph.index["take_card"])
    assert np.all(decided[30:] == back)  # from the first frame of the switch
    assert np.argmax(posterior[30:] == back) >= 2  # the posterior itself lags (measured: 3 frames)


def test_decision_still_refuses_a_move_the_graph_forbids(card_graph):
    # stick_baymax right after take_card: it needs glue_baymax and draw_lines, a dozen actions first,
    # so a moderate lead of the classifier (0.5 against 0.3) over 30 frames does not pay for the escape.
    probs = _two_actions(card_graph, "take_card", "stick_baymax")
    for escape in (0.0, 1e-5):
        decided = GraphDecoder(card_graph, escape=escape).decode(probs).filtered
        assert np.all(decided == card_graph.index["take_card"])
    # take_red_sharpie has a valid explanation (take_card, a bring_back the classifier missed, then
    # take_red_sharpie; with 8 phases the missed action lasts at least 8 frames): it is taken once
    # the evidence pays for that (measured: 24 frames into the run).
    probs = _two_actions(card_graph, "take_card", "take_red_sharpie")
    decided = GraphDecoder(card_graph, escape=0.0).decode(probs).filtered
    assert np.all(decided[:38] == card_graph.index["take_card"])
    assert decided[-1] == card_graph.index["take_red_sharpie"]


def test_uniform_frames_do_not_vote_in_the_own_mask(card_graph):
    # A pipeline feeds uniform outputs until its history window fills; their tied argmax (index 0,
    # take_card) must not be taken for an action, or the mask would forbid the real first action.
    red = card_graph.index["take_red_sharpie"]
    probs = np.vstack([np.full((10, 12), 1 / 12), np.full((20, 12), 0.2 / 11)])
    probs[10:, red] = 0.8
    trace = GraphDecoder(card_graph, mask="own", confirm=5).decode(probs)
    assert np.all(trace.masked[10:] == red)
    decoder = GraphDecoder(card_graph, mask="own", confirm=5)
    for p in probs:
        r = decoder.step(p)
    assert {card_graph.actions[i] for i in np.flatnonzero(r.masked)} == {"take_red_sharpie", "bring_back"}


def test_filtered_beats_raw_on_simulated_card_episodes(card_graph):
    rng = np.random.default_rng(0)
    raw = masked = filtered = 0
    decoder = GraphDecoder(card_graph)
    for seed in range(4):
        execution = tg.sample_execution(card_graph, seed)
        labels = frame_labels(card_graph, execution, list(rng.integers(20, 50, len(execution))))
        trace = decoder.decode(simulate_classifier(card_graph, labels, rng))
        raw += np.sum(trace.raw != labels)
        masked += np.sum(trace.masked != labels)
        filtered += np.sum(trace.filtered != labels)
    assert filtered <= 0.7 * raw  # measured 0.52 on these seeds (0.54 deciding with the posterior)


def test_repeat_decodes_executions_back_to_back(card_graph):
    rng = np.random.default_rng(3)
    executions = [tg.sample_execution(card_graph, seed) for seed in range(3)]  # one stream, no reset between
    parts = [frame_labels(card_graph, e, list(rng.integers(20, 50, len(e)))) for e in executions]
    labels = np.concatenate(parts)
    starts = np.cumsum([0] + [len(p) for p in parts])
    clean = np.eye(12)[labels]
    once, again = GraphDecoder(card_graph).decode(clean), GraphDecoder(card_graph, repeat=True).decode(clean)
    np.testing.assert_array_equal(again.filtered, labels)
    np.testing.assert_allclose(again.progress[starts[1:-1] + 5], 0.0, atol=1e-6)  # the progress starts again
    np.testing.assert_allclose(again.progress_with_current[starts[1:] - 1], 1.0, atol=0.01)  # and reaches the end
    np.testing.assert_allclose(once.progress[starts[1:-1] + 5], 1.0, atol=1e-4)  # without: a finished task
    decoder = GraphDecoder(card_graph, repeat=True)
    decoder.decode(clean)
    assert decoder.executions == 2
    noisy = simulate_classifier(card_graph, labels, rng)
    errors = {}
    for repeat in (False, True):
        trace = GraphDecoder(card_graph, repeat=repeat).decode(noisy)
        errors[repeat] = np.sum(trace.filtered[starts[1]:] != labels[starts[1]:])
    # measured: 478 filtered errors without repeat, 239 with, in the 1193 frames of the 2nd and 3rd executions
    assert errors[True] < 0.7 * errors[False]


def test_with_repeat_the_own_mask_starts_again_with_the_filter(card_graph):
    first, second = tg.sample_execution(card_graph, 0), tg.sample_execution(card_graph, 1)
    lengths = [20] * len(first)
    lengths[3] = 3  # shorter than the own mask's 5 frames of agreement: its tracker misses the action
    labels = np.concatenate([frame_labels(card_graph, first, lengths), frame_labels(card_graph, second, 20)])
    start = len(labels) - 20 * len(second)
    probs = np.eye(12)[labels] * 0.9 + 0.1 / 12
    trace = GraphDecoder(card_graph, repeat=True, phases=2, confirm=5).decode(probs)
    np.testing.assert_array_equal(trace.filtered[start:], labels[start:])
    # measured 0.988 (its first 5 frames: the confirm delay), and 0.412 when the mask did not start again
    assert np.mean(trace.masked[start:] == labels[start:]) > 0.95


CHAIN_AOG = """
task chain "three in a row"
action a "A"
action b "B"
action c "C"
b <- a
c <- b
goal <- c
"""


@pytest.mark.parametrize(
    "source, frames, counts",
    [
        # a new start for one frame, then the last action again: the filter revises the start, the count too
        (CHAIN_AOG, [0] * 4 + [1] * 4 + [2] * 4 + [0] + [2] * 3 + [0] * 4,
         [0] * 12 + [1, 1, 0, 0] + [1] * 4),
        # from the first action of a new execution to its last (a choice, then c): a move, not a revision
        (CHOICE_AOG, [0] * 4 + [2] * 4 + [1] * 4 + [2] * 4, [0] * 8 + [1] * 8),
    ],
    ids=["revised-start", "short-execution"],
)
def test_executions_follow_the_most_probable_state_both_ways(source, frames, counts):
    graph = tg.parse(source, "three.aog")
    probs = np.full((len(frames), 3), 0.02)
    probs[np.arange(len(frames)), frames] = 0.96
    decoder = GraphDecoder(graph, repeat=True, phases=2, stay=0.5, weight=1.0)
    seen = []
    for p in probs:
        decoder.step(p)
        seen.append(decoder.executions)
    assert seen == counts
    once = GraphDecoder(graph, phases=2, stay=0.5, weight=1.0)
    once.decode(probs)
    assert once.executions == 0  # without repeat there is one execution


def test_reset_forgets_the_stream(card_graph):
    probs = np.random.default_rng(1).dirichlet(np.ones(12), size=20)
    decoder = GraphDecoder(card_graph)
    first = decoder.decode(probs)
    decoder.step(probs[0])
    again = decoder.decode(probs)  # decode resets by default
    np.testing.assert_array_equal(first.posterior, again.posterior)
    decoder.reset()
    assert decoder.state_posterior is None and decoder.frames == 0


def test_tables_are_built_once_per_graph_and_sized(card_graph, small_graph):
    tables = decoder_tables(card_graph)
    assert decoder_tables(card_graph) is tables and GraphDecoder(card_graph).tables is tables
    assert len(tables.done_sets) == 124 and tables.n_states == 124 * 12
    assert GraphDecoder(card_graph, phases=3).n_states == 3 * 124 * 12
    assert tables.done_sets[0] == frozenset()
    small = decoder_tables(small_graph)
    assert set(small.done_sets) == {frozenset(), frozenset("a"), frozenset("b"), frozenset("ab"), frozenset("abc")}
    with pytest.raises(tg.TaskGraphError, match=r"at least 4 reachable done sets: .* exceed 10 states"):
        decoder_tables(tg.parse(CHOICE_AOG, "x.aog"), max_states=10)  # 5 done sets x 3 actions


def test_stay_from_durations():
    assert stay_from_durations(33.0, 4) == pytest.approx(1 - 4 / 33)
    np.testing.assert_allclose(stay_from_durations([10, 20]), [0.9, 0.95])
    with pytest.raises(tg.TaskGraphError, match=r"finite numbers of frames > 4"):
        stay_from_durations(4, 4)
    with pytest.raises(tg.TaskGraphError, match=r"phases must be a whole number >= 1"):
        stay_from_durations(10, 0)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "probs, message",
    [
        (np.ones(11), r"must have shape \(12,\), one per action of task 'card_making'.*got shape \(11,\)"),
        (np.ones((1, 12)), r"must have shape \(12,\).*got shape \(1, 12\)"),
        (np.r_[np.nan, np.ones(11)], r"must be finite; got NaN or inf at frame 0"),
        (np.r_[np.inf, np.ones(11)], r"must be finite"),
        (np.r_[-0.1, np.ones(11)], r"must be non-negative; got -0.1 at frame 0"),
        (np.zeros(12), r"must not all be zero"),
        (["x"] * 12, r"must be a numeric vector of shape \(12,\)"),
        (np.ones(12) * 1j, r"must be a numeric vector of shape \(12,\)"),
    ],
    ids=["short", "2d", "nan", "inf", "negative", "zeros", "text", "complex"],
)
def test_bad_probability_vectors_raise(card_graph, probs, message):
    decoder = GraphDecoder(card_graph)
    with pytest.raises(tg.TaskGraphError, match=message):
        decoder.step(probs)
    assert decoder.frames == 0  # nothing was consumed


def test_bad_sequence_shape_raises(card_graph):
    with pytest.raises(tg.TaskGraphError, match=r"sequence must have shape \(T, 12\); got \(5,\)"):
        GraphDecoder(card_graph).decode(np.ones(5))
    with pytest.raises(tg.TaskGraphError, match=r"sequence must be \(T, 12\) numbers; got 'x'"):
        GraphDecoder(card_graph).decode("x")


def test_huge_probabilities_decode_as_their_ratios(card_graph):
    p = np.linspace(1.0, 2.0, 12)
    a, b = GraphDecoder(card_graph), GraphDecoder(card_graph)
    for scale in (5e307, 1e-300):
        ra, rb = a.step(p * scale), b.step(p)  # the sum of the first overflows
        np.testing.assert_allclose(ra.raw, rb.raw, rtol=1e-12)
        np.testing.assert_allclose(ra.posterior, rb.posterior, rtol=1e-9)
        assert ra.intention == rb.intention


def test_max_states_holds_once_the_tables_are_cached():
    g = tg.load("tasks/card_making.aog")  # a graph of its own: the tables get cached on it
    assert GraphDecoder(g).tables.n_states == 124 * 12
    with pytest.raises(tg.TaskGraphError, match=r"1488 \(done set, action\) pairs, more than max_states=10"):
        GraphDecoder(g, max_states=10)


def test_max_states_counts_the_phases(card_graph):
    assert GraphDecoder(card_graph, phases=6, max_states=10_000).n_states == 8928
    with pytest.raises(tg.TaskGraphError, match=r"task 'card_making': the decoder would have 11904 states \(8 phases "
                                                 r"x 124 reachable done sets x 12 actions\), more than max_states=10000"
                                                 r".* Use fewer phases \(at most 6\)"):
        GraphDecoder(card_graph, max_states=10_000)


def test_what_is_not_a_graph_or_a_number_is_refused(card_graph):
    with pytest.raises(tg.TaskGraphError, match=r"GraphDecoder needs a task graph \(taskgraph.load"):
        GraphDecoder("tasks/card_making.aog")
    for duration in ("x", {}, [None] * 12):
        with pytest.raises(tg.TaskGraphError, match="duration must be a number or a vector of 12 numbers"):
            GraphDecoder(card_graph, duration=duration)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"escape": 1.0}, r"escape must be a probability in \[0, 1\); got 1.0"),
        ({"escape": -0.1}, r"escape must be a probability"),
        ({"escape": float("nan")}, r"escape must be a probability"),
        ({"escape": "0.1"}, r"escape must be a probability"),
        ({"floor": -1e-3}, r"floor must be a finite number >= 0"),
        ({"weight": 0.0}, r"weight \(the exponent of the emissions\) must be a finite number > 0"),
        ({"phases": 0}, r"phases must be a whole number >= 1; got 0"),
        ({"phases": 1.5}, r"phases must be a whole number"),
        ({"phases": True}, r"phases must be a whole number"),
        ({"confirm": 0}, r"confirm must be a whole number of frames >= 1"),
        ({"mask": "soft"}, r"mask must be 'own' or 'filter'; got 'soft'"),
        ({"repeat": "yes"}, r"repeat must be True or False; got 'yes'"),
        ({"repeat": 1}, r"repeat must be True or False; got 1"),
        ({"stay": 1.0}, r"stay must be in \[0, 1\)"),
        ({"stay": [0.9] * 3}, r"stay must be a number or a vector of shape \(12,\); got shape \(3,\)"),
        ({"stay": 0.9, "duration": 20}, r"give either stay or duration, not both"),
        ({"duration": 8}, r"duration must exceed phases=8 frames for every action"),
        ({"duration": 4, "phases": 4}, r"duration must exceed phases=4 frames for every action"),
        ({"decision_weight": 0.0}, (r"decision_weight \(the exponent of the emissions in the decision\) must be "
                                    r"a finite number > 0 or None; got 0.0")),
        ({"decision_weight": float("inf")}, r"decision_weight .* must be a finite number > 0"),
        ({"duration": -5.0}, r"duration must be in \[0, inf\)"),
        ({"prior": np.r_[0.0, np.ones(11) / 11]}, r"prior must be positive for every action"),
        ({"prior": np.ones(3)}, r"prior must be a number or a vector of shape \(12,\)"),
    ],
)
def test_bad_options_raise(card_graph, options, message):
    with pytest.raises(tg.TaskGraphError, match=message):
        GraphDecoder(card_graph, **options)


# ---------------------------------------------------------------------------------------------
# Simulation helper
# ---------------------------------------------------------------------------------------------
def test_simulated_classifier_of_a_one_action_task():
    g = tg.parse("task t\naction a\ngoal <- a\n")
    probs = simulate_classifier(g, np.zeros(20, dtype=int), 0, accuracy=0.5)
    np.testing.assert_allclose(probs, 1.0)


def test_frame_labels(small_graph):
    labels = frame_labels(small_graph, ["a", "back", 1], [2, 1, 3])
    np.testing.assert_array_equal(labels, [0, 0, 3, 1, 1, 1])
    np.testing.assert_array_equal(frame_labels(small_graph, ["a", "b"], 2), [0, 0, 1, 1])
    np.testing.assert_array_equal(frame_labels(small_graph, ["b", "a"], {"a": 1, 1: 2}), [1, 1, 0])
    with pytest.raises(tg.TaskGraphError, match=r"durations give no number of frames for: b"):
        frame_labels(small_graph, ["a", "b"], {"a": 1})
    with pytest.raises(tg.TaskGraphError, match=r"one length per step of the execution \(2\); got 3"):
        frame_labels(small_graph, ["a", "b"], [1, 2, 3])
    with pytest.raises(tg.TaskGraphError, match=r"duration of 'b' must be a whole number of frames >= 1; got 0"):
        frame_labels(small_graph, ["a", "b"], [1, 0])
    with pytest.raises(tg.UnknownActionError, match=r"'zz' is not an action"):
        frame_labels(small_graph, ["zz"], 1)


def test_simulated_classifier_is_seeded_and_follows_its_parameters(card_graph):
    labels = frame_labels(card_graph, tg.sample_execution(card_graph, 0), 25)
    probs = simulate_classifier(card_graph, labels, 4)
    assert probs.shape == (len(labels), 12)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0)
    np.testing.assert_array_equal(probs, simulate_classifier(card_graph, labels, 4))
    # No noise and no errors: only the first `lag` frames of each action but the first are wrong.
    clean = simulate_classifier(card_graph, labels, 0, accuracy=1.0, noise=0.0, lag=2).argmax(axis=1)
    starts = np.flatnonzero(np.diff(labels)) + 1
    wrong = np.flatnonzero(clean != labels)
    np.testing.assert_array_equal(wrong, np.sort(np.r_[starts, starts + 1]))
    np.testing.assert_array_equal(clean[starts], labels[starts - 1])
    # Without lag or noise the error rate is 1 - accuracy (20000 frames: 3 sigma is about 0.01).
    long = np.repeat(np.arange(12), 2000)
    guess = simulate_classifier(card_graph, long, 1, accuracy=0.8, noise=0.0, lag=0, burst=3.0).argmax(axis=1)
    assert np.mean(guess == long) == pytest.approx(0.8, abs=0.02)


def test_simulated_classifier_confusion_matrix(card_graph):
    confusion = np.zeros((12, 12))
    confusion[:, 11] = 1.0
    confusion[11, 0] = 1.0
    labels = np.zeros(500, dtype=int)
    guess = simulate_classifier(card_graph, labels, 2, accuracy=0.5, noise=0.0, confusion=confusion).argmax(axis=1)
    assert set(guess) == {0, 11}


@pytest.mark.parametrize(
    "options, message",
    [
        ({"labels": np.array([0, 12])}, r"labels must be a \(T,\) vector of class indices in \[0, 12\)"),
        ({"labels": np.array([0.5])}, r"labels must be a \(T,\) vector"),
        ({"accuracy": 0.0}, r"accuracy must be in \(0, 1\]"),
        ({"burst": 0.5}, r"burst .* must be >= 1"),
        ({"lag": -1}, r"lag must be a whole number of frames >= 0"),
        ({"confusion": np.ones((3, 3))}, r"confusion must be a non-negative \(12, 12\) matrix"),
        ({"confusion": np.eye(12)}, r"with mass off the diagonal in every row"),
    ],
)
def test_simulated_classifier_bad_options(card_graph, options, message):
    labels = options.pop("labels", np.zeros(5, dtype=int))
    with pytest.raises(tg.TaskGraphError, match=message):
        simulate_classifier(card_graph, labels, 0, **options)


def test_a_frame_no_state_explains_counts_as_a_frame_without_evidence(small_graph):
    """With escape 0 and floor 0 a one-hot frame on a forbidden action has zero likelihood everywhere: the
    filter keeps its prediction, as after a uniform (uninformative) frame."""
    k = len(small_graph.actions)
    forbidden = np.eye(k)[small_graph.index["c"]]  # c needs a and b first
    later = np.random.default_rng(0).dirichlet(np.ones(k), size=4)
    bad = GraphDecoder(small_graph, escape=0.0, floor=0.0)
    blind = GraphDecoder(small_graph, escape=0.0, floor=0.0)
    got = bad.decode(np.vstack([forbidden, later]))
    expected = blind.decode(np.vstack([np.full(k, 1.0 / k), later]))
    assert bad.skipped == 1 and blind.skipped == 0
    np.testing.assert_allclose(got.posterior[1:], expected.posterior[1:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got.progress, expected.progress, rtol=1e-12, atol=1e-15)


def test_the_rare_paths_of_a_frame_give_finite_distributions(card_graph):
    """The rare paths of a frame: a mask with no mass, a frame no state explains, a decision that underflows,
    and spiky or extreme-prior evidence that would overflow if tempered as it is. Each output stays a
    distribution, and says what the fallback says."""
    allowed = GraphDecoder(card_graph)._allowed_after(None)
    first = np.flatnonzero(allowed)
    bad = np.where(allowed, 0.0, 1.0)  # all the frame's mass on actions the graph does not allow at the start
    r = GraphDecoder(card_graph).step(bad)
    np.testing.assert_allclose(r.masked, allowed / allowed.sum(), rtol=0, atol=1e-15)  # the allowed share it
    d = GraphDecoder(card_graph, escape=0.0, floor=0.0)
    r = d.step(bad)  # no state explains it: the frame is skipped, its output the prediction
    assert d.skipped == 1
    np.testing.assert_allclose(r.posterior, allowed / allowed.sum(), rtol=0, atol=1e-15)
    np.testing.assert_allclose(r.decision, r.posterior, rtol=0, atol=1e-15)
    tiny = bad.copy()
    tiny[first[0]], tiny[first[1]] = 1e-170, 1e-200  # squared in the decision, both underflow to 0
    r = GraphDecoder(card_graph, escape=0.0, floor=0.0).step(tiny)
    assert r.decision.argmax() == first[0] and r.decision[first[0]] > 0.99  # the posterior decides
    spiky = np.full(len(card_graph.actions), 1e-3)
    spiky[first[0]], spiky[first[1]] = 1.0, 0.5
    r = GraphDecoder(card_graph, decision_weight=400.0).step(spiky)  # 0.5 ** 400 is fine, 2 ** 400 would not be
    assert r.decision[first[0]] == pytest.approx(1.0) and np.isfinite(r.decision).all()
    flat = np.full(len(card_graph.actions), 0.08)
    flat[first[0]] = 0.12  # normalised, every entry ** 400 is below the smallest float: rescaled first, 1.5 ** 400
    r = GraphDecoder(card_graph, decision_weight=400.0).step(flat)
    assert r.decision[first[0]] > 0.99 and r.posterior[first[0]] < 0.5
    d = GraphDecoder(card_graph, weight=400.0, decision_weight=None)  # the same for the filter's own weight
    r = d.step(flat)
    assert d.skipped == 0 and r.posterior[first[0]] > 0.99
    prior = np.array([1 - 11e-200] + [1e-200] * 11)
    d = GraphDecoder(card_graph, prior=prior, weight=2.0)
    uniform = np.full(len(card_graph.actions), 1 / 12)
    with np.errstate(over="raise"):
        r = d.step(uniform)  # the scaled likelihoods are 1 and 1e-200: tempered, they must not overflow
    # an update, not a skip: the frame says "not action 0" (its prior is 1e200 times the others')
    expected = GraphDecoder(card_graph, weight=2.0).step(uniform).posterior  # the prediction: uniform evidence
    expected[0] = 0.0
    assert d.skipped == 0 and r.posterior[0] < 1e-100
    np.testing.assert_allclose(r.posterior, expected / expected.sum(), rtol=1e-12, atol=1e-15)
    assert np.isfinite([r.progress, r.progress_with_current]).all()


def test_progress_never_leaves_zero_to_one_by_rounding(card_graph):
    rng = np.random.default_rng(0)
    d = GraphDecoder(card_graph, phases=1, stay=0.5, escape=0.0, floor=0.0)
    top, bottom = 0.0, 1.0
    for _ in range(10):
        trace = d.decode(rng.dirichlet(np.ones(len(card_graph.actions)), size=300))
        top = max(top, trace.progress.max(), trace.progress_with_current.max())
        bottom = min(bottom, trace.progress.min(), trace.progress_with_current.min())
    assert top == 1.0 and bottom >= 0.0  # reaches 1 (the task completes) and never 1.0000000000000002
