"""More property tests over random task graphs: richer sources (explicit labels, descriptions with
escapes, subtasks inside preconditions and subtasks, split recur statements, keyword-like names),
brute-force enumeration of executions through the strict tracker, progress along every execution,
the many-plans (numpy) path of allowed_next, and malformed text."""

from __future__ import annotations

import itertools
import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import taskgraph as tg
from taskgraph.model import GOAL

# Names that come close to the keywords, so the lexer's keyword/name split is exercised.
NAME_POOL = ["a", "b", "c", "d", "e", "f", "goal_", "task2", "after_x", "_", "Action", "recurs", "x9", "subtasks",
             "goalgoal", "A_B"]
TEXT_ALPHABET = st.sampled_from(list('ab "\\#<-&|()=é€ \t') + ["\u00e9", "x"])


def expr_strategy(draw, pool, depth):
    if depth == 0 or len(pool) == 1 or draw(st.booleans()):
        return ("act", draw(st.sampled_from(pool)))
    op = draw(st.sampled_from(["and", "or"]))
    return (op, [expr_strategy(draw, pool, depth - 1) for _ in range(draw(st.integers(2, 3)))])


def refs(expr):
    if expr[0] == "act":
        return {expr[1]}
    return set().union(*(refs(c) for c in expr[1]))


@st.composite
def rich_specs(draw, max_actions=6):
    n = draw(st.integers(2, max_actions))
    names = draw(st.lists(st.sampled_from(NAME_POOL), min_size=n, max_size=n, unique=True))
    labels = None
    if draw(st.booleans()):
        labels = draw(st.lists(st.integers(0, 2**31 - 1), min_size=n + 2, max_size=n + 2, unique=True))
    descs = {a: draw(st.one_of(st.none(), st.text(TEXT_ALPHABET, max_size=6))) for a in names + ["<task>"]}
    # subtasks s0, s1: s_k over actions (and the earlier subtask); 'rank' of a subtask = max index of its actions
    subs, rank = {}, {}
    for k in range(draw(st.integers(0, 2))):
        pool = names + list(subs)
        e = expr_strategy(draw, pool, 2)
        subs[f"s{k}"] = e
        rank[f"s{k}"] = max((rank.get(r, names.index(r) if r in names else -1) for r in refs(e)), default=-1)
    pre = {}
    for i, a in enumerate(names):
        if i and draw(st.booleans()):
            pool = names[:i] + [s for s in subs if rank[s] < i]
            pre[a] = expr_strategy(draw, pool, 2)
    goal = expr_strategy(draw, names + list(subs), 2)
    # recurring actions: r0 (and maybe r1), disjoint trigger sets, r0's triggers maybe split in two statements
    recur = {}
    free = list(names)
    for j in range(draw(st.integers(0, 2))):
        trig = draw(st.lists(st.sampled_from(free), unique=True, min_size=1, max_size=3)) if free else []
        if not trig:
            break
        free = [a for a in free if a not in trig]
        recur[f"r{j}"] = trig
    split = draw(st.booleans())
    return {"names": names, "labels": labels, "descs": descs, "subs": subs, "pre": pre, "goal": goal,
            "recur": recur, "split": split}


def text(expr):
    if expr[0] == "act":
        return expr[1]
    return "(" + (" & " if expr[0] == "and" else " | ").join(text(c) for c in expr[1]) + ")"


def quote(s):
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def rich_source(spec, rng):
    all_actions = spec["names"] + list(spec["recur"])
    decl = []
    for i, a in enumerate(all_actions):
        label = f" = {spec['labels'][i]}" if spec["labels"] else ""
        d = spec["descs"].get(a)
        decl.append(f"action {a}{label}" + (f" {quote(d)}" if d is not None else ""))
    rest = [f"{a} <- {text(e)}" for a, e in spec["pre"].items()]
    rest += [f"subtask {s} <- {text(e)}" for s, e in spec["subs"].items()]
    rest.append(f"goal <- {text(spec['goal'])}")
    for r, trig in spec["recur"].items():
        if spec["split"] and len(trig) > 1:
            rest.append(f"recur {r} after {trig[0]}")
            rest.append(f"recur {r} after {', '.join(trig[1:])}")
        else:
            rest.append(f"recur {r} after {', '.join(trig)}")
    rng.shuffle(rest)
    rng.shuffle(decl)  # declaration order does not matter either (labels are explicit or follow this order)
    td = spec["descs"]["<task>"]
    head = "task rand" + (f" {quote(td)}" if td is not None else "")
    return head + "\n# a comment\n" + "\n".join(decl + rest) + "\n", decl


