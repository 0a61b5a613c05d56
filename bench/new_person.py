"""Generalisation to a new person: train on one synthetic subject, score every other one.

Issue 4's target is intention accuracy >= 0.95 and MSE <= 5.0 cm^2 on a person the model has
not seen. This records ``--episodes`` whole-task demos of ``--train`` (the training person),
trains the multi-task predictor with the default configuration (plus ``--set`` overrides), and
scores every window of ``--test-episodes`` demos of each other subject (a different seed):
intention accuracy and MSE (cm^2). With ``--protocol clips`` (default) the demos are cut into
one clip per action, the format of the public dataset on which the paper measured; with
``--protocol task`` they stay whole-task episodes, where the first frames of every action are
ambiguous (the window still shows the previous action).

    .venv/bin/python bench/new_person.py                    # train steady, test the other four
    .venv/bin/python bench/new_person.py --seeds 0,1 --json new_person.json
    .venv/bin/python bench/new_person.py --train steady,brisk --test careful --protocol task
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

TARGET_ACCURACY = 0.95
TARGET_MSE = 5.0


def _nested(assignments) -> dict:
    """``["augment.rotate_deg=5", "epochs=10"]`` -> ``{"augment": {"rotate_deg": 5}, "epochs": 10}`` (values as YAML)."""
    from predictor.config import load_yaml

    out: dict = {}
    for item in assignments:
        key, _, value = item.partition("=")
        *path, name = key.split(".")
        target = out
        for part in path:
            target = target.setdefault(part, {})
        target[name] = load_yaml(value)
    return out


def run(train_subject: str, test_subjects, episodes: int, test_episodes: int, seed: int, threads: int,
        overrides=(), model_overrides=(), save=None, protocol: str = "clips") -> dict:
    import torch

    import taskgraph as tg
    from envs import CARD_TASK
    from envs.synthetic import synthesize_episodes
    from predictor.config import config_from_dict
    from predictor.data import make_windows
    from predictor.train import score_windows, train_model

    torch.set_num_threads(threads)
    graph = tg.load(CARD_TASK)
    model_cfg, train_cfg = config_from_dict({"model": _nested(model_overrides),
                                             "train": {"seed": seed, "threads": threads, **_nested(overrides)}})
    def demos(subject, count, seed_):
        eps = synthesize_episodes(graph, subject=subject, episodes=count, seed=seed_)
        return [clip for e in eps for clip in e.clips()] if protocol == "clips" else eps

    people = train_subject.split(",")  # several: each records its share of the demos
    train_eps = [e for i, who in enumerate(people)
                 for e in demos(who, episodes // len(people) + (i < episodes % len(people)), seed)]
    start = time.perf_counter()
    result = train_model(train_eps, graph, model_cfg, train_cfg, quiet=True)
    seconds = time.perf_counter() - start
    model = result.model.eval()
    if save:
        from predictor.io import model_header, save_model

        save_model(f"{save}.seed{seed}.pt", model, model_header(graph, model, train_cfg))
    rows = {}
    for subject in test_subjects:
        eps = demos(subject, test_episodes, 1000 + seed)
        every = make_windows(eps, graph, model_cfg.n_history, model_cfg.horizon, min_history=model_cfg.min_history)
        scored = score_windows(model, every)
        rows[subject] = {"accuracy": scored["accuracy"], "mse_cm2": scored["mse_cm2"], "windows": len(every)}
    return {"train": train_subject, "protocol": protocol, "seed": seed, "train_seconds": seconds,
            "epochs": len(result.history),
            "overrides": list(overrides) + list(model_overrides), "subjects": rows}


def format_table(results: list[dict]) -> str:
    subjects = list(results[0]["subjects"])
    lines = [f"{'subject':<9} " + " ".join(f"{'seed ' + str(r['seed']):>17}" for r in results) + "   mean acc / MSE"]
    for s in subjects:
        cells = [f"{r['subjects'][s]['accuracy']:.3f} / {r['subjects'][s]['mse_cm2']:5.2f}" for r in results]
        acc = np.mean([r["subjects"][s]["accuracy"] for r in results])
        mse = np.mean([r["subjects"][s]["mse_cm2"] for r in results])
        ok = "ok" if acc >= TARGET_ACCURACY and mse <= TARGET_MSE else "MISSED"
        lines.append(f"{s:<9} " + " ".join(f"{c:>17}" for c in cells) + f"   {acc:.3f} / {mse:.2f} {ok}")
    what = "windows of action clips" if results[0]["protocol"] == "clips" else "windows of whole-task episodes"
    lines.append(f"({what}; train {results[0]['train']}, "
                 f"{np.mean([r['train_seconds'] for r in results]):.0f} s per model; "
                 f"targets: accuracy >= {TARGET_ACCURACY}, MSE <= {TARGET_MSE} cm^2)")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="examples:\n  " + "\n  ".join(__doc__.strip().splitlines()[-3:]))
    parser.add_argument("--train", default="steady",
                        help="the training subject, or several separated by commas (default steady)")
    parser.add_argument("--test", default="", help="comma-separated test subjects (default: all the others)")
    parser.add_argument("--episodes", type=int, default=40, help="training demos (default 40)")
    parser.add_argument("--test-episodes", type=int, default=10, help="demos per test subject (default 10)")
    parser.add_argument("--seeds", default="0", help="comma-separated seeds (default 0)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a TrainConfig field, e.g. augment.time_warp=0.3 (repeatable)")
    parser.add_argument("--model", action="append", default=[], metavar="KEY=VALUE",
                        help="override a PredictorConfig field, e.g. input_frame=relative (repeatable)")
    parser.add_argument("--json", metavar="OUT", help="also write the results as JSON")
    parser.add_argument("--save", metavar="PREFIX", help="also save each model as PREFIX.seedN.pt")
    parser.add_argument("--protocol", choices=("clips", "task"), default="clips",
                        help="clips: demos cut into one clip per action, as the public dataset (the paper's "
                             "protocol, default); task: whole-task episodes")
    args = parser.parse_args(argv)
    from envs.synthetic import SUBJECTS

    tests = [s for s in args.test.split(",") if s] or [s for s in SUBJECTS if s not in args.train.split(",")]
    results = [run(args.train, tests, args.episodes, args.test_episodes, int(seed), args.threads, args.set,
                   args.model, args.save, args.protocol) for seed in args.seeds.split(",")]
    print(format_table(results))
    if args.json:
        from taskgraph.atomic import write_text

        write_text(args.json, json.dumps({"results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
