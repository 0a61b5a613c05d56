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
    lines = [
        f"task      {graph.name}: {graph.description}",
        f"done      {', '.join(tracker.history) or '(nothing yet)'}",
        f"progress  {bar(state['progress'])}",
        f"complete  {'yes' if state['complete'] else 'no'}",
        "subtasks  " + "  ".join(
            f"[{'x' if s in satisfied else ' '}] {graph.node(s).description or s}" for s in graph.subtasks
        ),
        f"next      {', '.join(state['allowed_next']) or '(nothing: the task is complete)'}",
    ]
    for v in tracker.violations:
        lines.append(f"violation step {v.index + 1}, {v.action}: {v.reason}")
    return "\n".join(lines)


def run(args) -> int:
    import taskgraph as tg

    graph = tg.load(args.file)
    tracker = tg.ProgressTracker(graph, strict=False)
    names = [a.strip() for a in args.done.split(",") if a.strip()]
    for name in names:
        try:
            tracker.observe(name)
        except tg.UnknownActionError as exc:
            raise tg.TaskGraphError(f"{args.file}: error: --done: {exc}") from exc
    if args.json:
        print(json.dumps(tracker.state(), indent=2))
    else:
        print(render_state(graph, tracker))
    return 0