# --- the spec, read literally --------------------------------------------------------------------


def holds(spec, expr, done):
    if expr[0] == "act":
        name = expr[1]
        return holds(spec, spec["subs"][name], done) if name in spec["subs"] else name in done
    parts = [holds(spec, c, done) for c in expr[1]]
    return all(parts) if expr[0] == "and" else any(parts)


def pre_holds(spec, a, done):
    return a not in spec["pre"] or holds(spec, spec["pre"][a], done)


def brute_plans(spec):
    names = spec["names"]
    closed = [set(c) for k in range(len(names) + 1) for c in itertools.combinations(names, k)
              if holds(spec, spec["goal"], set(c)) and all(pre_holds(spec, a, set(c)) for a in c)]
    return [p for p in closed if not any(q < p for q in closed)]


def subsets(items):
    return itertools.chain.from_iterable(itertools.combinations(items, k) for k in range(len(items) + 1))


SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(spec=rich_specs(), seed=st.integers(0, 1000))
def test_rich_sources_parse_as_the_spec_reads_them_and_round_trip(spec, seed):
    src, _ = rich_source(spec, random.Random(seed))
    g = tg.parse(src)
    again = tg.parse(tg.to_aog(g))
    assert tg.to_aog(again) == tg.to_aog(g) and again.canonical_hash == g.canonical_hash
    # labels, descriptions, recurring triggers survive
    assert again.labels == g.labels and again.actions == g.actions
    if spec["labels"]:
        all_actions = spec["names"] + list(spec["recur"])
        assert g.labels == dict(zip(all_actions, spec["labels"]))
    assert again.description == g.description == (spec["descs"]["<task>"] or "")
    for a in spec["names"] + list(spec["recur"]):
        assert again.node(a).description == g.node(a).description == (spec["descs"].get(a) or "")
    assert {r: set(g.node(r).triggers) for r in g.recurring} == {r: set(t) for r, t in spec["recur"].items()}
    assert {r: set(again.node(r).triggers) for r in again.recurring} == {r: set(t) for r, t in spec["recur"].items()}
    assert set(g.subtasks) == set(again.subtasks) == set(spec["subs"])
    # every requirement means what the spec says, in both graphs
    for done in map(set, subsets(spec["names"])):
        for graph in (g, again):
            assert tg.is_satisfied(graph, GOAL, done) == holds(spec, spec["goal"], done)
            for s, e in spec["subs"].items():
                assert tg.is_satisfied(graph, s, done) == holds(spec, e, done)
            for a in spec["names"]:
                an, mask = tg.algorithms._analysis(graph), tg.algorithms._done_mask(graph, done)
                assert an.holds(graph.precondition(a), mask) == pre_holds(spec, a, done)
    assert sorted(map(sorted, tg.plans(g))) == sorted(map(sorted, brute_plans(spec)))


def accepted_by_strict_tracker(g, seq):
    """Whether a strict tracker accepts every action of seq, the goal holding after the last one only."""
    tracker = tg.ProgressTracker(g, strict=True)
    for a in seq:
        if tracker.complete and tracker.pending_recurring is None:
            return False  # the execution went on past completion
        try:
            tracker.observe(a)
        except tg.ActionNotAllowedError:
            return False
    return tracker.complete and tracker.pending_recurring is None


@SETTINGS
@given(spec=rich_specs(max_actions=5), seed=st.integers(0, 1000))
def test_count_equals_brute_force_enumeration_of_accepted_orders(spec, seed):
    src, _ = rich_source(spec, random.Random(seed))
    g = tg.parse(src)
    accepted = []
    for k in range(len(g.steps) + 1):
        for order in itertools.permutations(g.steps, k):
            full = list(order)
            with_rec = []
            for a in full:
                with_rec.append(a)
                if a in g.recur_after:
                    with_rec.append(g.recur_after[a])
            if accepted_by_strict_tracker(g, with_rec):
                accepted.append(with_rec)
    assert tg.count_executions(g) == len(accepted)
    assert sorted(map(tuple, tg.iter_executions(g))) == sorted(map(tuple, accepted))
    # a recurring action anywhere but right after its trigger is refused
    for seq in accepted:
        for r in g.recurring:
            for i in range(len(seq) + 1):
                bad = seq[:i] + [r] + seq[i:]
                if i > 0 and seq[i - 1] in g.node(r).triggers:
                    continue
                assert not accepted_by_strict_tracker(g, bad)


