"""Execution semantics of an AND-OR graph, as free functions.

Sets of done actions are bit masks over ``graph.steps`` (the non-recurring actions)
internally; the public functions take and return action names. Every derived table
(plans, the execution counts) is computed once per graph and cached on it.
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Iterator

import numpy as np

from .errors import TaskGraphError
from .model import GOAL, AndOrGraph

__all__ = [
    "MAX_DONE_SETS",
    "MAX_PLANS",
    "TooManyPlansError",
    "plans",
    "is_satisfied",
    "progress",
    "progress_of",
    "allowed_next",
    "is_complete",
    "satisfied_subtasks",
    "count_executions",
    "sample_execution",
    "iter_executions",
    "explain_not_allowed",
]


#: The most plans a task may have. Progress and the allowed next actions are computed over the plans,
#: so a task with many more (say 20 independent either-or choices: 2^20 plans) would make every query slow.
MAX_PLANS = 4096
#: The most sets of done actions that counting (and uniformly sampling) executions visits, a few seconds.
MAX_DONE_SETS = 200_000


class TooManyPlansError(TaskGraphError):
    """The task has more than :data:`MAX_PLANS` plans (the parser reports it at the goal)."""


def _where(graph: AndOrGraph) -> str:
    return f"{graph.source}: error: " if graph.source else ""


class _Analysis:
    """Bit-mask tables for one graph; built lazily and kept on the graph object."""

    def __init__(self, graph: AndOrGraph):
        self.graph = graph
        self.steps = graph.steps
        self.bit = {a: 1 << i for i, a in enumerate(self.steps)}
        self.full = (1 << len(self.steps)) - 1
        self._dnf_memo: dict[str, tuple[int, ...]] = {}
        needed = graph.goal_requires  # each precondition's actions first, so _dnf never recurses into them
        for name in graph.actions_by_dependency:
            if name in self.bit and name in needed:
                self._dnf(("act", name))
        self.plans = _minimal(self._dnf(graph.expression(GOAL)))
        self.plan_sizes = [p.bit_count() for p in self.plans]
        # Many plans over at most 64 steps: also as one uint64 array, which allowed() filters in one numpy
        # operation (4096 plans: 4.5 s instead of 21 s to count up to MAX_DONE_SETS).
        many = len(self.plans) > 32 and len(self.steps) <= 64
        self._plan_words = np.array(self.plans, dtype=np.uint64) if many else None
        self._counts: dict[int, dict[int, int]] = {}  # per mask of avoided actions: executions from a done set

    # Requirements in disjunctive normal form over bit masks, precondition closure included.
    def _dnf(self, expr: tuple) -> tuple[int, ...]:
        op = expr[0]
        if op == "true":
            return (0,)
        if op == "act":
            name = expr[1]
            if name not in self._dnf_memo:
                pre = self._dnf(self.graph.precondition(name))
                self._dnf_memo[name] = _minimal(m | self.bit[name] for m in pre)
            return self._dnf_memo[name]
        parts = [self._dnf(child) for child in expr[1]]
        if op == "or":
            return self._bounded(_minimal(m for part in parts for m in part) if sum(map(len, parts)) <= 16 * MAX_PLANS
                                 else None)
        terms: tuple[int, ...] = (0,)
        for part in parts:
            terms = self._bounded(_minimal(a | b for a in terms for b in part) if len(terms) * len(part) <= 16 * MAX_PLANS
                                  else None)
        return terms

    def _bounded(self, terms: tuple[int, ...] | None) -> tuple[int, ...]:
        """``terms``, unless there are too many (None: too many even to reduce)."""
        if terms is None or len(terms) > MAX_PLANS:
            raise TooManyPlansError(
                f"{_where(self.graph)}task {self.graph.name!r} has more than {MAX_PLANS} plans (ways to choose "
                "among its '|' alternatives); aog computes progress over its plans and supports up to "
                f"{MAX_PLANS}: merge alternatives that lead to the same result into one action"
            )
        return terms

    def holds(self, expr: tuple, done: int) -> bool:
        op = expr[0]
        if op == "true":
            return True
        if op == "act":
            return bool(done & self.bit[expr[1]])
        if op == "and":
            return all(self.holds(c, done) for c in expr[1])
        return any(self.holds(c, done) for c in expr[1])

    def complete(self, done: int) -> bool:
        return self.holds(self.graph.expression(GOAL), done)

    def progress(self, done: int) -> float:
        return max((p & done).bit_count() / size for p, size in zip(self.plans, self.plan_sizes))

    def progress_many(self, masks: list[int]) -> np.ndarray:
        """:meth:`progress` of each done set, with numpy over uint64 words when the steps fit in 64 bits
        (2^10 plans by 59049 done sets: 0.5 s instead of 9 s)."""
        if len(self.steps) > 64 or not masks or not hasattr(np, "bitwise_count"):  # bitwise_count: numpy >= 2
            return np.array([self.progress(m) for m in masks], dtype=np.float64)
        words, sizes = np.array(self.plans, dtype=np.uint64), np.array(self.plan_sizes, dtype=np.float64)
        done = np.array(masks, dtype=np.uint64)
        out = np.empty(len(done))
        chunk = max(1, (1 << 22) // len(words))  # done sets at a time: a few million (set, plan) pairs
        for start in range(0, len(done), chunk):
            overlap = np.bitwise_count(done[start : start + chunk, None] & words[None, :])  # (chunk, plans)
            out[start : start + chunk] = (overlap / sizes).max(axis=1)
        return out

    def allowed(self, done: int) -> list[str]:
        """Non-recurring actions allowed after ``done`` (the recurring rule is the caller's)."""
        if self.complete(done):
            return []
        if self._plan_words is not None:
            words, d = self._plan_words, np.uint64(done)
            fitting = words[(words & d) == d]
            in_plan = int(np.bitwise_or.reduce(fitting if fitting.size else words))
        else:
            in_plan = 0
            for p in [p for p in self.plans if p & done == done] or self.plans:
                in_plan |= p
        return [
            a
            for a in self.steps
            if not done & self.bit[a] and in_plan & self.bit[a] and self.holds(self.graph.precondition(a), done)
        ]

    def count(self, done: int, avoid: int = 0) -> int:
        """Number of executions that complete the task from ``done`` without an action of ``avoid``
        (memoised over done sets).

        Depth-first with an explicit stack, so a long sequential task does not exhaust Python's.
        """
        counts = self._counts.setdefault(avoid, {})
        nexts: dict[int, list[int] | None] = {}  # of the done sets on the stack: those one step on (None: complete)
        found = {done} - counts.keys()  # reached but not yet counted: the limit counts them, so a wide task
        stack = [done]                  # is refused after a few hundred steps, not after 200000
        while stack:
            top = stack[-1]
            if top in counts:
                stack.pop()
                continue
            if top not in nexts:
                nexts[top] = None if self.complete(top) else [
                    top | self.bit[a] for a in self.allowed(top) if not avoid & self.bit[a]]
                todo = [n for n in nexts[top] or () if n not in counts]
                found.update(todo)
                if len(counts) + len(found) > MAX_DONE_SETS:
                    raise TaskGraphError(
                        f"{_where(self.graph)}task {self.graph.name!r} reaches more than {MAX_DONE_SETS} sets of "
                        "done actions (many actions that may happen in any order): too many to count its "
                        "executions or sample them uniformly"
                    )
                if todo:
                    stack.extend(todo)
                    continue
            after = nexts.pop(top)
            counts[top] = 1 if after is None else sum(counts[n] for n in after)
            found.discard(top)
            stack.pop()
        return counts[done]

    def mask(self, names: Iterable[str]) -> int:
        m = 0
        for name in names:
            m |= self.bit.get(name, 0)
        return m

    def names(self, mask: int) -> frozenset[str]:
        return frozenset(a for a in self.steps if mask & self.bit[a])


def _minimal(masks: Iterable[int]) -> tuple[int, ...]:
    """Drop duplicates and every mask that contains another (absorption: a | a&b = a)."""
    unique = sorted(set(masks), key=lambda m: (m.bit_count(), m))
    kept: list[int] = []
    for m in unique:
        if not any(k & m == k for k in kept):
            kept.append(m)
    return tuple(kept)


def _analysis(graph: AndOrGraph) -> _Analysis:
    cached = graph.__dict__.get("_analysis")
    if cached is None:
        cached = graph.__dict__["_analysis"] = _Analysis(graph)
    return cached


def _done_names(graph: AndOrGraph, done: Iterable[str]) -> set[str]:
    """The done actions as names (names or integer labels accepted); a bare string is refused, not spelt out."""
    if isinstance(done, (str, bytes)):
        raise TaskGraphError(f"done must be a collection of actions, not the string {done!r}: write [{done!r}]")
    return {graph.resolve(a) for a in done}


def _done_mask(graph: AndOrGraph, done: Iterable[str]) -> int:
    return _analysis(graph).mask(_done_names(graph, done))


def plans(graph: AndOrGraph) -> list[frozenset[str]]:
    """Every plan: a minimal set of non-recurring actions that satisfies the goal, preconditions included."""
    an = _analysis(graph)
    return [an.names(p) for p in an.plans]


def is_satisfied(graph: AndOrGraph, node: str, done: Iterable[str]) -> bool:
    """Whether an action (name or label), a subtask or the goal (``GOAL``) is satisfied once ``done`` are performed.

    Raises :class:`UnknownActionError` for a name that is none of these, and :class:`TaskGraphError` for
    a recurring action, which is never done once and for all (it is owed after each of its triggers).
    """
    an = _analysis(graph)
    mask = _done_mask(graph, done)
    if node != GOAL and node not in graph.subtasks:
        node = graph.resolve(node)  # an action, or UnknownActionError
        if node in graph.recurring:
            raise TaskGraphError(f"{node!r} is a recurring action: it is owed after each of its triggers, never "
                                 "done once and for all, so it is not satisfied or unsatisfied (ask "
                                 "ProgressTracker.pending_recurring whether it is owed now)")
        return bool(mask & an.bit[node])
    return an.holds(graph.expression(node), mask)


def is_complete(graph: AndOrGraph, done: Iterable[str]) -> bool:
    """Whether the goal's expression holds once ``done`` (names or labels) are performed."""
    return _analysis(graph).complete(_done_mask(graph, done))


def progress(graph: AndOrGraph, done: Iterable[str]) -> float:
    """max over plans P of |P ∩ done| / |P|: 0 at the start, 1 exactly when the goal holds."""
    return _analysis(graph).progress(_done_mask(graph, done))


def progress_of(graph: AndOrGraph, done_sets: Iterable[Iterable[str]]) -> np.ndarray:
    """:func:`progress` after each of ``done_sets`` (names or labels), as a float64 array."""
    an = _analysis(graph)
    return an.progress_many([_done_mask(graph, done) for done in done_sets])


def satisfied_subtasks(graph: AndOrGraph, done: Iterable[str]) -> list[str]:
    """The subtasks whose expression holds once ``done`` (names or labels) are performed, in declaration order."""
    mask = _done_mask(graph, done)
    an = _analysis(graph)
    return [s for s in graph.subtasks if an.holds(graph.expression(s), mask)]


def allowed_next(graph: AndOrGraph, done: Iterable[str], last: str | None = None) -> list[str]:
    """Actions allowed next, in label order, after ``done`` with ``last`` the latest action.

    When ``last`` triggers a recurring action, that action alone is allowed.
    """
    if last is not None and graph.resolve(last) in graph.recur_after:
        return [graph.recur_after[graph.resolve(last)]]
    return _analysis(graph).allowed(_done_mask(graph, done))


def explain_not_allowed(graph: AndOrGraph, action: str, done: Iterable[str], last: str | None = None) -> str | None:
    """Why ``action`` may not come next (``None`` when it may): the missing precondition, and so on."""
    an = _analysis(graph)
    action = graph.resolve(action)
    done = _done_names(graph, done)
    last = None if last is None else graph.resolve(last)
    mask = _done_mask(graph, done)
    if action in allowed_next(graph, done, last):
        return None
    if last is not None and last in graph.recur_after:
        return f"{graph.recur_after[last]!r} must come right after {last!r}"
    if action in graph.recurring:
        triggers = ", ".join(graph.node(action).triggers)
        return f"recurring action {action!r} may only follow one of its triggers ({triggers})"
    if action in done:
        return f"{action!r} was already done"
    if an.complete(mask):
        return "the task is already complete"
    pre = graph.precondition(action)
    if not an.holds(pre, mask):
        terms = an._dnf(pre)
        missing = min((t & ~mask for t in terms), key=lambda m: (m.bit_count(), m))
        names = [a for a in an.steps if missing & an.bit[a]]
        others = "" if len(terms) == 1 else f" (the least missing of {len(terms)} alternatives)"
        return f"the precondition of {action!r} is not satisfied: missing {', '.join(names)}{others}"
    return f"{action!r} belongs to no plan that contains what was done"


def count_executions(graph: AndOrGraph, avoid: Iterable[str] = ()) -> int:
    """Number of complete executions (recurring actions implied, not counted), by DP over done sets.

    With ``avoid``, only those without any of these actions; an execution with a trigger of an
    avoided recurring action contains that action, so it is not counted either.
    """
    an = _analysis(graph)
    return an.count(0, _avoid_mask(graph, avoid))


def _avoid_mask(graph: AndOrGraph, avoid: Iterable[str]) -> int:
    """The non-recurring actions an execution may not contain to avoid ``avoid``: those
    named, and the triggers of a recurring action named."""
    names = _done_names(graph, avoid)
    triggers = [t for t, r in graph.recur_after.items() if r in names]
    return _analysis(graph).mask([*names, *triggers])


def _with_recurring(graph: AndOrGraph, steps: Iterable[str]) -> list[str]:
    out = []
    for a in steps:
        out.append(a)
        if a in graph.recur_after:
            out.append(graph.recur_after[a])
    return out


def sample_execution(graph: AndOrGraph, rng=None, recurring: bool = True, avoid: Iterable[str] = ()) -> list[str]:
    """One complete execution drawn uniformly at random among all of them (among those without
    an action of ``avoid``, when given; see :func:`count_executions`).

    Each step is chosen with probability count(after it) / count(now), so every complete
    execution has probability 1 / count_executions(graph). Recurring actions are inserted
    after their triggers unless ``recurring=False``. ``rng`` is a :class:`random.Random`, a
    :class:`numpy.random.Generator` (one draw seeds a ``random.Random``), an integer seed or None.
    """
    if isinstance(rng, np.random.Generator):
        rng = random.Random(int(rng.integers(2**63)))
    elif rng is not None and not isinstance(rng, random.Random) and (
            isinstance(rng, bool) or not isinstance(rng, (int, np.integer))):
        raise TaskGraphError(f"rng must be a random.Random, a numpy Generator, an integer seed or None; got {rng!r}")
    rng = rng if isinstance(rng, random.Random) else random.Random(None if rng is None else int(rng))
    an = _analysis(graph)
    avoided = _avoid_mask(graph, avoid)
    done, steps = 0, []
    while not an.complete(done):
        options = [a for a in an.allowed(done) if not avoided & an.bit[a]]
        weights = [an.count(done | an.bit[a], avoided) for a in options]
        if not options or sum(weights) == 0:
            without = f" without {', '.join(sorted(_done_names(graph, avoid)))}" if avoided else ""
            raise TaskGraphError(f"task {graph.name!r} has no complete execution{without}")
        pick = rng.choices(options, weights=weights)[0]
        steps.append(pick)
        done |= an.bit[pick]
    return _with_recurring(graph, steps) if recurring else steps


def iter_executions(graph: AndOrGraph, recurring: bool = True) -> Iterator[list[str]]:
    """Every complete execution, lazily, in depth-first label order."""
    an = _analysis(graph)
    stack: list[tuple[int, list[str]]] = [(0, [])]
    while stack:
        done, steps = stack.pop()
        if an.complete(done):
            yield _with_recurring(graph, steps) if recurring else list(steps)
            continue
        for a in reversed(an.allowed(done)):
            stack.append((done | an.bit[a], steps + [a]))
