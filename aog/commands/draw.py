"""aog draw: a picture (or Graphviz text) of a task's AND-OR graph."""

from __future__ import annotations

from . import output_file

HELP = "draw a task's AND-OR graph as PNG/SVG/PDF, or write Graphviz DOT"
DESCRIPTION = (
    "Draw the AND-OR graph in the style of the paper's figure: actions as labelled circles, AND\n"
    "hyperarcs marked by an arc across their edges, OR alternatives dashed, subtasks and the goal as\n"
    "boxes, recurring actions linked to their triggers by dotted lines."
)
EXAMPLES = [
    "aog draw tasks/card_making.aog -o card_making.png",
    "aog draw tasks/card_making.aog -o card_making.svg",
    "aog draw tasks/card_making.aog --dot -o card_making.dot",
]


def add_arguments(parser) -> None:
    parser.add_argument("file", metavar="FILE", help=".aog task file")
    parser.add_argument("-o", "--output", metavar="OUT", type=output_file, help="output file (.png, .svg or .pdf; with --dot any name)")
    parser.add_argument("--dot", action="store_true", help="write Graphviz DOT text instead of a picture")


def run(args) -> int:
    import os
    import sys

    import taskgraph as tg
    from taskgraph.atomic import write_text

    graph = tg.load(args.file)
    if args.output and os.path.exists(args.output) and os.path.samefile(args.output, args.file):
        raise tg.TaskGraphError(f"{args.output}: error: -o names the task file itself; choose another output name")
    if args.dot:
        text = tg.to_dot(graph)
        if args.output:
            write_text(args.output, text)
            print(f"wrote {args.output}")
        else:
            sys.stdout.write(text)
        return 0
    if not args.output:
        raise tg.TaskGraphError("aog draw: error: -o OUT is required for a picture (or use --dot)")
    from taskgraph.draw import draw_graph  # refuses a suffix it cannot write

    draw_graph(graph, args.output)
    print(f"wrote {args.output}")
    return 0
