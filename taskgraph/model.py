"""The AND-OR graph of a task: a typed wrapper around a ``networkx.DiGraph``.

Nodes
-----
- actions (id = the action's name; ``kind=ACTION``, ``label``, ``description``, ``recurring``,
  ``triggers`` for a recurring action),
- subtasks (id = name; ``kind=SUBTASK``, ``description``),
- the goal (id ``GOAL``; ``kind=GOAL``),
- internal ``AND`` / ``OR`` nodes (ids such as ``"&3"`` and ``"|4"``, which no name can be).

Edges run from a requirement to its dependent: ``b -> a`` for ``a <- b``, and for
``a <- b & c`` the edges ``b -> &1``, ``c -> &1``, ``&1 -> a``. An action, a subtask and
the goal each have at most one predecessor: the root of their expression. Recurring
rules are node attributes, not edges, so every edge means "is required by".
"""

from __future__ import annotations

import enum
import hashlib
import numbers
from dataclasses import dataclass
from functools import cached_property

import networkx as nx

from .errors import TaskGraphError, UnknownActionError

__all__ = ["AndOrGraph", "NodeKind", "Node", "GOAL", "MAX_DEPTH", "ExpressionTooDeepError"]

GOAL = "<goal>"

#: The most levels of alternating ``&`` and ``|`` a requirement may have once its subtasks are
#: expanded (the evaluators recurse over them; Python's stack holds about a thousand frames).
MAX_DEPTH = 200


class ExpressionTooDeepError(TaskGraphError):
    """A requirement nests more than :data:`MAX_DEPTH` levels once its subtasks are expanded."""

    def __init__(self, node: str, graph: AndOrGraph):
        self.node = node
        where = f"{graph.source}: error: " if graph.source else ""
        what = "the goal" if node == GOAL else repr(node)
        super().__init__(f"{where}the requirement of {what} nests more than {MAX_DEPTH} levels of alternating "
                         "'&' and '|' once its subtasks are expanded")


class NodeKind(enum.Enum):
    """What a node of the graph is: a named action, subtask or the goal, or an AND / OR junction."""

    ACTION = "action"
    SUBTASK = "subtask"
    GOAL = "goal"
    AND = "and"
    OR = "or"


@dataclass(frozen=True)
class Node:
    """A read-only view of one node's attributes."""

    id: str
    kind: NodeKind
    description: str = ""
    label: int | None = None
    recurring: bool = False
    triggers: tuple[str, ...] = ()
    line: int | None = None


