"""Record demonstrations: synthetic subjects of the card task into a dataset folder, checked against the graph.

Run: .venv/bin/python examples/02_record_demos.py
(The same from the shell: aog record tasks/card_making.aog --synthetic --subject steady --episodes 20 --out DIR)
"""

from pathlib import Path

import taskgraph as tg
from envs.dataset import load_dataset, open_writer
from envs.synthetic import SUBJECTS, synthesize_episodes

graph = tg.load(Path(__file__).resolve().parents[1] / "tasks" / "card_making.aog")
out = Path("examples-output") / "card_demos"
print("synthetic subjects:", ", ".join(SUBJECTS))
episodes = synthesize_episodes(graph, subject="steady", episodes=20, seed=0)
with open_writer(out, graph) as writer:
    for episode in episodes:
        writer.append(episode, validate=True, graph=graph)  # refused if not a valid execution of the graph
dataset = load_dataset(out, graph)
print(f"{out}: {len(dataset)} episodes, {sum(e.frames for e in dataset)} frames at {dataset.fps} Hz")
label, start, stop = dataset[0].segments()[0]
print(f"first episode starts with {graph.resolve(label)!r} for {stop - start} frames")
