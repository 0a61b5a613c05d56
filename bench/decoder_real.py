"""The graph decoder on REAL predictor outputs: whole-task episodes of new synthetic people.

A predictor is trained on one synthetic subject (or loaded with ``--model``); the online pipeline
(without adaptation) streams whole-task episodes of other subjects and the classifier's per-frame
probabilities are cached. Decoder settings are then compared on those outputs, split into the
subjects used to *choose* settings (``--tune``) and those used to *report* them (``--report``,
other subjects and another seed), with the same metrics as ``aog progress``
(:func:`predictor.whole_task.whole_task_metrics`).

Raw errors are split into three kinds, which bound what any online decoder can do with the graph:

- *previous*: the classifier still names the action just left (its window lags the switch);
- *plausible*: it names another action the graph allows at that point of the true execution
  (the graph cannot tell them apart there);
- *impossible*: it names an action the true execution's state rules out.

"oracle mask" is the raw argmax restricted to the actions the TRUE history allows (the next ones
and the current one): what a perfect hard mask would give; it uses the truth, so it is a bound,
not a decoder.

    .venv/bin/python bench/decoder_real.py                       # trains a model first (~1.5 min)
    .venv/bin/python bench/decoder_real.py --model card.pt --episodes 10 --json real.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# name -> GraphDecoder options; "durations" is replaced by the training demos' per-action means.
CONFIGS = {
    "before (w=0.5, 4 phases, escape 1e-3, posterior argmax)": {
        "weight": 0.5, "phases": 4, "escape": 1e-3, "decision_weight": None},
    "defaults": {},
    "defaults + demo durations (as aog demo passes)": {"duration": "durations"},
    "defaults, posterior argmax": {"decision_weight": None},
    "defaults, mask='filter'": {"mask": "filter"},
}


def train(graph, subject: str, episodes: int, seed: int):
    from envs.synthetic import synthesize_episodes
    from predictor.config import PredictorConfig, TrainConfig
    from predictor.train import train_model

    demos = synthesize_episodes(graph, subject=subject, episodes=episodes, seed=seed)
    result = train_model(demos, graph, PredictorConfig(), TrainConfig(seed=seed, threads=1), quiet=True)
    return result.model, demos


def cache(model, graph, subject: str, count: int, seed: int):
    """Raw per-frame probabilities (T, K), truth (T,) and true progress (T,) of each episode."""
    from envs.chain import task_episodes
    from predictor.online import OnlinePipeline

    pipe = OnlinePipeline(model, graph, adapt="none")
    out = []
    for ep in task_episodes(graph, subject, count=count, seed=seed):
        raw: list[np.ndarray] = []
        trace = pipe.run_episode(ep, on_frame=lambda o, t, raw=raw: raw.append(o.raw))
        out.append((np.array(raw), trace.truth, trace.true_progress))
    return out


def decode(graph, data, options: dict):
    """EpisodeTraces of the decoder with ``options`` over cached episodes, and ms per frame."""
    from predictor.online import EpisodeTrace
    from taskgraph.decoder import GraphDecoder

    decoder = GraphDecoder(graph, **options)
    traces, times = [], []
    for probs, truth, true_progress in data:
        start = time.perf_counter()
        t = decoder.decode(probs)
        times.append((time.perf_counter() - start) * 1e3 / len(probs))
        traces.append(EpisodeTrace(truth=truth, raw=t.raw, masked=t.masked, filtered=t.filtered, progress=t.progress,
                                   true_progress=true_progress, error_cm2=np.full(len(truth), np.nan),
                                   ms=np.full(len(truth), times[-1])))
    return traces


def error_kinds(graph, data) -> dict:
    """Raw errors split into previous / plausible / impossible (fractions of all frames), and the
    accuracy of the oracle mask."""
    import taskgraph as tg

    counts = np.zeros(3)
    oracle_right = frames = 0
    for probs, truth, _ in data:
        prev = np.full(len(truth), -1)
        allowed = np.zeros((len(truth), len(graph.actions)), dtype=bool)
        bounds = np.concatenate([[0], np.flatnonzero(np.diff(truth)) + 1, [len(truth)]])
        done: set[str] = set()
        last = None
        for a, b in itertools.pairwise(bounds):
            for name in tg.allowed_next(graph, done, last=last):
                allowed[a:b, graph.index[name]] = True
            if last is not None:
                prev[a:b] = graph.index[last]
            name = graph.actions[truth[a]]
            if name in graph.steps and name in tg.allowed_next(graph, done):
                done.add(name)
            last = name
        raw = probs.argmax(1)
        wrong = raw != truth
        is_prev = wrong & (raw == prev)
        plausible = wrong & ~is_prev & allowed[np.arange(len(truth)), raw]
        counts += [is_prev.sum(), plausible.sum(), (wrong & ~is_prev & ~plausible).sum()]
        allowed[np.arange(len(truth)), truth] = True  # the current action stays possible
        oracle = np.argmax(np.where(allowed, probs + 1e-12, 0.0), axis=1)
        oracle_right += int(np.sum(oracle == truth))
        frames += len(truth)
    kinds = dict(zip(("previous", "plausible", "impossible"), (counts / frames).tolist()))
    return {"raw_error_kinds": kinds, "oracle_mask_accuracy": oracle_right / frames}


def main() -> None:
    import torch

    import taskgraph as tg
    from predictor.online import action_frames
    from predictor.whole_task import whole_task_metrics
    from taskgraph.atomic import write_text

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default=str(ROOT / "tasks" / "card_making.aog"))
    parser.add_argument("--model", help="a trained model (default: train one on --train-subject)")
    parser.add_argument("--train-subject", default="steady")
    parser.add_argument("--train-episodes", type=int, default=40)
    parser.add_argument("--episodes", type=int, default=20, help="whole-task episodes per streamed subject")
    parser.add_argument("--tune", default="steady:12,brisk:11", help="SUBJECT:SEED,... used to choose settings")
    parser.add_argument("--report", default="careful:22,lefty:22,shaky:22", help="SUBJECT:SEED,... reported")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    graph = tg.load(args.task)

    started = time.perf_counter()
    if args.model:
        from predictor.io import load_model

        model, header = load_model(args.model, graph)
        durations = header.get("action_frames")
        if durations is None:
            from envs.synthetic import synthesize_episodes

            durations = action_frames(synthesize_episodes(graph, subject=args.train_subject,
                                                          episodes=args.train_episodes, seed=0), graph)
    else:
        model, demos = train(graph, args.train_subject, args.train_episodes, seed=0)
        durations = action_frames(demos, graph)
    print(f"model ready in {time.perf_counter() - started:.0f} s (trained on {args.train_subject!r})")

    report: dict = {"train_subject": args.train_subject, "episodes": args.episodes, "sets": {}}
    for role, spec in (("tune", args.tune), ("report", args.report)):
        for item in spec.split(","):
            subject, seed = item.split(":")
            data = cache(model, graph, subject, args.episodes, int(seed))
            entry = report["sets"][item] = {"role": role, **error_kinds(graph, data), "configs": {}}
            frames = sum(len(d[1]) for d in data)
            kinds = entry["raw_error_kinds"]
            print(f"\n== {subject} seed {seed} ({role}): {len(data)} episodes, {frames} frames; raw errors: "
                  f"previous {kinds['previous']:.3f}, plausible {kinds['plausible']:.3f}, impossible "
                  f"{kinds['impossible']:.3f}; oracle mask accuracy {entry['oracle_mask_accuracy']:.3f}")
            print(f"   {'decoder':<56}{'raw':>6}{'masked':>8}{'filter':>8}{'f/r err':>9}{'prog MAE':>10}"
                  f"{'latency':>9}{'ms/fr':>7}")
            for name, options in CONFIGS.items():
                options = {k: (durations if v == "durations" else v) for k, v in options.items()}
                m = whole_task_metrics(decode(graph, data, options), graph)
                entry["configs"][name] = m
                a = m["intention_accuracy"]
                print(f"   {name:<56}{a['raw']:6.3f}{a['masked']:8.3f}{a['filtered']:8.3f}"
                      f"{m['filtered_error_ratio']:9.2f}{m['progress_mae_actions']:10.2f}"
                      f"{m['switch_latency_frames']:9.1f}{m['ms_per_frame']['median']:7.3f}")
    print(f"\ndone in {time.perf_counter() - started:.0f} s")
    if args.json:
        write_text(args.json, json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
