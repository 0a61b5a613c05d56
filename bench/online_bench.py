"""Benchmark of the full online step: prediction + NRLS-PAA (decoupled, encoder W_hh, k=5) + graph
decoding + progress tracking, per frame of a synthetic whole-task stream.

Target: >= 100 frames per second on 2 cores (10 ms per frame). Run: ``aog bench online`` or
``python bench/online_bench.py``. Timing does not depend on the weights, so the model is an
untrained one of the paper's size (D = 64).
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


def run_bench(frames: int = 600, threads=(1, 2), block: str = "neuron", k: int = 5, warmup: int = 60) -> dict:
    import torch

    import taskgraph as tg
    from envs import CARD_TASK
    from envs.synthetic import synthesize_episodes
    from predictor.config import PredictorConfig
    from predictor.model import MultiTaskPredictor
    from predictor.online import OnlinePipeline

    graph = tg.load(CARD_TASK)
    torch.manual_seed(0)
    model = MultiTaskPredictor(PredictorConfig(), len(graph.actions)).eval()
    stream, count = [], 0  # whole-task episodes back to back (the person does the task again) until long enough
    while sum(len(p) for p in stream) < warmup + frames:
        stream.append(synthesize_episodes(graph, subject="lefty", episodes=1, seed=count)[0].positions[:, 0])
        count += 1
    positions = np.concatenate(stream)
    results = []
    for n_threads in threads:
        torch.set_num_threads(n_threads)
        pipe = OnlinePipeline(model, graph, adapt="nrls", k=k, adapt_options={"block": block})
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
    return {"results": results, "target_fps": TARGET_FPS}


def format_table(result: dict) -> str:
    lines = [f"{'threads':>7} {'block':<7} {'k':>2} {'median ms':>10} {'p90 ms':>8} {'frames/s':>9}"
             f" {'predict':>8} {'adapt':>7} {'decode':>7}  target"]
    for r in result["results"]:
        met = "met" if r["fps"] >= result["target_fps"] else "MISSED"
        lines.append(f"{r['threads']:>7} {r['block']:<7} {r['k']:>2} {r['median_ms']:>10.2f} {r['p90_ms']:>8.2f}"
                     f" {r['fps']:>9.0f} {r['predict_median_ms']:>8.2f} {r['adapt_median_ms']:>7.2f}"
                     f" {r['decode_median_ms']:>7.3f}  {met}")
    lines.append(f"target: >= {result['target_fps']:.0f} frames/s (median ms per part in the last columns)")
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_table(run_bench()))
