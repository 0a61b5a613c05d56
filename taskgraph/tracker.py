"""Online state of one execution, and masking of intention distributions by it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import algorithms as alg
from .errors import ActionNotAllowedError, TaskGraphError
from .model import AndOrGraph

__all__ = ["ProgressTracker", "Violation", "restrict_distribution"]


@dataclass(frozen=True)
class Violation:
    """An observed action the graph did not allow; ``index`` is its position in the history."""

    index: int
    action: str
    reason: str

    def as_dict(self) -> dict:
        return {"index": self.index, "action": self.action, "reason": self.reason}


class ProgressTracker:
    """Follows one execution action by action.

    In strict mode an action that is not allowed raises :class:`ActionNotAllowedError`.
    In streaming mode (``strict=False``, for predicted intentions) it is recorded in
    :attr:`violations` and the tracker carries on: a non-recurring action still counts as
    done (the person did it), a repeat or a misplaced recurring action changes nothing.
    """

    def __init__(self, graph: AndOrGraph, strict: bool = True):
        if not isinstance(graph, AndOrGraph):
            raise TaskGraphError(f"ProgressTracker needs a task graph (taskgraph.load(path)); got {type(graph).__name__}")
        self.graph = graph
        self.strict = strict
        self.reset()

    def reset(self) -> None:
        """Forget everything observed: back to the start of the task."""
        self.history: list[str] = []
        self.done: set[str] = set()
        self.violations: list[Violation] = []
        self._last: str | None = None  # the latest action, while its recurring action is still owed

    # --- queries ----------------------------------------------------------
    @property
    def pending_recurring(self) -> str | None:
        """The recurring action owed right now, if the latest action was one of its triggers."""
        return self.graph.recur_after.get(self._last) if self._last else None

    def allowed_next(self) -> list[str]:
        """The actions allowed next, in label order (the owed recurring action alone, when one is owed)."""
        return alg.allowed_next(self.graph, self.done, self._last)

    @property
    def progress(self) -> float:
        """The largest fraction of any plan done so far, in [0, 1]."""
        return alg.progress(self.graph, self.done)

    @property
    def complete(self) -> bool:
        """Whether the goal holds."""
        return alg.is_complete(self.graph, self.done)

    def subtasks_satisfied(self) -> list[str]:
        """The subtasks satisfied so far, in declaration order."""
        return alg.satisfied_subtasks(self.graph, self.done)

    def allowed_mask(self) -> np.ndarray:
        """Boolean vector over ``graph.actions`` (label order): which actions may come next."""
        allowed = set(self.allowed_next())
        return np.array([a in allowed for a in self.graph.actions], dtype=bool)

    def state(self) -> dict:
        """The JSON-ready state, as ``aog query --json`` prints it."""
        return {
            "progress": self.progress,
            "allowed_next": self.allowed_next(),
            "complete": self.complete,
            "subtasks_satisfied": self.subtasks_satisfied(),
            "violations": [v.as_dict() for v in self.violations],
        }

    # --- updates ----------------------------------------------------------
    def observe(self, action: str | int) -> Violation | None:
        """Record the next action (a name or an integer label); return the violation, if any."""
        name = self.graph.resolve(action)
        reason = alg.explain_not_allowed(self.graph, name, self.done, self._last)
        violation = None
        if reason is not None:
            if self.strict:
                error = ActionNotAllowedError(
                    f"action {name!r} is not allowed after {self.history or 'the start'}: {reason}; "
                    f"allowed next: {', '.join(self.allowed_next()) or 'nothing (the task is complete)'}"
                )
                error.action, error.reason = name, reason
                raise error
            violation = Violation(len(self.history), name, reason)
            self.violations.append(violation)
        self.history.append(name)
        if name in self.graph.recurring:
            if name == self.pending_recurring:
                self._last = None
            return violation
        if name in self.done:
            return violation
        self.done.add(name)
        self._last = name if name in self.graph.recur_after else None
        return violation

    def observe_all(self, actions) -> list[Violation]:
        """:meth:`observe` each action in turn; the violations recorded (strict mode raises at the first)."""
        return [v for v in (self.observe(a) for a in actions) if v is not None]


def real_array(values) -> np.ndarray | None:
    """``values`` as a float64 array, or None for complex numbers, text and the like (the caller words the error:
    formatting it on every call would cost more than the frame's whole check)."""
    try:
        p = np.asarray(values)
    except (TypeError, ValueError):
        return None
    return p.astype(np.float64) if p.dtype.kind in "biuf" else None


def restrict_distribution(
    probs, tracker: ProgressTracker, soft: float = 0.0, keep: tuple[str, ...] = ()
) -> np.ndarray:
    """Restrict a probability vector over ``graph.actions`` to the allowed next actions.

    With ``soft=0`` (a hard mask) the allowed entries are renormalised and the rest are 0.
    With ``0 < soft < 1`` the off-graph actions share a total mass of ``soft`` (in proportion
    to their own probabilities) and the allowed ones ``1 - soft``, so a deviating person can
    still be recognised. ``keep`` names actions treated as allowed too (e.g. the one being
    performed). If no allowed action has any probability mass, the allowed actions share it
    uniformly.
    """
    if not isinstance(tracker, ProgressTracker):
        raise TaskGraphError(f"restrict_distribution needs a ProgressTracker (its state says what is allowed); "
                             f"got {type(tracker).__name__}")
    if isinstance(keep, (str, bytes)):
        keep = (keep,)
    try:
        keep = tuple(keep)
    except TypeError:
        raise TaskGraphError(f"keep must be a collection of actions (names or labels); got {keep!r}") from None
    p = real_array(probs)
    if p is None:
        raise TaskGraphError(f"probabilities must be numbers; got {probs!r:.60}")
    k = len(tracker.graph.actions)
    if p.shape != (k,):
        raise TaskGraphError(f"probabilities must have shape ({k},) for task {tracker.graph.name!r}; got {p.shape}")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise TaskGraphError("probabilities must be finite and non-negative")
    top = p.max()
    p = p / top if top > 1.0 else p  # scale (a ratio) is kept; sums of huge values would overflow
    if isinstance(soft, bool) or not isinstance(soft, (int, float, np.floating)) or not 0.0 <= soft < 1.0:
        raise TaskGraphError(f"soft must be a number in [0, 1); got {soft!r}")
    mask = tracker.allowed_mask()
    for name in keep:
        mask[tracker.graph.index[tracker.graph.resolve(name)]] = True
    if not mask.any():  # complete task: nothing is allowed; return the input normalised
        return p / p.sum() if p.sum() > 0 else np.full(k, 1.0 / k)
    inside = np.where(mask, p, 0.0)
    inside = inside / inside.sum() if inside.sum() > 0 else mask / mask.sum()
    if soft == 0.0 or mask.all():
        return inside
    outside = np.where(mask, 0.0, p)
    outside = outside / outside.sum() if outside.sum() > 0 else (~mask) / (~mask).sum()
    return (1.0 - soft) * inside + soft * outside