@SETTINGS
@given(spec=rich_specs(), seed=st.integers(0, 1000))
def test_progress_along_every_execution_is_monotone_and_one_exactly_at_the_end(spec, seed):
    src, _ = rich_source(spec, random.Random(seed))
    g = tg.parse(src)
    plans = brute_plans(spec)
    for run in itertools.islice(tg.iter_executions(g), 200):
        tracker = tg.ProgressTracker(g, strict=True)
        previous = 0.0
        assert tracker.progress == 0.0
        done_sets = [set()]
        for i, a in enumerate(run):
            tracker.observe(a)
            p = tracker.progress
            assert previous <= p <= 1.0
            previous = p
            rest = run[i + 1:]
            assert (p == 1.0) == all(x in g.recurring for x in rest) == tracker.complete
            done = set(tracker.done)
            done_sets.append(done)
            assert p == max(len(P & done) / len(P) for P in plans)
        assert list(tg.algorithms.progress_of(g, done_sets)) == [tg.progress(g, d) for d in done_sets]


@SETTINGS
@given(spec=rich_specs(), seed=st.integers(0, 1000), data=st.data())
def test_allowed_next_never_leads_to_a_dead_end(spec, seed, data):
    """Every allowed action of a reachable state leaves a completion possible (count > 0)."""
    src, _ = rich_source(spec, random.Random(seed))
    g = tg.parse(src)
    an = tg.algorithms._analysis(g)
    tracker = tg.ProgressTracker(g, strict=True)
    while not (tracker.complete and tracker.pending_recurring is None):
        allowed = tracker.allowed_next()
        assert allowed, f"stuck after {tracker.history}"
        for a in allowed:
            if a in g.steps:
                assert an.count(an.mask(tracker.done | {a})) > 0
            assert tg.explain_not_allowed(g, a, tracker.done, tracker._last) is None
        for a in g.actions:
            if a not in allowed:
                assert tg.explain_not_allowed(g, a, tracker.done, tracker._last) is not None
        tracker.observe(data.draw(st.sampled_from(allowed)))


# --- many plans: the numpy path of allowed() (more than 32 plans) ----------------------------------


@st.composite
def wide_specs(draw):
    """goal <- (x0 | y0 [| z0]) & (x1 | y1) & ...: 2^6 = 64+ plans, plus a few preconditions."""
    groups = draw(st.integers(6, 7))
    names, goal_parts, pre = [], [], {}
    for i in range(groups):
        alts = [f"x{i}", f"y{i}"] + ([f"z{i}"] if draw(st.booleans()) and i < 2 else [])
        names += alts
        goal_parts.append(("or", [("act", a) for a in alts]) if len(alts) > 1 else ("act", alts[0]))
    for i in range(1, groups):  # an alternative of group i may need all of an earlier group's choices
        if draw(st.integers(0, 2)) == 0:
            j = draw(st.integers(0, i - 1))
            alts = [a for a in names if a[1:] == str(j)]
            pre[draw(st.sampled_from([a for a in names if a[1:] == str(i)]))] = ("or", [("act", a) for a in alts])
    return {"names": names, "labels": None, "descs": {"<task>": None}, "subs": {}, "pre": pre,
            "goal": ("and", goal_parts), "recur": {}, "split": False}


def brute_allowed(spec, plans, done):
    if holds(spec, spec["goal"], done):
        return []
    fitting = [p for p in plans if done <= p] or plans
    return [a for a in spec["names"] if a not in done and pre_holds(spec, a, done) and any(a in p for p in fitting)]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=wide_specs(), seed=st.integers(0, 1000), data=st.data())
def test_allowed_next_with_many_plans_matches_the_spec(spec, seed, data):
    g = tg.parse(rich_source(spec, random.Random(seed))[0])
    plans = brute_plans(spec)
    assert len(tg.plans(g)) == len(plans)
    assert len(plans) > 32  # the numpy path
    tracker = tg.ProgressTracker(g, strict=False)
    for _ in range(len(g.actions) + 2):
        assert set(tracker.allowed_next()) == set(brute_allowed(spec, plans, tracker.done))
        assert tracker.progress == max(len(P & tracker.done) / len(P) for P in plans)
        tracker.observe(data.draw(st.sampled_from(g.actions)))  # any action: off-graph too


# --- malformed text -------------------------------------------------------------------------------

VALID = """task t "T"
action a = 0 "A"
action b = 1
action r = 2
b <- a | (a & b)
subtask s "S" <- a & b
goal <- s
recur r after a
"""

