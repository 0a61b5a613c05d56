"""Query progress from predicted intentions: stream a new person through the online pipeline.

Prediction, NRLS-PAA adaptation, graph decoding and progress tracking, frame by frame.
Run: .venv/bin/python examples/04_progress_from_intentions.py
Like every example, it works in examples-output/ in the current folder: it reads the model
examples/03 wrote there (examples-output/card.pt) and, when that file is missing, runs examples/03
first, which trains the default model (about 20 s) and writes it there. It writes nothing else.
"""

import runpy
from pathlib import Path

import taskgraph as tg
from envs.synthetic import synthesize_episodes
from predictor.io import load_model
from predictor.online import OnlinePipeline

model_file = Path("examples-output") / "card.pt"  # in the current folder, where examples/03 writes it
if not model_file.exists():
    runpy.run_path(str(Path(__file__).with_name("03_train_predictor.py")))
graph = tg.load(Path(__file__).resolve().parents[1] / "tasks" / "card_making.aog")
model, header = load_model(model_file, graph)
pipeline = OnlinePipeline(model, graph, adapt="nrls", k=5, adapt_options={"block": "neuron"},
                          decoder_options={"duration": header["action_frames"]})
episode = synthesize_episodes(graph, subject="lefty", episodes=1, seed=5)[0]
previous = None
for t in range(episode.frames):
    out = pipeline.step(episode.positions[t, 0])
    if out.intention != previous:  # print each change of the decoded intention
        truth = graph.resolve(int(episode.labels[t]))
        print(f"frame {t:4d}: decoded {graph.actions[out.intention]:<20} (true {truth:<20}) "
              f"progress {out.progress:.2f}  subtasks done: {', '.join(pipeline.tracker.subtasks_satisfied()) or '-'}")
        previous = out.intention
