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
    parser.add_argument("--json", action="store_true", help="print a JSON summary (one object per file)")


def summary(graph) -> dict:
    """The JSON summary of a valid task graph, as ``aog check --json`` prints it."""
    import taskgraph as tg

    return {
        "task": graph.name,
        "actions": list(graph.actions),
        "labels": dict(graph.labels),
        "recurring": list(graph.recurring),
        "subtasks": list(graph.subtasks),
        "plans": len(tg.plans(graph)),
        "executions": tg.count_executions(graph),
    }


def run(args) -> int:
    import taskgraph as tg

    results, failed = [], False
    for path in args.files:
        try:
            graph = tg.load(path)
        except tg.TaskGraphError as exc:
            print(exc, file=sys.stderr)
            failed = True
            continue
        for warning in graph.graph.graph.get("warnings", []):
            print(warning.render(), file=sys.stderr)
        info = summary(graph)
        results.append(info)
        if not args.json:
            print(
                f"{path}: ok: task {info['task']!r}, {len(info['actions'])} actions "
                f"({len(info['recurring'])} recurring), {len(info['subtasks'])} subtasks, "
                f"{info['plans']} plan{'s' if info['plans'] != 1 else ''}, {info['executions']} executions"
            )
    if args.json and results:
        print(json.dumps(results[0] if len(args.files) == 1 else results, indent=2))
    return 2 if failed else 0