class AndOrGraph:
    """A task's AND-OR graph.

    ``graph`` is the underlying ``nx.DiGraph`` and the single source of truth; every
    other attribute here is derived from it and cached. Treat the graph as frozen
    once built.
    """

    def __init__(self, graph: nx.DiGraph):
        self.graph = graph

    # --- identity ---------------------------------------------------------
    @property
    def name(self) -> str:
        return self.graph.graph["name"]

    @property
    def description(self) -> str:
        return self.graph.graph.get("description", "")

    @property
    def source(self) -> str | None:
        """The file the graph was parsed from, if any."""
        return self.graph.graph.get("source")

    def node(self, node_id: str) -> Node:
        data = self.graph.nodes[node_id]
        return Node(
            id=node_id,
            kind=data["kind"],
            description=data.get("description", ""),
            label=data.get("label"),
            recurring=data.get("recurring", False),
            triggers=tuple(data.get("triggers", ())),
            line=data.get("line"),
        )

    # --- actions and labels -----------------------------------------------
    @cached_property
    def actions(self) -> tuple[str, ...]:
        """Every action, in increasing label order: index ``i`` of a probability vector is ``actions[i]``."""
        names = [n for n, d in self.graph.nodes(data=True) if d["kind"] is NodeKind.ACTION]
        return tuple(sorted(names, key=lambda n: self.graph.nodes[n]["label"]))

    @cached_property
    def labels(self) -> dict[str, int]:
        """Action name -> integer label used in recorded data."""
        return {a: self.graph.nodes[a]["label"] for a in self.actions}

    @cached_property
    def index(self) -> dict[str, int]:
        """Action name -> position in :attr:`actions` (the class index of a predictor)."""
        return {a: i for i, a in enumerate(self.actions)}

    @cached_property
    def recurring(self) -> tuple[str, ...]:
        return tuple(a for a in self.actions if self.graph.nodes[a].get("recurring"))

    @cached_property
    def steps(self) -> tuple[str, ...]:
        """The non-recurring actions, in label order: the ones an execution counts."""
        return tuple(a for a in self.actions if not self.graph.nodes[a].get("recurring"))

    @cached_property
    def recur_after(self) -> dict[str, str]:
        """Trigger action -> the recurring action that must follow it."""
        return {t: r for r in self.recurring for t in self.graph.nodes[r]["triggers"]}

    @cached_property
    def subtasks(self) -> tuple[str, ...]:
        """Subtasks in declaration order."""
        names = [n for n, d in self.graph.nodes(data=True) if d["kind"] is NodeKind.SUBTASK]
        return tuple(sorted(names, key=lambda n: self.graph.nodes[n].get("order", 0)))

    def resolve(self, action: str | int) -> str:
        """Return the action's name given its name or its integer label.

        Raises :class:`UnknownActionError` naming the task's actions otherwise.
        """
        if isinstance(action, str) and action in self.labels:
            return action
        by_label = {v: k for k, v in self.labels.items()}
        if isinstance(action, numbers.Integral) and not isinstance(action, bool) and int(action) in by_label:
            return by_label[int(action)]
        text = action.strip() if isinstance(action, str) else ""
        # labels are written in ASCII digits; int() refuses thousands of them, and no label has more than 10
        if text.isascii() and text.isdigit() and len(text) <= 20 and int(text) in by_label:
            return by_label[int(text)]
        raise UnknownActionError(
            f"{_shown(action)} is not an action of task {self.name!r}; "
            f"expected one of: {', '.join(f'{a} (={self.labels[a]})' for a in self.actions)}"
        )

    # --- expressions ------------------------------------------------------
    def requirement(self, node_id: str) -> str | None:
        """The root of the expression that ``node_id`` (an action, subtask or the goal) depends on."""
        preds = list(self.graph.predecessors(node_id))
        return preds[0] if preds else None

    @cached_property
    def goal_requires(self) -> frozenset[str]:
        """The nodes the goal depends on, directly or through preconditions and subtasks."""
        return frozenset(nx.ancestors(self.graph, GOAL))

    @cached_property
    def actions_by_dependency(self) -> tuple[str, ...]:
        """The actions, each after every action its precondition names (a topological order)."""
        return tuple(n for n in nx.topological_sort(self.graph) if self.graph.nodes[n]["kind"] is NodeKind.ACTION)

    @cached_property
    def _compiled(self) -> dict[str, tuple]:
        """Each named node's requirement as a nested tuple over action names.

        ``("act", name)``, ``("and", children)``, ``("or", children)`` or ``("true",)``;
        subtasks are expanded in place, and an ``and`` (``or``) directly inside another is merged
        into it, so a chain of subtasks adds no depth. Built once, in dependency order (no
        recursion, however long the chains), so evaluation never walks the DiGraph. Raises
        :class:`ExpressionTooDeepError` past :data:`MAX_DEPTH` levels of alternating ``&``/``|``.
        """
        memo: dict[str, tuple] = {}  # each node as an operand
        depth: dict[str, int] = {}
        for node_id in nx.topological_sort(self.graph):  # edges run from requirements to dependents
            kind = self.graph.nodes[node_id]["kind"]
            if kind is NodeKind.ACTION:
                memo[node_id], depth[node_id] = ("act", node_id), 0
            elif kind in (NodeKind.AND, NodeKind.OR):
                tag = "and" if kind is NodeKind.AND else "or"
                children: list[tuple] = []
                level = 0
                for p in sorted(self.graph.predecessors(node_id)):
                    child = memo[p]
                    children.extend(child[1] if child[0] == tag else (child,))
                    level = max(level, depth[p] - (child[0] == tag))
                memo[node_id], depth[node_id] = (tag, tuple(children)), level + 1
            else:  # subtask or goal: its requirement
                req = self.requirement(node_id)
                memo[node_id] = memo[req] if req is not None else ("true",)
                depth[node_id] = depth[req] if req is not None else 0
        compiled = {}
        for node_id, data in self.graph.nodes(data=True):
            root = None
            if data["kind"] is NodeKind.ACTION:
                root = self.requirement(node_id)
                compiled[node_id] = memo[root] if root is not None else ("true",)
            elif data["kind"] in (NodeKind.SUBTASK, NodeKind.GOAL):
                root = node_id
                compiled[node_id] = memo[node_id]
            if root is not None and depth[root] > MAX_DEPTH:
                raise ExpressionTooDeepError(node_id, self)
        return compiled

    def precondition(self, action: str) -> tuple:
        """The action's precondition as a nested tuple (``("true",)`` when it has none)."""
        return self._compiled[action]

    def expression(self, node_id: str) -> tuple:
        """A subtask's or the goal's expression as a nested tuple over actions."""
        return self._compiled[node_id]

    # --- canonical form ----------------------------------------------------
    @cached_property
    def canonical_text(self) -> str:
        """The graph as ``.aog`` text in a fixed order; comments and layout do not affect it."""
        from .render import to_aog

        return to_aog(self)

    @cached_property
    def canonical_hash(self) -> str:
        """``sha256:`` of :attr:`canonical_text`: identifies the task a dataset or model belongs to."""
        return "sha256:" + hashlib.sha256(self.canonical_text.encode()).hexdigest()

    @cached_property
    def accepted_hashes(self) -> frozenset[str]:
        """The hashes a dataset or model of this graph may carry: :attr:`canonical_hash`, and the one
        the graph had before ``recur`` triggers were sorted (when their order in the file differs)."""
        from .render import to_aog

        legacy = "sha256:" + hashlib.sha256(to_aog(self, triggers_as_declared=True).encode()).hexdigest()
        return frozenset({self.canonical_hash, legacy})

    def __repr__(self) -> str:
        return f"AndOrGraph({self.name!r}, actions={len(self.actions)}, subtasks={len(self.subtasks)})"


def _shown(value) -> str:
    """``repr(value)``, cut short: an unknown action may be a string (or an integer) of thousands of digits."""
    text = "a huge integer" if isinstance(value, numbers.Integral) and int(value).bit_length() > 10_000 else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
