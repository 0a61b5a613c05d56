"""Author a task: write a small .aog file, check it, and follow an execution.

Run: .venv/bin/python examples/01_author_a_task.py
Like every example, it writes into examples-output/ in the current folder (here make_tea.aog and
make_tea.png, replaced on each run).
"""

from pathlib import Path

import taskgraph as tg

TEA = """
task make_tea "Make a cup of tea"
action take_cup    "Take a cup"
action take_teabag "Take a tea bag"
action pour_water  "Pour hot water"
action add_milk    "Add milk"
action add_lemon   "Add lemon"
action stir        "Stir"
action take_back   "Bring the hand back"

pour_water <- take_cup & take_teabag
stir       <- pour_water & (add_milk | add_lemon)
add_milk   <- pour_water
add_lemon  <- pour_water
subtask prepare "Prepare the cup" <- take_cup & take_teabag
goal <- stir
recur take_back after take_cup, take_teabag
"""

out = Path("examples-output")  # in the current folder, as in every example
out.mkdir(exist_ok=True)
(out / "make_tea.aog").write_text(TEA)
graph = tg.load(out / "make_tea.aog")
print(graph, "plans:", [sorted(p) for p in tg.plans(graph)], "executions:", tg.count_executions(graph))

# A mistake is refused with its place and a hint.
try:
    tg.parse(TEA.replace("stir       <- pour_water", "stir       <- pour_watr"), "typo.aog")
except tg.AogError as error:
    print(error)

# Follow one execution drawn uniformly at random.
tracker = tg.ProgressTracker(graph)
for action in tg.sample_execution(graph, rng=1):
    tracker.observe(action)
    print(f"{action:<12} progress {tracker.progress:.2f}  next: {', '.join(tracker.allowed_next()) or '-'}")

from taskgraph.draw import draw_graph  # noqa: E402  (matplotlib is imported only when drawing)

draw_graph(graph, out / "make_tea.png")
print("wrote", out / "make_tea.png")
