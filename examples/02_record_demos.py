"""Record demonstrations: synthetic subjects of the card task into a dataset folder, checked against the graph.

Run: .venv/bin/python examples/02_record_demos.py
Like every example, it writes into examples-output/ in the current folder (here examples-output/card_demos/)
and reads the task from the repository. A second run reads the dataset the first one recorded (20 episodes,
not 40); delete the folder to record again.
(The same from the shell: aog record tasks/card_making.aog --synthetic --subject steady --episodes 20 --out DIR)
"""

from pathlib import Path

import taskgraph as tg
from envs.dataset import DatasetError, load_dataset, open_writer
from envs.synthetic import SUBJECTS, synthesize_episodes

graph = tg.load(Path(__file__).resolve().parents[1] / "tasks" / "card_making.aog")
out = Path("examples-output") / "card_demos"
if (out / "dataset.yaml").is_file():
    print(f"{out} already holds a recording: reading it (delete the folder to record again)")
else:
    print("synthetic subjects:", ", ".join(SUBJECTS))
    episodes = synthesize_episodes(graph, subject="steady", episodes=20, seed=0)
    try:
        with open_writer(out, graph) as writer:  # refuses a file, or a folder that is not a dataset
            for episode in episodes:
                writer.append(episode, validate=True, graph=graph)  # refused if not a valid execution of the graph
    except DatasetError as exc:
        raise SystemExit(str(exc)) from None
dataset = load_dataset(out, graph)
print(f"{out}: {len(dataset)} episodes, {sum(e.frames for e in dataset)} frames at {dataset.fps} Hz")
label, start, stop = dataset[0].segments()[0]
print(f"first episode starts with {graph.resolve(label)!r} for {stop - start} frames")
