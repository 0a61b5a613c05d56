"""Edge cases of the tracker's masking, sampling, satisfaction, action names and the expression limits."""

from __future__ import annotations

import random

import numpy as np
import pytest

import taskgraph as tg
from taskgraph.algorithms import MAX_PLANS
from taskgraph.model import MAX_DEPTH


# --- restrict_distribution ----------------------------------------------------------------------
def test_restrict_distribution_with_every_action_kept_is_the_renormalised_input(card_graph):
    t = tg.ProgressTracker(card_graph)
    q = tg.restrict_distribution(np.full(12, 1 / 12), t, soft=0.2, keep=card_graph.actions)
    assert np.all(np.isfinite(q))  # nothing is off-graph: no 0/0 for the off-graph share
    np.testing.assert_allclose(q, np.full(12, 1 / 12))


def test_soft_mass_is_shared_evenly_off_graph_when_the_input_has_none_there(card_graph):
    t = tg.ProgressTracker(card_graph)
    mask = t.allowed_mask()
    assert 0 < mask.sum() < 12
    p = mask.astype(float)  # all of the mass on the allowed actions
    q = tg.restrict_distribution(p, t, soft=0.2)
    assert q.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(q[~mask], np.full((~mask).sum(), 0.2 / (~mask).sum()))
    np.testing.assert_allclose(q[mask], np.full(mask.sum(), 0.8 / mask.sum()))


def test_restrict_distribution_on_a_complete_task_normalises_the_input(card_graph):
    t = tg.ProgressTracker(card_graph)
    t.observe_all(tg.sample_execution(card_graph, 0))
    assert t.complete and not t.allowed_mask().any()
    np.testing.assert_allclose(tg.restrict_distribution(np.full(12, 0.5), t), np.full(12, 1 / 12))
    p = np.arange(12.0)
    np.testing.assert_allclose(tg.restrict_distribution(p, t), p / p.sum())
    # No mass at all: uniform.
    np.testing.assert_allclose(tg.restrict_distribution(np.zeros(12), t), np.full(12, 1 / 12))


# --- sample_execution -----------------------------------------------------------------------------
def test_sample_execution_draws_from_a_numpy_generator(card_graph):
    drawn = {tuple(tg.sample_execution(card_graph, np.random.default_rng(s))) for s in range(20)}
    assert len(drawn) > 1
    # The same Generator state gives the same execution.
    a = tg.sample_execution(card_graph, np.random.default_rng(5))
    assert a == tg.sample_execution(card_graph, np.random.default_rng(5))


@pytest.mark.parametrize("rng", [True, False])
def test_sample_execution_refuses_a_bool_as_seed(card_graph, rng):
    with pytest.raises(tg.TaskGraphError, match=r"rng must be a random.Random, a numpy Generator, an integer seed"):
        tg.sample_execution(card_graph, rng)


def test_sample_execution_still_takes_an_integer_seed_or_a_random(card_graph):
    assert tg.sample_execution(card_graph, 1) == tg.sample_execution(card_graph, random.Random(1))


# --- plans and is_satisfied -------------------------------------------------------------------------
def test_an_and_whose_product_passes_max_plans_before_reduction_parses():
    # s has 65 plans and the goal's (s) & (x0 | ... | x64) is 65 * 65 terms before reduction:
    # more than MAX_PLANS, within 16 * MAX_PLANS, and it reduces to the 65 plans {x_i}.
    assert MAX_PLANS < 65 * 65 <= 16 * MAX_PLANS
    xs = " | ".join(f"x{i}" for i in range(65))
    text = "task t\n" + "".join(f"action x{i}\n" for i in range(65)) + f"subtask s <- {xs}\ngoal <- s & ({xs})\n"
    g = tg.parse(text)
    plans = tg.plans(g)
    assert len(plans) == 65
    assert sorted(map(sorted, plans)) == sorted([[f"x{i}"] for i in range(65)])


def test_an_action_is_satisfied_only_once_done(card_graph):
    assert not tg.is_satisfied(card_graph, "take_card", [])
    assert tg.is_satisfied(card_graph, "take_card", ["take_card"])
    assert not tg.is_satisfied(card_graph, 0, ["take_red_sharpie"])  # by label
    # Its precondition holding is not enough: the action itself must have been done.
    assert not tg.is_satisfied(card_graph, "draw_lines", ["take_card", "take_red_sharpie"])
    assert tg.is_satisfied(card_graph, "draw_lines", ["take_card", "take_red_sharpie", "draw_lines"])


# --- resolve ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [True, False])
def test_resolve_refuses_a_bool(card_graph, value):
    with pytest.raises(tg.UnknownActionError, match=rf"^{value} is not an action of task 'card_making'"):
        card_graph.resolve(value)


def test_resolve_cuts_a_long_unknown_name_short(card_graph):
    with pytest.raises(tg.UnknownActionError) as info:
        card_graph.resolve("x" * 5000)
    message = str(info.value)
    assert len(message) < 400
    assert message.startswith("'" + "x" * 56 + "... is not an action of task 'card_making'")


# --- expression depth ----------------------------------------------------------------------------
def _chain(goal: str) -> str:
    """s_i <- (s_{i-1} | b_i) & c_i for i = 1..100: s100 nests 200 levels of alternating '&' and '|'."""
    lines = ["task deep", "action a0", "action z"]
    lines += [f"action {x}{i}" for i in range(1, 101) for x in "bc"]
    lines.append("subtask s0 <- a0")
    lines += [f"subtask s{i} <- (s{i - 1} | b{i}) & c{i}" for i in range(1, 101)]
    lines.append(f"goal <- {goal}")
    return "\n".join(lines) + "\n"


def test_a_requirement_of_max_depth_levels_parses_and_one_more_is_refused():
    assert MAX_DEPTH == 200
    g = tg.parse(_chain("s100"))
    assert tg.is_complete(g, ["c100", "b100"]) and not tg.is_complete(g, ["c100"])
    with pytest.raises(tg.AogValidationError, match=r"nests more than 200 levels"):
        tg.parse(_chain("s100 | z"))


# --- subtasks ------------------------------------------------------------------------------------
def test_subtasks_keep_their_declaration_order():
    g = tg.parse("task t\naction a\naction b\nsubtask zeta <- a\nsubtask alpha <- b\ngoal <- zeta & alpha\n")
    assert g.subtasks == ("zeta", "alpha")
    assert tg.satisfied_subtasks(g, ["a", "b"]) == ["zeta", "alpha"]
    t = tg.ProgressTracker(g)
    t.observe_all(["b", "a"])
    assert t.subtasks_satisfied() == ["zeta", "alpha"]
