"""aog demo: the main job, what `make demo` runs."""

from __future__ import annotations

import random
from pathlib import Path

HELP = "walk through the card-making task: check it, draw it, follow an execution"
DESCRIPTION = "Check tasks/card_making.aog, draw its graph into the output folder and follow one sampled execution."
EXAMPLES = ["aog demo", "aog demo --out demo-output --seed 3"]

DEFAULT_TASK = Path(__file__).resolve().parents[2] / "tasks" / "card_making.aog"


def add_arguments(parser) -> None:
    parser.add_argument("--task", default=str(DEFAULT_TASK), help="task file (default: the bundled card task)")
    parser.add_argument("--out", default="demo-output", help="folder for the pictures (default: demo-output)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled execution")


def run(args) -> int:
    import json

    import taskgraph as tg
    from taskgraph.draw import draw_graph

    from .check import summary
    from .query import bar

    graph = tg.load(args.task)
    print(f"== aog check {args.task}")
    print(json.dumps(summary(graph), indent=2))
    out = Path(args.out)
    picture = out / f"{graph.name}_graph.png"
    draw_graph(graph, picture)
    print(f"\n== aog draw: wrote {picture}")
    print(f"\n== aog query along one execution sampled uniformly (seed {args.seed})")
    tracker = tg.ProgressTracker(graph, strict=True)
    for step, action in enumerate(tg.sample_execution(graph, random.Random(args.seed)), 1):
        tracker.observe(action)
        done = ", ".join(tracker.subtasks_satisfied()) or "-"
        print(f"{step:>3} {action:<20} {bar(tracker.progress, 20)}  subtasks: {done}")
    print(f"complete: {tracker.complete}")
    return 0
