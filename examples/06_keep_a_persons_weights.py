"""Keep what the adaptor learnt of a person, and start from it in their next session.

The first session adapts the model to a new person (NRLS-PAA) over three episodes and saves the
adapted weights (each as its mean over the session's updates) and where the session left the adaptor
(its last weights and P). The second, on other episodes of the same person, compares the trajectory
error of the trained weights and of the person's mean weights, and then carries on adapting from
where the first session left off. The intention comes from the trained weights throughout.
Run: .venv/bin/python examples/06_keep_a_persons_weights.py
Like every example, it works in examples-output/ in the current folder: it reads the model
examples/03 wrote there (examples-output/card.pt; when that file is missing, it runs examples/03
first) and writes the person's weights to examples-output/lefty.pt.
"""

import runpy
from pathlib import Path

import numpy as np

import taskgraph as tg
from envs.synthetic import synthesize_episodes
from predictor.io import load_adaptation, load_adaptor_state, load_model, save_adaptation
from predictor.online import OnlinePipeline

out = Path("examples-output")
model_file, person_file = out / "card.pt", out / "lefty.pt"
if not model_file.exists():
    runpy.run_path(str(Path(__file__).with_name("03_train_predictor.py")))
graph = tg.load(Path(__file__).resolve().parents[1] / "tasks" / "card_making.aog")
model, header = load_model(model_file, graph)
decoder = {"duration": header["action_frames"]}


def stream_mse(pipeline, episodes) -> float:
    """Mean trajectory error (cm^2) over the episodes, the adaptation carried from one to the next."""
    errors = [pipeline.run_episode(episode).error_cm2 for episode in episodes]
    errors = np.concatenate(errors)
    return float(np.nanmean(errors))


# Session 1: adapt to the person as they work, then keep the adapted weights.
first = OnlinePipeline(model, graph, adapt="nrls", k=5, adapt_options={"block": "neuron"}, decoder_options=decoder)
mse = stream_mse(first, synthesize_episodes(graph, subject="lefty", episodes=3, seed=10))
save_adaptation(person_file, first.adaptor, header, source="synthetic lefty, seed 10")
print(f"session 1: adapted over {first.adaptor.updates} frames (MSE {mse:.2f} cm^2); wrote {person_file}")

# Session 2, another day: the same person, other episodes.
weights, meta = load_adaptation(person_file, header, model_file)
later = synthesize_episodes(graph, subject="lefty", episodes=2, seed=20)
for name, options in (("trained weights", {}), ("the person's weights", {"start": weights})):
    pipeline = OnlinePipeline(model, graph, adapt="none", adapt_options=options, decoder_options=decoder)
    print(f"session 2, {name:<21} no adaptation: MSE {stream_mse(pipeline, later):.2f} cm^2")

# Or carry on adapting where session 1 left off: its last weights and NRLS-PAA's P. Through this
# less-trained model adaptation itself raises lefty's error, and the mean weights alone do better;
# through the model `make demo` trains, carrying on did best for every synthetic person (README).
state = load_adaptor_state(person_file, header, model_file)
pipeline = OnlinePipeline(model, graph, adapt="nrls", k=5, adapt_options={"block": "neuron", "resume": state},
                          decoder_options=decoder)
print(f"session 2, {'carrying on adapting:':<36} MSE {stream_mse(pipeline, later):.2f} cm^2")
