"""The .aog task-graph language: parse a task into an AND-OR graph and follow its executions.

``import taskgraph`` never imports torch; it needs only lark, networkx and numpy.
"""

from .algorithms import (
    allowed_next,
    count_executions,
    explain_not_allowed,
    is_complete,
    is_satisfied,
    iter_executions,
    plans,
    progress,
    sample_execution,
    satisfied_subtasks,
)
from .decoder import DecodeResult, GraphDecoder
from .errors import (
    ActionNotAllowedError,
    AogError,
    AogSyntaxError,
    AogValidationError,
    Diagnostic,
    TaskGraphError,
    UnknownActionError,
)
from .model import GOAL, AndOrGraph, Node, NodeKind
from .parser import load, parse
from .render import to_aog, to_dot
from .tracker import ProgressTracker, Violation, restrict_distribution

__all__ = [
    "AndOrGraph", "Node", "NodeKind", "GOAL", "parse", "load", "to_aog", "to_dot",
    "plans", "progress", "allowed_next", "is_complete", "is_satisfied", "satisfied_subtasks",
    "count_executions", "sample_execution", "iter_executions", "explain_not_allowed",
    "ProgressTracker", "Violation", "restrict_distribution", "GraphDecoder", "DecodeResult",
    "TaskGraphError", "AogError", "AogSyntaxError", "AogValidationError", "Diagnostic",
    "UnknownActionError", "ActionNotAllowedError",
]
