"""A person's second session: what to start from after adapting to them once.

Session 1 adapts a trained model (NRLS-PAA, k=5, one block per output neuron) to a synthetic
person over ``--first`` whole-task episodes. Session 2 streams ``--later`` other episodes of the
same person (another seed) from each start, with and without adaptation, and prints the
trajectory MSE (cm^2) of each: the trained weights; the mean of session 1's adapted weights (what
``save_adaptation`` keeps by default); its last weights; and carrying on where session 1 left
the adaptor (its last weights and P: ``Adaptor.state`` / ``resume``, ``aog progress --adapted``).
The README's table comes from this script with the model ``make demo`` trains.

    .venv/bin/python bench/person_sessions.py                       # demo-output/model.pt, 4 people
    .venv/bin/python bench/person_sessions.py --persons lefty --first 3 --later 5 --json sessions.json
    .venv/bin/python bench/person_sessions.py --model card.pt
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

COLUMNS = ("trained", "trained + NRLS-PAA", "mean", "mean + NRLS-PAA", "last", "last + NRLS-PAA",
           "carried on (last + P)")


def run(model_path: str, persons, first: int, later: int, seed_first: int, seed_later: int, log=print) -> dict:
    import torch

    import taskgraph as tg
    from envs import CARD_TASK
    from envs.synthetic import synthesize_episodes
    from predictor.io import load_model
    from predictor.online import OnlinePipeline

    torch.set_num_threads(1)  # the pipeline's own setting: a frame is a chain of tiny operations
    graph = tg.load(CARD_TASK)
    model, header = load_model(model_path, graph)
    decoder = {"duration": header["action_frames"]} if header.get("action_frames") else {}

    def mse(adapt, episodes, **options):
        if adapt == "nrls":
            options = {"block": "neuron", **options}
        pipe = OnlinePipeline(model, graph, adapt=adapt, k=5, adapt_options=options, decoder_options=decoder)
        errors = np.concatenate([pipe.run_episode(episode).error_cm2 for episode in episodes])
        return float(np.nanmean(errors)), pipe

    rows = {}
    for person in persons:
        start = time.perf_counter()
        session1 = synthesize_episodes(graph, subject=person, episodes=first, seed=seed_first)
        session2 = synthesize_episodes(graph, subject=person, episodes=later, seed=seed_later)
        _, pipe = mse("nrls", session1)
        mean, state = pipe.adaptor.averaged(), pipe.adaptor.state()
        runs = [("none", {}), ("nrls", {}), ("none", {"start": mean}), ("nrls", {"start": mean}),
                ("none", {"start": state.weights}), ("nrls", {"start": state.weights}), ("nrls", {"resume": state})]
        rows[person] = dict(zip(COLUMNS, (mse(adapt, session2, **options)[0] for adapt, options in runs)))
        log(f"{person}: " + ", ".join(f"{k} {v:.2f}" for k, v in rows[person].items())
            + f" ({time.perf_counter() - start:.0f} s)")
    return {"model": model_path, "first_episodes": first, "later_episodes": later, "seeds": [seed_first, seed_later],
            "mse_cm2": rows}


def main(argv=None) -> int:
    from envs.synthetic import SUBJECTS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="examples:\n" + "\n".join(
                                         "  " + line.strip() for line in __doc__.splitlines() if "bench/" in line))
    parser.add_argument("--model", default="demo-output/model.pt", help="a card-task model (default: make demo's)")
    parser.add_argument("--persons", default="lefty,careful,shaky,brisk",
                        help=f"comma-separated synthetic subjects (of {', '.join(SUBJECTS)})")
    parser.add_argument("--first", type=int, default=5, help="episodes adapted in session 1 (default 5)")
    parser.add_argument("--later", type=int, default=10, help="episodes of session 2 (default 10)")
    parser.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    persons = [p for p in args.persons.split(",") if p]
    unknown = [p for p in persons if p not in SUBJECTS]
    if unknown or not persons:
        parser.error(f"--persons: unknown subject(s) {', '.join(unknown) or '(none given)'}; choose from "
                     f"{', '.join(SUBJECTS)}")
    if args.first < 1 or args.later < 1:
        parser.error("--first and --later must be at least 1")
    from predictor.errors import PredictorError

    try:
        result = run(args.model, persons, args.first, args.later, 10, 3)
    except PredictorError as exc:  # a missing or foreign model file, named by its path
        print(f"person_sessions: {exc}", file=sys.stderr)
        return 2
    print("| person | " + " | ".join(COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for person, row in result["mse_cm2"].items():
        print(f"| {person} | " + " | ".join(f"{row[c]:.2f}" for c in COLUMNS) + " |")
    if args.json:
        from taskgraph.atomic import write_text

        write_text(args.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
