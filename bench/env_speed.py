"""Environment throughput: steps per second of aog/CardMaking-v0, and synthesis time of whole episodes.

The agent is the cheapest possible one (it predicts that the hand stays put), so the figure is the
environment's own cost; episode resets (each synthesises a new whole-task episode) are included.

    .venv/bin/python bench/env_speed.py
    .venv/bin/python bench/env_speed.py --steps 50000 --vector 4
    .venv/bin/python bench/env_speed.py --json
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def single_env_speed(steps: int, seed: int = 0) -> dict:
    """Steps per second of one env over ``steps`` steps, resets included."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)

    env = gym.make("aog/CardMaking-v0")
    horizon = env.unwrapped.horizon
    obs, _ = env.reset(seed=seed)
    resets = 1
    start = time.perf_counter()
    for _ in range(steps):
        action = {"intention": 0, "trajectory": np.repeat(obs[None, :3], horizon, axis=0)}
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
            resets += 1
    seconds = time.perf_counter() - start
    env.close()
    return {"steps": steps, "seconds": seconds, "steps_per_s": steps / seconds, "episodes": resets}


def vector_env_speed(num_envs: int, steps: int, mode: str, seed: int = 0) -> dict:
    """Total env steps per second of ``make_vec`` with ``num_envs`` copies (``steps`` vector steps)."""
    import gymnasium as gym

    import envs  # noqa: F401

    vec = gym.make_vec("aog/CardMaking-v0", num_envs=num_envs, vectorization_mode=mode)
    horizon = vec.single_action_space["trajectory"].shape[0]
    obs, _ = vec.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        action = {"intention": np.zeros(num_envs, dtype=np.int64), "trajectory": np.repeat(obs[:, None, :3], horizon, axis=1)}
        obs, *_ = vec.step(action)
    seconds = time.perf_counter() - start
    vec.close()
    return {"mode": mode, "num_envs": num_envs, "seconds": seconds, "steps_per_s": num_envs * steps / seconds}


def synthesis_time(episodes: int, seed: int = 0) -> dict:
    """Seconds to synthesise ``episodes`` whole card-making episodes of the default subject."""
    import taskgraph as tg
    from envs import CARD_TASK
    from envs.synthetic import DEFAULT_SUBJECT, synthesize_episodes

    graph = tg.load(CARD_TASK)
    start = time.perf_counter()
    made = synthesize_episodes(graph, subject=DEFAULT_SUBJECT, episodes=episodes, seed=seed)
    seconds = time.perf_counter() - start
    return {"episodes": episodes, "seconds": seconds, "frames": int(sum(e.frames for e in made))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 2)[2],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20000, help="steps of the single env")
    parser.add_argument("--vector", type=int, default=2, help="copies in the vector envs (0 skips them)")
    parser.add_argument("--episodes", type=int, default=100, help="episodes to synthesise")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.vector < 0 or args.episodes < 1:
        print("error: --steps and --episodes must be >= 1 and --vector >= 0", file=sys.stderr)
        return 2
    result = {"single": single_env_speed(args.steps), "synthesis": synthesis_time(args.episodes)}
    if args.vector:
        result["vector"] = [vector_env_speed(args.vector, max(1, args.steps // (4 * args.vector)), m) for m in ("sync", "async")]
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    s = result["single"]
    print(f"aog/CardMaking-v0: {s['steps_per_s']:,.0f} steps/s ({s['steps']} steps, {s['episodes']} episodes, resets included)")
    for v in result.get("vector", []):
        print(f"make_vec {v['mode']:>5} x{v['num_envs']}: {v['steps_per_s']:,.0f} env steps/s")
    y = result["synthesis"]
    print(f"synthesised {y['episodes']} card-making episodes ({y['frames']:,} frames) in {y['seconds']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
