"""Benchmark of the full online step: prediction + NRLS-PAA (decoupled, encoder W_hh, k=5) + graph
decoding + progress tracking, per frame of a synthetic whole-task stream.

Target: >= 100 frames per second on 2 cores (10 ms per frame). Run: ``aog bench online`` or
``python bench/online_bench.py``. Timing does not depend on the weights, so the model is an
untrained one of the paper's size (D = 64) on the card task, streaming the synthetic person lefty.
``aog bench online --model MODEL --task TASK.aog`` times a trained model of any task instead, as
``aog progress`` builds its pipeline, on a smooth random walk of the wrist (the time of a frame does not
depend on the motion), and says whether it keeps up with the model's own frame rate.
"""

from __future__ import annotations

import time

import numpy as np

TARGET_FPS = 100.0


def _timed(obj, name: str, store: list):
    inner = getattr(obj, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = inner(*args, **kwargs)
        store.append((time.perf_counter() - t0) * 1e3)
        return out

    setattr(obj, name, wrapper)


def random_walk(frames: int, seed: int = 0) -> np.ndarray:
    """(frames, 3) wrist positions (m) in front of a sensor: a smooth random walk, about 0.3 m/s, kept within reach."""
    rng = np.random.default_rng(seed)
    velocity = np.zeros(3)
    positions = np.empty((frames, 3))
    p = np.array([0.0, 0.0, 1.0])
    for t in range(frames):
        velocity = 0.9 * velocity + rng.normal(0.0, 0.005, 3) - 0.02 * (p - [0.0, 0.0, 1.0])
        p = p + velocity
        positions[t] = p
    return positions


def _stream(graph, frames: int, synthetic: bool) -> np.ndarray:
    if not synthetic:
        return random_walk(frames)
    from envs.synthetic import synthesize_episodes

    stream, count = [], 0  # whole-task episodes back to back (the person does the task again) until long enough
    while sum(len(p) for p in stream) < frames:
        stream.append(synthesize_episodes(graph, subject="lefty", episodes=1, seed=count)[0].positions[:, 0])
        count += 1
    return np.concatenate(stream)


def run_bench(frames: int = 600, threads=(1, 2), block: str = "neuron", k: int = 5, warmup: int = 60,
              model_path=None, task_path=None) -> dict:
    """Time the online step; ``model_path`` and ``task_path`` (both or neither): a trained model of that task."""
    import torch

    import taskgraph as tg
    from envs import CARD_TASK
    from predictor.config import PredictorConfig
    from predictor.io import load_model
    from predictor.model import MultiTaskPredictor
    from predictor.online import OnlinePipeline

    decoder_options, adapt = {}, "nrls"
    if model_path is None:
        graph = tg.load(CARD_TASK)
        torch.manual_seed(0)
        model = MultiTaskPredictor(PredictorConfig(), len(graph.actions)).eval()
    else:
        graph = tg.load(task_path)
        model, header = load_model(model_path, graph)
        if model.config.mode == "trajectory":
            from predictor.errors import ConfigError

            raise ConfigError(f"{model_path}: error: a trajectory-only model gives no intentions to decode: the "
                              "online step is a multi-task (or intention) model's")
        if model.config.mode == "intention":  # no trajectory to adapt: predicting and decoding only
            adapt = "none"
        if header.get("action_frames"):  # as aog progress builds it
            decoder_options["duration"] = header["action_frames"]
    positions = _stream(graph, warmup + frames, synthetic=model_path is None)
    results = []
    for n_threads in threads:
        torch.set_num_threads(n_threads)
        options = {"block": block} if adapt == "nrls" else {}
        pipe = OnlinePipeline(model, graph, adapt=adapt, k=k, adapt_options=options, decoder_options=decoder_options,
                              threads=n_threads)
        parts = {"predict": [], "adapt": [], "decode": []}
        _timed(pipe.adaptor, "predict_window", parts["predict"])
        _timed(pipe.adaptor, "update", parts["adapt"])
        _timed(pipe.decoder, "step", parts["decode"])
        total = []
        for t in range(warmup + frames):
            out = pipe.step(positions[t])
            if t >= warmup:
                total.append(out.ms)
        total = np.array(total)
        row = {"threads": n_threads, "block": block, "k": k, "frames": len(total),
               "median_ms": float(np.median(total)), "p90_ms": float(np.percentile(total, 90)),
               "fps": float(1e3 / np.mean(total))}
        for name, values in parts.items():
            values = np.array(values[-len(total):]) if values else np.zeros(1)
            row[f"{name}_median_ms"] = float(np.median(values))
        results.append(row)
    info = {"task": graph.name, "model": None if model_path is None else str(model_path),
            "decoder_states": pipe.decoder.n_states, "adapted_parameters": getattr(pipe.adaptor, "n", 0),
            "model_fps": pipe.fps, "fps_assumed": getattr(model, "frame_rate", None) is None,
            "stream": "synthetic lefty" if model_path is None else "random walk"}
    return {"results": results, "target_fps": TARGET_FPS, **info}


def format_table(result: dict) -> str:
    lines = [f"{'threads':>7} {'block':<7} {'k':>2} {'median ms':>10} {'p90 ms':>8} {'frames/s':>9}"
             f" {'predict':>8} {'adapt':>7} {'decode':>7}  target"]
    for r in result["results"]:
        met = "met" if r["fps"] >= result["target_fps"] else "MISSED"
        lines.append(f"{r['threads']:>7} {r['block']:<7} {r['k']:>2} {r['median_ms']:>10.2f} {r['p90_ms']:>8.2f}"
                     f" {r['fps']:>9.0f} {r['predict_median_ms']:>8.2f} {r['adapt_median_ms']:>7.2f}"
                     f" {r['decode_median_ms']:>7.3f}  {met}")
    lines.append(f"target: >= {result['target_fps']:.0f} frames/s (median ms per part in the last columns)")
    if result.get("model"):
        fps = result["model_fps"]
        median = max(r["median_ms"] for r in result["results"]) * fps / 10  # % of the frame time, slowest setting
        p90 = max(r["p90_ms"] for r in result["results"]) * fps / 10
        rate = f"{fps:g} Hz" + (" (assumed: its file names no rate)" if result.get("fps_assumed") else "")
        lines.append(f"{result['model']} (task {result['task']}: {result['decoder_states']} decoder states, "
                     f"{result['adapted_parameters']} adapted weights) streams at {rate}, {1e3 / fps:.1f} ms a "
                     f"frame: a step takes {median:.0f} % of it (median), {p90:.0f} % (90th percentile)"
                     + ("" if p90 < 100 else ": it does NOT keep up"))
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_table(run_bench()))
