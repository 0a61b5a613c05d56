"""TaskStreamEnv: a person's wrist, streamed frame by frame along executions the task graph allows.

The agent is a predictor: at every frame it observes the wrist and answers with the person's
current intention and the next ``horizon`` wrist positions; the reward scores the prediction
whose truth has just become known. ``docs/environments.md`` documents the spaces, the reward and
the episode end the way Gymnasium documents its environments.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np

from . import synthetic
from .chain import ClipLibrary
from .errors import StreamError
from .spaces import OBSERVATION_BOUND, observation_space, prediction_space

__all__ = ["ClipLibrary", "StreamError", "TaskStreamEnv"]


class TaskStreamEnv(gym.Env):
    """Predict a person's intention and wrist trajectory while they perform a task.

    Parameters
    ----------
    task : path or taskgraph.AndOrGraph
        The ``.aog`` task.
    source : str, Subject or path
        A synthetic subject's name (:data:`envs.synthetic.SUBJECTS`) or a :class:`Subject`, or a
        recorded dataset folder to replay.
    n_history : int >= 2
        Frames in ``info["history"]``; the episode's first observation is frame ``n_history - 1``.
    horizon : int >= 1
        H, the number of future positions an action predicts; the reward comes H steps later.
    render_mode : None, "rgb_array" or "ansi"
    intention_bonus : float >= 0
        Reward added when the scored prediction's intention was right.
    layout : Layout, path or None
        The workspace layout (synthetic subjects need one; default: next to the task file). For a
        replayed dataset it is optional and only drawn.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array", "ansi"], "render_fps": 20}

    def __init__(
        self,
        task,
        source: str | os.PathLike | synthetic.Subject = synthetic.DEFAULT_SUBJECT,
        n_history: int = 20,
        horizon: int = 10,
        render_mode: str | None = None,
        *,
        intention_bonus: float = 10.0,
        layout=None,
    ):
        import taskgraph as tg

        if not isinstance(task, (tg.AndOrGraph, str, os.PathLike)):
            raise StreamError(f"task must be a taskgraph.AndOrGraph or the path of a .aog file; got {task!r}")
        self.graph = task if isinstance(task, tg.AndOrGraph) else tg.load(task)
        for name, value, low in (("n_history", n_history, 2), ("horizon", horizon, 1)):
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
                raise StreamError(f"{name} must be an integer >= {low}; got {value!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise StreamError(f"render_mode must be None or one of {self.metadata['render_modes']}; got {render_mode!r}")
        if not isinstance(intention_bonus, (int, float)) or not math.isfinite(intention_bonus) or intention_bonus < 0:
            raise StreamError(f"intention_bonus must be a finite number >= 0; got {intention_bonus!r}")
        self.n_history, self.horizon = int(n_history), int(horizon)
        self.render_mode = render_mode
        self.intention_bonus = float(intention_bonus)
        self.subject: synthetic.Subject | None = None
        self.clips: ClipLibrary | None = None
        if isinstance(source, synthetic.Subject) or (isinstance(source, str) and source in synthetic.SUBJECTS):
            self.subject = synthetic.get_subject(source)
            self.layout = synthetic.resolve_layout(layout, self.graph)
            self.source_name = self.subject.name
            self.places = synthetic.subject_places(self.layout, self.subject)
            self.places["rest"] = synthetic.rest_position(self.layout, self.subject)
        elif isinstance(source, (str, os.PathLike)) and Path(source).is_dir():
            self.clips = self._clips(source)
            self.source_name = f"dataset:{Path(source).name}"
            self.layout = self._optional_layout(layout)
            self.places = dict(self.layout.places) if self.layout else {}
        else:
            raise StreamError(
                f"source must be a synthetic subject ({', '.join(synthetic.SUBJECTS)}) or a dataset folder; "
                f"got {source!r}" + (" (no such folder)" if isinstance(source, (str, os.PathLike)) else "")
            )
        self.observation_space = observation_space()
        self.action_space = prediction_space(self.graph, self.horizon)
        self._class = {self.graph.labels[a]: i for i, a in enumerate(self.graph.actions)}
        self._renderer = None
        self._obs = None
        self._ended = False

    def _clips(self, path) -> ClipLibrary:
        """The clips of the dataset folder ``path``, refused if a position lies outside the observation space."""
        from .dataset import load_dataset

        data = load_dataset(path, self.graph)
        for entry, episode in zip(data.entries, data.episodes):
            reach = float(np.abs(episode.positions[episode.valid]).max(initial=0.0))
            if reach > OBSERVATION_BOUND:
                raise StreamError(
                    f"{path}: error: episode {entry['file']} ({episode.source or 'no source'}) holds a position "
                    f"{reach:.4g} m from the origin, outside the observation space's bound of {OBSERVATION_BOUND:g}; "
                    "positions are metres (was it recorded in cm or mm without --units?)"
                )
        return ClipLibrary(data.episodes, self.graph, where=str(path))

    def _optional_layout(self, layout):
        if layout is not None:
            return synthetic.resolve_layout(layout, self.graph)
        path = synthetic.default_layout_path(self.graph)
        return synthetic.load_layout(path, self.graph) if path.is_file() else None

    # -- episode construction ----------------------------------------------------------------
    def _new_episode(self, rng: np.random.Generator) -> None:
        import taskgraph as tg

        if self.subject is not None:
            episode = synthetic.synthesize_episode(self.graph, self.layout, self.subject, rng)
            positions = episode.positions[:, 0, :].astype(np.float64)  # (T, 3)
            labels, execution, lengths = episode.labels, episode.meta["execution"], episode.meta["action_frames"]
        else:
            positions, labels, execution, lengths = self.clips.episode(self.graph, rng)
        frames = len(positions)
        if frames < self.n_history + 1:
            raise StreamError(
                f"an episode has {frames} frames but n_history={self.n_history} needs at least {self.n_history + 1}; "
                "lower n_history"
            )
        velocity = np.diff(positions, axis=0, prepend=positions[:1])  # (T, 3) metres per frame, 0 at frame 0
        obs = np.concatenate([positions, velocity], axis=1).astype(np.float32)  # (T, 6)
        if not np.all(np.abs(obs) <= OBSERVATION_BOUND):  # chained clips can drift, or jump, past the bound
            raise StreamError(
                f"an episode from {self.source_name} reaches {float(np.abs(obs).max()):.4g} (m, or m per frame), "
                f"outside the observation space's bound of {OBSERVATION_BOUND:g}; positions are metres"
            )
        self._positions = positions
        self._obs = obs
        self._labels = labels
        self._classes = np.array([self._class[int(l)] for l in labels], dtype=np.int64)  # (T,)
        self._execution = list(execution)
        # Per frame: task progress counting the actions finished by that frame (an action is
        # finished on its last frame), and the fraction of the current action done.
        self._progress = np.zeros(frames)
        self._action_progress = np.zeros(frames)
        done: list[str] = []
        stops = np.cumsum(lengths)
        for name, a, b in zip(self._execution, stops - np.asarray(lengths), stops):
            before = tg.progress(self.graph, done)
            self._progress[a:b] = before
            self._action_progress[a:b] = (np.arange(a, b) - a + 1) / (b - a)
            done.append(name)
            self._progress[b - 1] = tg.progress(self.graph, done)
        self._frames = frames

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._new_episode(np.random.default_rng(int(self.np_random.integers(2**63))))
        self._t = self.n_history - 1
        self._pred_traj = np.zeros((self.horizon, self.horizon, 3))  # ring buffer by frame % H
        self._pred_int = np.zeros(self.horizon, dtype=np.int64)
        self._last_prediction = None
        self._last_score = (False, 0.0, False, -1)
        self._ended = False
        if self._renderer is not None:
            self._renderer.reset(self)
        return self._obs[self._t].copy(), self._info()

    def step(self, action):
        if self._obs is None:
            raise StreamError("call reset() before step()")
        if self._ended:
            raise StreamError(f"the episode has ended (terminated at frame {self._t}); call reset() before step()")
        intention, trajectory = self._check_action(action)
        t = self._t
        self._pred_int[t % self.horizon] = intention
        self._pred_traj[t % self.horizon] = trajectory
        self._last_prediction = (intention, trajectory)
        self._t = t = t + 1
        reward, score = 0.0, (False, 0.0, False, -1)
        made = t - self.horizon  # the frame whose prediction's truth is now complete
        if made >= self.n_history - 1:
            truth = self._positions[made + 1 : made + 1 + self.horizon]  # (H, 3)
            predicted = self._pred_traj[made % self.horizon]  # (H, 3)
            error = float(np.mean(np.sum((predicted - truth) ** 2, axis=1))) * 1e4  # m^2 -> cm^2
            correct = bool(self._pred_int[made % self.horizon] == self._classes[made])
            reward = -error + (self.intention_bonus if correct else 0.0)
            score = (True, error, correct, made)
        self._last_score = score
        terminated = self._ended = t >= self._frames - 1
        return self._obs[t].copy(), float(reward), bool(terminated), False, self._info()

    def _check_action(self, action) -> tuple[int, np.ndarray]:
        if not isinstance(action, dict) or set(action) != {"intention", "trajectory"}:
            raise StreamError(
                "the action must be a dict with keys 'intention' (class index) and 'trajectory' "
                f"(({self.horizon}, 3) metres); got {type(action).__name__}"
                + (f" with keys {sorted(action)}" if isinstance(action, dict) else "")
            )
        classes = len(self.graph.actions)
        intention = action["intention"]
        # What Discrete(K) holds: a Python or numpy integer, or a 0-d integer array; never a bool,
        # a float or a string that would merely convert to one.
        if isinstance(intention, (bool, np.bool_)) or not (
            isinstance(intention, (int, np.integer))
            or (isinstance(intention, np.ndarray) and intention.shape == () and np.issubdtype(intention.dtype, np.integer))
        ):
            raise StreamError(
                f"intention must be an integer class index in [0, {classes}); got {intention!r} "
                f"({type(intention).__name__})"
            )
        if not 0 <= int(intention) < classes:
            raise StreamError(f"intention must be an integer class index in [0, {classes}); got {intention!r}")
        try:
            trajectory = np.asarray(action["trajectory"])
        except (TypeError, ValueError) as exc:  # e.g. ragged nested lists
            raise StreamError(f"trajectory must be a ({self.horizon}, 3) array of positions in metres; {exc}") from exc
        if trajectory.dtype.kind not in "iuf":
            raise StreamError(
                f"trajectory must be a ({self.horizon}, 3) array of real numbers (metres); got dtype {trajectory.dtype}"
                + (f" from {action['trajectory']!r}" if trajectory.ndim == 0 else "")
            )
        if trajectory.shape != (self.horizon, 3):
            raise StreamError(f"trajectory must be ({self.horizon}, 3) positions in metres; got shape {trajectory.shape}")
        trajectory = trajectory.astype(np.float64)
        if not np.all(np.isfinite(trajectory)):
            raise StreamError("trajectory must be finite; it holds NaN or inf")
        box = self.action_space["trajectory"]
        if np.any(trajectory < box.low) or np.any(trajectory > box.high):
            raise StreamError(
                f"trajectory must lie within the action space's bounds [{float(box.low.min()):g}, {float(box.high.max()):g}] m; "
                f"got values in [{trajectory.min():g}, {trajectory.max():g}]. Predict metres, not centimetres"
            )
        return int(intention), trajectory

    def _info(self) -> dict:
        t = self._t
        scored, error, correct, made = self._last_score
        label = int(self._labels[t])
        return {
            "label": label,
            "intention": int(self._classes[t]),
            "action_name": self.graph.actions[int(self._classes[t])],
            "progress": float(self._progress[t]),
            "action_progress": float(self._action_progress[t]),
            "frame": int(t),
            "frames": int(self._frames),
            "history": self._obs[t - self.n_history + 1 : t + 1].copy(),
            "scored": bool(scored),
            "scored_frame": int(made),
            "error_cm2": float(error),
            "intention_correct": bool(correct),
            "source": self.source_name,
        }

    # -- rendering ---------------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() was called with render_mode=None; pass render_mode='rgb_array' or 'ansi'")
            return None
        if self._obs is None:
            raise StreamError("call reset() before render()")
        from . import render

        if self.render_mode == "ansi":
            return render.status_line(self)
        if self._renderer is None:
            self._renderer = render.FrameRenderer()
            self._renderer.reset(self)
        return self._renderer.draw(self)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
