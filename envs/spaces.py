"""Gymnasium spaces built from an AND-OR graph: what a task-stream environment observes and accepts.

- :func:`observation_space`: the wrist's position (metres) and velocity (metres per frame), (6,).
- :func:`prediction_space`: the agent's prediction, ``Dict(intention=Discrete(K), trajectory=Box(H, 3))``
  with ``K`` the task's actions (class index = position in ``graph.actions``) and ``H`` the horizon.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["OBSERVATION_BOUND", "TRAJECTORY_BOUND", "intention_space", "observation_space", "prediction_space", "trajectory_space"]

# Predicted positions are metres in the data's frame; 10 m bounds any tabletop workspace while
# keeping the Box finite, so sampling it (as the env checker does) gives usable values.
TRAJECTORY_BOUND = 10.0


# Observed positions (metres) and velocities (metres per frame) stay far inside these bounds for
# any tabletop recording; they are finite because Gymnasium's checker flags infinite ones.
OBSERVATION_BOUND = 100.0


def observation_space(bound: float = OBSERVATION_BOUND) -> spaces.Box:
    """``Box(-bound, bound, (6,), float32)``: x, y, z in metres, then vx, vy, vz in metres per frame."""
    return spaces.Box(low=-bound, high=bound, shape=(6,), dtype=np.float32)


def intention_space(graph) -> spaces.Discrete:
    """``Discrete(K)`` over the task's actions, in ``graph.actions`` (label) order."""
    return spaces.Discrete(len(graph.actions))


def trajectory_space(horizon: int, bound: float = TRAJECTORY_BOUND) -> spaces.Box:
    """``Box(-bound, bound, (horizon, 3), float32)``: the next ``horizon`` wrist positions in metres."""
    return spaces.Box(low=-bound, high=bound, shape=(horizon, 3), dtype=np.float32)


def prediction_space(graph, horizon: int, bound: float = TRAJECTORY_BOUND) -> spaces.Dict:
    """The action space: ``Dict(intention=Discrete(K), trajectory=Box(-bound, bound, (horizon, 3)))``."""
    return spaces.Dict({"intention": intention_space(graph), "trajectory": trajectory_space(horizon, bound)})