TOKENS = ["task", "action", "subtask", "goal", "recur", "after", "<-", "&", "|", "(", ")", ",", "=", '"',
          "\\", "#", "\n", " ", "a", "b", "zz", "0", "99999999999", "\t", "\r", "-", "<", "é", "\x00", "\u2028"]


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_malformed_text_raises_a_located_task_graph_error_only(data):
    text = VALID
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["insert", "delete", "replace"]))
        i = data.draw(st.integers(0, len(text)))
        j = min(len(text), i + data.draw(st.integers(1, 5)))
        tok = data.draw(st.sampled_from(TOKENS))
        text = text[:i] + tok + text[i:] if op == "insert" else text[:i] + text[j:] if op == "delete" \
            else text[:i] + tok + text[j:]
    try:
        g = tg.parse(text, "m.aog")
    except tg.AogError as exc:
        lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
        assert exc.diagnostics
        for d in exc.diagnostics:
            assert d.line is not None and 1 <= d.line <= len(lines), (d, text)
            assert d.column is not None and 1 <= d.column <= len(lines[d.line - 1]) + 1, (d, text)
            assert d.render().startswith(f"m.aog:{d.line}:{d.column}: ")
        assert str(exc)
    except tg.TaskGraphError:
        raise AssertionError(f"a TaskGraphError that is not an AogError (no location) for {text!r}")
    else:
        # it parsed: then it round-trips
        assert tg.to_aog(tg.parse(tg.to_aog(g))) == tg.to_aog(g)


@settings(max_examples=300, deadline=None)
@given(text=st.lists(st.sampled_from(TOKENS), max_size=25).map("".join))
def test_token_soup_raises_a_located_task_graph_error_only(text):
    try:
        tg.parse(text, "m.aog")
    except tg.AogError as exc:
        lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
        for d in exc.diagnostics:
            assert d.line is not None and 1 <= d.line <= len(lines), (d, text)
            assert d.column is not None and 1 <= d.column <= len(lines[d.line - 1]) + 1, (d, text)


# --- canonical text: a fixed point, and blind to operand order and duplicated alternatives ---------


def shuffled_text(expr, rng):
    """``expr`` as text with every operator's operands in a random order."""
    if expr[0] == "act":
        return expr[1]
    parts = [shuffled_text(c, rng) for c in expr[1]]
    rng.shuffle(parts)
    return "(" + (" & " if expr[0] == "and" else " | ").join(parts) + ")"


def with_duplicates(expr, rng):
    """Randomly replace sub-expressions X by (X | X') or (X & X'), X' a reordered copy: the same requirement."""
    if expr[0] != "act":
        expr = (expr[0], [with_duplicates(c, rng) for c in expr[1]])
    if rng.random() < 0.4:
        return (rng.choice(["and", "or"]), [expr, expr])
    return expr


@settings(max_examples=300, deadline=None)
@given(spec=rich_specs(max_actions=4), seed=st.integers(0, 10_000))
def test_canonical_text_is_a_fixed_point_and_ignores_operand_order_and_duplicates(spec, seed):
    rng = random.Random(seed)
    g = tg.parse(rich_source(spec, rng)[0])
    goal2 = with_duplicates(spec["goal"], rng)
    variant = dict(spec, goal=goal2)
    src2 = rich_source(variant, random.Random(seed))[0].replace(f"goal <- {text(goal2)}",
                                                                  f"goal <- {shuffled_text(goal2, rng)}")
    g2 = tg.parse(src2)
    for graph in (g, g2):
        again = tg.parse(tg.to_aog(graph))
        assert tg.to_aog(again) == tg.to_aog(graph), (tg.to_aog(graph), tg.to_aog(again))
    # the same requirement: the same goal for every done set
    for done in map(set, subsets(spec["names"])):
        assert tg.is_satisfied(g2, GOAL, done) == tg.is_satisfied(g, GOAL, done)
    assert tg.to_aog(g2) == tg.to_aog(g)  # operand order and duplicated alternatives leave no trace


def test_a_collapsed_duplicate_alternative_merges_into_its_parent():
    """c & (b & d | d & b): the duplicated alternative collapses to 'b & d', which must merge into the
    outer '&' as the parser flattens it ('b & c & d'), not sort as one operand ('b & d & c', whose
    re-parse gave another text and another canonical hash)."""
    g = tg.parse("task t\naction b\naction c\naction d\ngoal <- c & (b & d | d & b)\n")
    again = tg.parse(tg.to_aog(g))
    assert tg.to_aog(again) == tg.to_aog(g)
    assert again.canonical_hash == g.canonical_hash
