"""Feed a live sensor to the pipeline: frames stamped by the sensor's clock, at its own rate.

A robot's skeleton tracker runs at its own rate (a Kinect v2 at 30 Hz), with jitter and dropped
frames; the model counts time in frames of the rate it was trained on (header["fps"], 20 Hz).
OnlinePipeline.feed(position, stamp) resamples: it steps the model's frames, interpolating between
the sensor's, and returns None when no model frame fell due. Here the sensor is simulated: a new
person's motion sampled at 30 Hz with 2 ms of jitter, 5 % of the frames dropped and one second
without tracking.
Run: .venv/bin/python examples/05_live_sensor.py
Like every example, it works in examples-output/ in the current folder: it reads the model
examples/03 wrote there (examples-output/card.pt), running examples/03 first when that file is
missing. It writes nothing else.
"""

import runpy
from pathlib import Path

import numpy as np

import taskgraph as tg
from envs.synthetic import synthesize_episodes
from predictor.io import load_model
from predictor.online import OnlinePipeline

model_file = Path("examples-output") / "card.pt"  # in the current folder, where examples/03 writes it
if not model_file.exists():
    runpy.run_path(str(Path(__file__).with_name("03_train_predictor.py")))
graph = tg.load(Path(__file__).resolve().parents[1] / "tasks" / "card_making.aog")
model, header = load_model(model_file, graph)
fps = header.get("fps", 20.0)
pipeline = OnlinePipeline(model, graph, adapt="nrls", k=5, adapt_options={"block": "neuron"},
                          decoder_options={"duration": header["action_frames"]}, fps=fps)

# The simulated sensor: the person's wrist (recorded at the model's rate), read at 30 Hz.
episode = synthesize_episodes(graph, subject="lefty", episodes=1, seed=5)[0]
path, truth = episode.positions[:, 0].astype(np.float64), episode.labels
duration = (episode.frames - 1) / fps
rng = np.random.default_rng(0)
stamps = np.arange(0.0, duration, 1 / 30) + rng.uniform(-0.002, 0.002, int(np.ceil(duration * 30)))
stamps = np.clip(stamps, 0.0, duration)
kept = (rng.random(len(stamps)) > 0.05) & ~((stamps > 20.0) & (stamps < 21.0))  # drops, and 1 s untracked
kept[0] = True

right = returned = frames = 0
for stamp in stamps[kept]:
    xyz = np.array([np.interp(stamp * fps, np.arange(episode.frames), path[:, d]) for d in range(3)])
    out = pipeline.feed(xyz, stamp)
    if out is None:  # no model frame stepped: none fell due, or it waits for the next reading
        continue
    true_action = graph.resolve(int(truth[min(out.frame, episode.frames - 1)]))
    right += graph.actions[out.intention] == true_action
    returned += 1
    frames = out.frame + 1
    if out.frame % int(5 * fps) == 0:  # every 5 s of the model's time
        print(f"t={stamp:5.2f} s  frame {out.frame:4d}: decoded {graph.actions[out.intention]:<20} "
              f"(true {true_action:<20}) progress {out.progress:.2f}")
print(f"{kept.sum()} sensor frames at 30 Hz fed; {frames} model frames at {fps:g} Hz, "
      f"{pipeline.interpolated} of them interpolated; {pipeline.dropped} readings stepped no frame")
print(f"decoded intention right on {right / returned:.1%} of the frames returned")
