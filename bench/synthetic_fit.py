"""Compare the default synthetic subject with actor A of the public Kinect dataset, per action.

Prints, for every action of the card task, actor A's mean clip duration (s) and mean wrist speed
(cm/s) next to the synthetic subject's (whole-task episodes, each action chained after the
previous one), and their ratios. Exits 1 when any ratio is outside [0.7, 1.3], 2 on bad input.

    .venv/bin/python bench/synthetic_fit.py
    .venv/bin/python bench/synthetic_fit.py --kinect ../shared/data/human_kinect_actorA.pkl --episodes 200
    .venv/bin/python bench/synthetic_fit.py --subject brisk --json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_KINECT = ROOT.parent / "shared" / "data" / "human_kinect_actorA.pkl"
TOLERANCE = (0.7, 1.3)


def compare(kinect_path, *, subject=None, episodes: int = 100, seed: int = 0, split: str = "train", graph=None):
    """Per-action rows ``{action, actor_duration_s, synth_duration_s, duration_ratio, actor_speed_cm_s,
    synth_speed_cm_s, speed_ratio, actor_clips, synth_segments}`` and the synthesis time in seconds."""
    import taskgraph as tg
    from envs.importers import import_kinect
    from envs.synthetic import DEFAULT_SUBJECT, action_statistics, synthesize_episodes

    graph = graph or tg.load(ROOT / "tasks" / "card_making.aog")
    actor = action_statistics(import_kinect(kinect_path, split), graph)
    start = time.perf_counter()
    synth_eps = synthesize_episodes(graph, subject=subject or DEFAULT_SUBJECT, episodes=episodes, seed=seed)
    seconds = time.perf_counter() - start
    synth = action_statistics(synth_eps, graph)
    rows = []
    for name in graph.actions:
        a, s = actor.get(name), synth.get(name)
        if a is None or s is None:
            rows.append({"action": name, "missing": "actor A" if a is None else "synthetic"})
            continue
        rows.append(
            {
                "action": name,
                "actor_duration_s": a["duration_s"],
                "synth_duration_s": s["duration_s"],
                "duration_ratio": s["duration_s"] / a["duration_s"],
                "actor_speed_cm_s": a["speed_cm_s"],
                "synth_speed_cm_s": s["speed_cm_s"],
                "speed_ratio": s["speed_cm_s"] / a["speed_cm_s"],
                "actor_clips": a["count"],
                "synth_segments": s["count"],
            }
        )
    return rows, seconds


def is_within(row: dict, tolerance=TOLERANCE) -> bool:
    low, high = tolerance
    return "missing" not in row and all(low <= row[k] <= high for k in ("duration_ratio", "speed_ratio"))


def format_table(rows: list[dict]) -> str:
    head = (
        f"{'action':<20} {'dur A s':>8} {'dur syn':>8} {'ratio':>6}   {'v A cm/s':>9} {'v syn':>7} {'ratio':>6}  ok"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        if "missing" in r:
            lines.append(f"{r['action']:<20} no clips in {r['missing']}")
            continue
        lines.append(
            f"{r['action']:<20} {r['actor_duration_s']:8.2f} {r['synth_duration_s']:8.2f} {r['duration_ratio']:6.2f}   "
            f"{r['actor_speed_cm_s']:9.1f} {r['synth_speed_cm_s']:7.1f} {r['speed_ratio']:6.2f}  "
            f"{'yes' if is_within(r) else 'NO'}"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kinect", default=os.environ.get("AOG_KINECT_DATA", str(DEFAULT_KINECT)),
                        help="the public Kinect .pkl (trusted files only: loading a pickle can run code)")
    parser.add_argument("--split", default="train", choices=("train", "valid"))
    parser.add_argument("--subject", default=None, help="synthetic subject (default: envs.synthetic.DEFAULT_SUBJECT)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    try:
        rows, seconds = compare(args.kinect, subject=args.subject, episodes=args.episodes, seed=args.seed, split=args.split)
    except Exception as exc:  # package errors carry exit_code 2; anything else is a bug and should show
        if getattr(exc, "exit_code", None) is None:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return int(exc.exit_code)
    ok = all(is_within(r) for r in rows)
    if args.json:
        print(json.dumps({"rows": rows, "synthesis_seconds": seconds, "episodes": args.episodes, "ok": ok}, indent=2))
    else:
        print(format_table(rows))
        print(f"\nsynthesised {args.episodes} episodes in {seconds:.2f} s; "
              f"all ratios within {TOLERANCE}: {'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
