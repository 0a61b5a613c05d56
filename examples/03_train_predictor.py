"""Train a predictor: the multi-task GRU encoder-decoder on one synthetic subject, evaluated on another.

The model is the default one (``PredictorConfig()``), trained for 8 epochs on 20 episodes.
Run: .venv/bin/python examples/03_train_predictor.py   (about 20 s on 2 cores)
Like every example, it writes into examples-output/ in the current folder (here card.pt, replaced
atomically on each run) and reads the task from the repository.
"""

from pathlib import Path

import torch

import taskgraph as tg
from envs.synthetic import FPS, synthesize_episodes
from predictor.config import PredictorConfig, TrainConfig, usable_cpus
from predictor.evaluate import evaluate_model
from predictor.io import model_header, save_model
from predictor.online import action_frames

threads = min(2, usable_cpus())  # the 2 cores it was timed on, or fewer
torch.set_num_threads(threads)
graph = tg.load(Path(__file__).resolve().parents[1] / "tasks" / "card_making.aog")
train = synthesize_episodes(graph, subject="steady", episodes=20, seed=0)
from predictor.train import train_model  # noqa: E402

result = train_model(train, graph, PredictorConfig(), TrainConfig(epochs=8, max_seconds=45, threads=threads))
out = Path("examples-output")  # in the current folder, as in every example
out.mkdir(exist_ok=True)
save_model(out / "card.pt", result.model,
           model_header(graph, result.model, action_frames=action_frames(train, graph).tolist(), fps=FPS))
new_person = synthesize_episodes(graph, subject="lefty", episodes=3, seed=1)
report = evaluate_model(result.model, new_person, graph)
print(f"trained in {result.seconds:.0f} s; on a new person: accuracy {report['accuracy']:.3f}, "
      f"MSE {report['mse_cm2']:.2f} cm^2; wrote {out / 'card.pt'}")
