"""aog check: validate .aog files."""

from __future__ import annotations

import json
import sys

HELP = "validate .aog task files and report their plans and executions"
DESCRIPTION = (
    "Parse and validate each .aog file. Problems are printed as FILE:LINE:COL: error: MESSAGE with the\n"
    "source line and carets; warnings go to stderr too. Exit 0 when every file is valid, 2 otherwise."
)
EXAMPLES = [
    "aog check tasks/card_making.aog",
    "aog check tasks/*.aog",
    "aog check --json tasks/card_making.aog",
]


def add_arguments(parser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE", help=".aog file(s) to check")
    parser.add_argument("--json", action="store_true",
                        help="print a JSON summary: one object per file (a list for several files) with 'file', "
                        "'ok', and either the task's summary and 'warnings' or the 'errors'")


def summary(graph) -> dict:
    """The JSON summary of a valid task graph, as ``aog check --json`` prints it.

    ``executions`` is None when the task reaches too many sets of done actions to count them.
    """
    import taskgraph as tg

    try:
        executions = tg.count_executions(graph)
    except tg.TaskGraphError:
        executions = None
    return {
        "task": graph.name,
        "actions": list(graph.actions),
        "labels": dict(graph.labels),
        "recurring": list(graph.recurring),
        "subtasks": list(graph.subtasks),
        "plans": len(tg.plans(graph)),
        "executions": executions,
    }


def _decoder_warning(graph, path) -> list[str]:
    """A warning when the graph decoder (aog progress, OnlinePipeline) cannot follow the task at its defaults."""
    import taskgraph as tg
    from taskgraph.decoder import DEFAULT_PHASES, MAX_STATES, decoder_tables

    what = f"{path}: warning: the graph decoder (aog progress, predictor.online.OnlinePipeline)"
    try:
        pairs = decoder_tables(graph).n_states  # (done set, action) pairs
    except tg.TaskGraphError:
        return [(f"{what} cannot follow this task: it has more than {MAX_STATES} (done set, action) pairs; group "
                 "independent actions into fewer")]
    if DEFAULT_PHASES * pairs <= MAX_STATES:
        return []
    most = MAX_STATES // pairs
    return [(f"{what} would need {DEFAULT_PHASES * pairs} states with its default {DEFAULT_PHASES} phases, more "
             f"than its limit of {MAX_STATES} (about 20 ms a frame): decode it with --decoder phases={most}"
             f"{' or fewer' if most > 1 else ''}, or group independent actions into fewer")]


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def run(args) -> int:
    import taskgraph as tg
    from taskgraph.algorithms import MAX_DONE_SETS
    from taskgraph.errors import printable

    results, failed = [], False
    for path in args.files:
        try:
            graph = tg.load(path)
        except tg.TaskGraphError as exc:
            print(printable(str(exc)), file=sys.stderr)
            failed = True
            found = [d.render() for d in getattr(exc, "diagnostics", [])] or [str(exc)]
            results.append({"file": str(path), "ok": False, "errors": found})
            continue
        warnings = [w.render() for w in graph.graph.graph.get("warnings", [])] + _decoder_warning(graph, path)
        for warning in warnings:
            print(printable(warning), file=sys.stderr)
        info = {"file": str(path), "ok": True, **summary(graph), "warnings": warnings}
        results.append(info)
        if not args.json:
            executions = (_count(info["executions"], "execution") if info["executions"] is not None else
                          f"executions not counted (more than {MAX_DONE_SETS} sets of done actions)")
            print(printable(
                f"{path}: ok: task {info['task']!r}, {_count(len(info['actions']), 'action')} "
                f"({len(info['recurring'])} recurring), {_count(len(info['subtasks']), 'subtask')}, "
                f"{_count(info['plans'], 'plan')}, {executions}"
            ))
    if args.json:
        print(json.dumps(results[0] if len(args.files) == 1 else results, indent=2))
    return 2 if failed else 0
