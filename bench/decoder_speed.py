"""Speed and accuracy of the graph-aware intention decoder on the card task.

Prints the state space, the time per frame of ``GraphDecoder.step`` (median and p90, target
<= 0.5 ms) and, on simulated noisy classifier outputs of sampled executions, the per-frame
intention accuracy raw / masked / filtered, the progress error and the switch latency. The
simulated classifier's errors are easier than a real one's (see ``bench/decoder_real.py`` for
real predictor outputs on new synthetic people).

    .venv/bin/python bench/decoder_speed.py
    .venv/bin/python bench/decoder_speed.py --episodes 50 --json decoder.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import taskgraph as tg
from taskgraph.atomic import write_text
from taskgraph.decoder import GraphDecoder, _build_tables, frame_labels, simulate_classifier

ROOT = Path(__file__).resolve().parents[1]
# Median clip length (frames at 20 Hz) of each action in the public Kinect recordings (actor A,
# train split), in label order: used to draw realistic durations for the simulated episodes.
MEDIAN_FRAMES = np.array([36, 30, 47, 31, 26, 135, 32, 99, 55, 26, 46, 24], dtype=float)


def time_steps(graph, frames: int, rng, cold: bool = False, **options) -> dict:
    """Median and p90 ms of ``GraphDecoder.step``; ``cold``: with 64 MB of other memory traffic between
    frames, as beside the adaptor in the online pipeline, which leaves the decoder's code and tables
    out of the caches."""
    decoder = GraphDecoder(graph, **options)
    probs = rng.dirichlet(np.ones(len(graph.actions)), size=frames)
    other = np.ones(8_000_000) if cold else None
    for p in probs[:50]:  # warm-up
        decoder.step(p)
    decoder.reset()
    times = np.empty(frames)
    for i, p in enumerate(probs):
        if other is not None:
            other += 1.0
        start = time.perf_counter()
        decoder.step(p)
        times[i] = time.perf_counter() - start
    ms = times * 1e3
    return {"states": decoder.n_states, "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90))}


def simulate(graph, episodes: int, seed: int, accuracy: float):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(episodes):
        execution = tg.sample_execution(graph, seed * 1000 + i)
        lengths = [max(4, round(MEDIAN_FRAMES[graph.index[a]] * rng.uniform(0.6, 1.4))) for a in execution]
        labels = frame_labels(graph, execution, lengths)
        out.append((execution, lengths, labels, simulate_classifier(graph, labels, rng, accuracy=accuracy)))
    return out


def truth_progress(graph, execution, lengths) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame progress of the completed actions, and counting the current one too."""
    before, with_current, done = [], [], []
    for action, n in zip(execution, lengths):
        before += [tg.progress(graph, done)] * n
        if action in graph.steps:
            done = done + [action]
        with_current += [tg.progress(graph, done)] * n
    return np.array(before), np.array(with_current)


