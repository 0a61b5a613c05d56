"""Does online adaptation help on a new person? NRLS-PAA against its baselines on synthetic subjects.

Trains (or loads) a predictor on one synthetic subject, then streams whole-task episodes of another
subject through every adaptor with :func:`predictor.adapt.run_stream` (predict, score, then update)
and prints one row per setting: intention accuracy, trajectory MSE (cm^2), its change against no
adaptation, updates skipped, and the median ms per update. Targets (issue 5): 5-step NRLS-PAA cuts
the MSE by >= 28 % and beats tuned SGD and Adam; decoupled P within 5 % of dense.

``--tune`` instead grid-searches the learning rates of SGD and Adam (and p0 of RLS-PAA) on tuning
subjects that are never the evaluation subject, and prints the best of each.

    .venv/bin/python bench/adapt_quality.py                      # train on steady, adapt to lefty
    .venv/bin/python bench/adapt_quality.py --subject brisk --rows none,nrls:neuron:5,adam:5
    .venv/bin/python bench/adapt_quality.py --tune --tune-subjects careful,shaky
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TASK = ROOT / "tasks" / "card_making.aog"
DEFAULT_ROWS = ("none,nrls:dense:1,nrls:dense:2,nrls:dense:5,nrls:neuron:1,nrls:neuron:2,nrls:neuron:5,"
                "rls:5,sgd:5,adam:5")
# A first coarse scan (1 episode per tuning subject) over 1e-5 ... 1e-1 put the optima near 3e-2
# (SGD), 1e-3 (Adam) and 1e-3 (RLS p0); these grids refine around them on longer streams.
SGD_GRID = (1e-3, 3e-3, 1e-2, 3e-2)
ADAM_GRID = (1e-4, 3e-4, 1e-3, 3e-3)
RLS_P0_GRID = (1e-4, 3e-4, 1e-3, 1e-2)


def get_model(graph, args):
    """Load ``--model`` if it exists, else train one on ``--train-subject`` and save it there."""
    from predictor.io import load_model, model_header, save_model

    path = Path(args.model)
    if path.is_file():
        model, _ = load_model(path, graph)
        return model
    from envs.synthetic import synthesize_episodes
    from predictor.config import TrainConfig
    from predictor.train import train_model

    episodes = synthesize_episodes(graph, subject=args.train_subject, episodes=args.train_episodes, seed=args.seed)
    print(f"training on {len(episodes)} episodes of {args.train_subject!r} (at most {args.train_seconds:g} s)...",
          file=sys.stderr)
    result = train_model(episodes, graph, train=TrainConfig(seed=args.seed, max_seconds=args.train_seconds,
                                                            threads=1), quiet=True)
    print(f"  {result.best_epoch} epochs, {result.seconds:.0f} s, val MSE "
          f"{result.history[result.best_epoch - 1]['val_mse_cm2']:.2f} cm^2", file=sys.stderr)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_model(path, result.model, model_header(graph, result.model, train_subject=args.train_subject))
    return result.model


def parse_rows(text: str) -> list[tuple[str, dict, int]]:
    """``nrls:neuron:5`` -> ("nrls", {"block": "neuron"}, 5); ``sgd:5``; ``none``; ``adam:5:lr=1e-4``;
    ``nrls:dense:5:variance_bound=none`` (the option None)."""
    rows = []
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        parts = item.split(":")
        method, options, k = parts[0], {}, 1
        for p in parts[1:]:
            if p.isdigit():
                k = int(p)
            elif "=" in p:
                key, value = p.split("=", 1)
                try:
                    options[key] = int(value) if value.isdigit() else float(value)
                except ValueError:  # intention=trained; variance_bound=none is None (the paper's algorithm)
                    options[key] = None if value == "none" else value
            else:
                options["block"] = p
        rows.append((method, options, k))
    return rows


def stream_row(model, episodes, graph, method, options, k, baseline=None):
    from predictor.adapt import run_stream

    t0 = time.perf_counter()
    result = run_stream(model, episodes, graph, method, k, **options)
    row = result.summary(baseline)
    row["seconds"] = time.perf_counter() - t0
    row["mse_by_episode"] = [float(result.sq_error_cm2[result.episode == e].mean())
                             for e in sorted(set(result.episode.tolist()))]
    return result, row


def format_row(row) -> str:
    name = row["method"] + (f" {row['block']}" if row["method"] == "nrls" else "")
    change = row.get("mse_change")
    change_text = "-" if change is None or row["method"] == "none" else f"{100 * change:+.1f}%"
    episodes = " ".join(f"{v:.2f}" for v in row.get("mse_by_episode", []))
    return (f"{name:<13} {row['k']:>2} {row['accuracy']:>8.3f} {row['mse_cm2']:>9.3f} {change_text:>8} "
            f"{row['skipped']:>7} {row['median_update_ms']:>8.2f} {row['samples']:>7}  {episodes}")


HEADER = (f"{'method':<13} {'k':>2} {'accuracy':>8} {'MSE cm2':>9} {'vs none':>8} {'skipped':>7} {'ms/upd':>8} "
          f"{'samples':>7}  MSE per episode")


def evaluate(args) -> dict:
    import taskgraph as tg
    from envs.synthetic import synthesize_episodes

    graph = tg.load(TASK)
    model = get_model(graph, args)
    episodes = synthesize_episodes(graph, subject=args.subject, episodes=args.episodes, seed=args.seed + 1000)
    print(f"streaming {len(episodes)} episodes ({sum(e.frames for e in episodes)} frames) of {args.subject!r}; "
          f"model trained on {args.train_subject!r}", file=sys.stderr)
    print(HEADER)
    print("-" * len(HEADER))
    rows, baseline = [], None
    for method, options, k in parse_rows(args.rows):
        result, row = stream_row(model, episodes, graph, method, options, k, baseline)
        if method == "none" and baseline is None:
            baseline = result
        rows.append(row)
        print(format_row(row), flush=True)
    return {"subject": args.subject, "train_subject": args.train_subject, "episodes": args.episodes,
            "rows": rows}


def tune(args) -> dict:
    """Grid search on the tuning subjects: mean MSE over them for each value; the best is printed."""
    import numpy as np

    import taskgraph as tg
    from envs.synthetic import synthesize_episodes

    graph = tg.load(TASK)
    model = get_model(graph, args)
    subjects = [s.strip() for s in args.tune_subjects.split(",") if s.strip()]
    if args.subject in subjects:
        raise SystemExit(f"error: the evaluation subject {args.subject!r} must not be a tuning subject")
    streams = {s: synthesize_episodes(graph, subject=s, episodes=args.tune_episodes, seed=args.seed + 2000)
               for s in subjects}
    k = args.tune_k
    base = {s: stream_row(model, eps, graph, "none", {}, k)[0] for s, eps in streams.items()}
    out = {"subjects": subjects, "k": k, "episodes": args.tune_episodes, "grids": {}}
    for method, key, grid in (("sgd", "lr", SGD_GRID), ("adam", "lr", ADAM_GRID), ("rls", "p0", RLS_P0_GRID)):
        scores = []
        for value in grid:
            changes = []
            for s, eps in streams.items():
                _, row = stream_row(model, eps, graph, method, {key: value}, k, base[s])
                changes.append(row["mse_change"])
            scores.append(float(np.mean(changes)))
            print(f"{method:<5} {key}={value:<8g} mean MSE change {100 * scores[-1]:+.1f}%  "
                  f"({', '.join(f'{100 * c:+.1f}%' for c in changes)})", flush=True)
        best = grid[int(np.argmin(scores))]
        out["grids"][method] = {"param": key, "values": list(grid), "mean_mse_change": scores, "best": best}
        print(f"  best {method} {key} = {best:g}", flush=True)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--subject", default="lefty", help="the new person (evaluation subject)")
    parser.add_argument("--train-subject", default="steady")
    parser.add_argument("--episodes", type=int, default=2, help="whole-task episodes of the new subject streamed")
    parser.add_argument("--train-episodes", type=int, default=30)
    parser.add_argument("--train-seconds", type=float, default=240.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model", default=str(ROOT / "demo-output" / "adapt_quality_model.pt"),
                        help="model file: loaded if present, else trained and saved here")
    parser.add_argument("--rows", default=DEFAULT_ROWS, help="METHOD[:BLOCK][:K][:OPTION=VALUE], comma-separated")
    parser.add_argument("--json", metavar="OUT", help="write the rows as JSON")
    parser.add_argument("--tune", action="store_true", help="tune SGD/Adam learning rates and RLS p0 instead")
    parser.add_argument("--tune-subjects", default="careful,shaky")
    parser.add_argument("--tune-episodes", type=int, default=3)
    parser.add_argument("--tune-k", type=int, default=5)
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    result = tune(args) if args.tune else evaluate(args)
    if args.json:
        from taskgraph.atomic import write_text

        write_text(args.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
