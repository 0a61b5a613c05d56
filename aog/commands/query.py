"""aog query: the state of a task after an executed sequence."""

from __future__ import annotations

import json

HELP = "show progress, allowed next actions and subtasks after a sequence of actions"
DESCRIPTION = (
    "Replay the executed actions (names or integer labels, recurring actions included as they happened)\n"
    "and report the task's state. Actions the graph does not allow are reported as violations, and the\n"
    "replay carries on. An action the task does not have is an error (exit 2)."
)
EXAMPLES = [
    "aog query tasks/card_making.aog --done ''",
    "aog query tasks/card_making.aog --done take_card,bring_back,take_red_sharpie",
    "aog query tasks/card_making.aog --done 0,11,1,11,2 --json",
]


def add_arguments(parser) -> None:
    parser.add_argument("file", metavar="FILE", help=".aog task file")
    parser.add_argument("--done", required=True, metavar="A,B,C",
                        help="comma-separated actions performed so far ('' for the start)")
    parser.add_argument("--json", action="store_true", help="print the state as JSON")


def bar(fraction: float, width: int = 30) -> str:
    filled = round(fraction * width)
    return "[" + "#" * filled + "-" * (width - filled) + f"] {100 * fraction:5.1f}%"


def render_state(graph, tracker) -> str:
    state = tracker.state()
    satisfied = set(state["subtasks_satisfied"])
    if not state["complete"]:
        complete = "no"
    elif state["progress"] < 1.0:  # the goal's actions were done before their preconditions
        complete = "no: the goal holds, but only through actions done out of order (see the violations)"
    else:
        complete = "yes"
    lines = [
        f"task      {graph.name}" + (f": {graph.description}" if graph.description else ""),
        f"done      {', '.join(tracker.history) or '(nothing yet)'}",
        f"progress  {bar(state['progress'])}",
        f"complete  {complete}",
        *(["subtasks  " + "  ".join(f"[{'x' if s in satisfied else ' '}] {graph.node(s).description or s}"
                                    for s in graph.subtasks)] if graph.subtasks else []),
        f"next      {', '.join(state['allowed_next']) or '(nothing: the goal holds)'}",
    ]
    for v in tracker.violations:
        lines.append(f"violation step {v.index + 1}, {v.action}: {v.reason}")
    return "\n".join(lines)


def run(args) -> int:
    import taskgraph as tg
    from taskgraph.errors import printable

    graph = tg.load(args.file)
    tracker = tg.ProgressTracker(graph, strict=False)
    names = [a.strip() for a in args.done.split(",") if a.strip()]
    for name in names:
        try:
            tracker.observe(name)
        except tg.UnknownActionError as exc:
            raise tg.TaskGraphError(f"{args.file}: error: --done: {exc}") from exc
    if args.json:
        print(json.dumps({"task": graph.name, "done": list(tracker.history), **tracker.state()}, indent=2))
    else:
        print(printable(render_state(graph, tracker)))  # descriptions are the file's text
    return 0