def evaluate(graph, data, **options) -> dict:
    decoder = GraphDecoder(graph, **options)
    plan_size = min(len(p) for p in tg.plans(graph))
    errors = {"raw": 0, "masked": 0, "filtered": 0}
    frames, progress_err, with_err = 0, [], []
    latencies: dict[str, list[int]] = {"raw": [], "filtered": []}
    for execution, lengths, labels, probs in data:
        trace = decoder.decode(probs)
        frames += len(labels)
        for key in errors:
            errors[key] += int(np.sum(getattr(trace, key) != labels))
        before, with_current = truth_progress(graph, execution, lengths)
        progress_err.append(np.abs(trace.progress - before) * plan_size)
        with_err.append(np.abs(trace.progress_with_current - with_current) * plan_size)
        for start in np.flatnonzero(np.diff(labels)) + 1:
            end = start + np.argmax(np.r_[labels[start:] != labels[start], True])
            for key, lat in latencies.items():
                hit = np.flatnonzero(getattr(trace, key)[start:end] == labels[start])
                lat.append(int(hit[0]) if hit.size else int(end - start))
    accuracy = {k: 1.0 - v / frames for k, v in errors.items()}
    return {
        "frames": frames,
        "intention_accuracy": accuracy,
        "filtered_over_raw_errors": errors["filtered"] / max(errors["raw"], 1),
        "progress_mae_actions": float(np.mean(np.concatenate(progress_err))),
        "progress_with_current_mae_actions": float(np.mean(np.concatenate(with_err))),
        "switch_latency_frames": {k: {"mean": float(np.mean(v)), "median": float(np.median(v))}
                                  for k, v in latencies.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default=str(ROOT / "tasks" / "card_making.aog"))
    parser.add_argument("--frames", type=int, default=3000, help="frames timed per configuration")
    parser.add_argument("--episodes", type=int, default=30, help="simulated whole-task episodes per noise level")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args()
    graph = tg.load(args.task)
    rng = np.random.default_rng(args.seed)

    start = time.perf_counter()
    tables = _build_tables(graph, 10**9)
    build_ms = (time.perf_counter() - start) * 1e3
    report: dict = {"task": graph.name, "done_sets": len(tables.done_sets), "tables_build_ms": build_ms}
    print(f"task {graph.name}: {len(tables.done_sets)} reachable done sets x {len(graph.actions)} actions "
          f"= {tables.n_states} (done set, action) pairs; tables built in {build_ms:.1f} ms")

    configs = {"default (phases=8)": {}, "phases=1": {"phases": 1}, "phases=4": {"phases": 4},
               "phases=16": {"phases": 16}}
    report["speed"] = {}
    print(f"\nGraphDecoder.step, {args.frames} frames (target <= 0.5 ms per frame)")
    for name, options in configs.items():
        t = report["speed"][name] = time_steps(graph, args.frames, rng, **options)
        print(f"  {name:<20} {t['states']:>6} states  median {t['median_ms']:.3f} ms  p90 {t['p90_ms']:.3f} ms")
    t = report["speed"]["default, cold caches"] = time_steps(graph, args.frames, rng, cold=True)
    print(f"  {'default, cold caches':<20} {t['states']:>6} states  median {t['median_ms']:.3f} ms  p90 "
          f"{t['p90_ms']:.3f} ms  (64 MB of other memory traffic between frames, as beside the adaptor)")

    report["accuracy"] = {}
    durations = {"duration=33 (default)": {}, "per-action durations": {"duration": MEDIAN_FRAMES}}
    for level in (0.75, 0.9):
        data = simulate(graph, args.episodes, args.seed, level)
        print(f"\nsimulated classifier accuracy={level} ({args.episodes} episodes, "
              f"{sum(len(d[2]) for d in data)} frames)")
        print(f"  {'decoder':<50} {'raw':>6} {'masked':>7} {'filter':>7} {'f/r err':>8} "
              f"{'prog MAE':>9} {'latency raw/filter':>19}")
        for dname, doptions in durations.items():
            variants = {**configs, "decide with the posterior": {"decision_weight": None},
                        "mask='filter'": {"mask": "filter"}}
            for name, options in variants.items():
                label = f"{name}, {dname}"
                r = evaluate(graph, data, **options, **doptions)
                report["accuracy"][f"accuracy={level}: {label}"] = r
                a = r["intention_accuracy"]
                print(f"  {label:<50} {a['raw']:6.3f} {a['masked']:7.3f} {a['filtered']:7.3f} "
                      f"{r['filtered_over_raw_errors']:8.2f} {r['progress_mae_actions']:9.2f} "
                      f"{r['switch_latency_frames']['raw']['mean']:11.1f} / {r['switch_latency_frames']['filtered']['mean']:.1f}")
    print("\nprog MAE: mean |expected progress - truth| in actions (completed actions only); "
          "latency: mean frames from a true change until the output first names the new action\n(the simulated classifier lags 2 frames by design)")
    if args.json:
        write_text(args.json, json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
