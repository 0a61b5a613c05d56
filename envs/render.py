"""Pictures of a task-stream environment: an RGB top view of the table and a one-line status.

:class:`FrameRenderer` draws, seen from above (x lateral, z depth from the camera), the table,
the layout's items, the hand's recent trail, the agent's latest predicted path, the true future
path (faint) and a progress bar. It uses matplotlib's object API with the Agg canvas (no pyplot,
no global state), builds the figure once and only moves its artists afterwards.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FrameRenderer", "status_line"]

TRAIL = 40  # frames of trail drawn behind the hand


def status_line(env) -> str:
    """One line: frame, current action and its progress, task progress, the last scored prediction."""
    info = env._info()
    scored = ""
    if info["scored"]:
        scored = f" | scored frame {info['scored_frame']}: {info['error_cm2']:8.1f} cm^2, intention {'ok' if info['intention_correct'] else 'wrong'}"
    guess = ""
    if env._last_prediction is not None:
        guess = f" | predicted {env.graph.actions[env._last_prediction[0]]}"
    return (
        f"frame {info['frame']:4d}/{info['frames'] - 1} | {info['action_name']} ({info['label']}) "
        f"{info['action_progress']:4.0%} | task {info['progress']:4.0%}{guess}{scored}"
    )


class FrameRenderer:
    """Draws RGB frames of one environment (``width`` x ``height`` pixels)."""

    def __init__(self, width: int = 640, height: int = 560):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.dpi = 80
        self.figure = Figure(figsize=(width / self.dpi, height / self.dpi), dpi=self.dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.ax = self.figure.add_axes((0.09, 0.2, 0.88, 0.72))
        self.bar = self.figure.add_axes((0.09, 0.06, 0.88, 0.045))
        self._artists = None

    def reset(self, env) -> None:
        """Fit the view to this episode's path and the layout's items, and (re)build the artists."""
        from matplotlib.collections import LineCollection
        from matplotlib.patches import FancyBboxPatch

        ax, bar = self.ax, self.bar
        ax.clear()
        bar.clear()
        cm = env._positions * 100.0  # (T, 3)
        points = [cm[:, [0, 2]]] + [np.asarray(p)[None, [0, 2]] * 100.0 for p in env.places.values()]
        xz = np.concatenate(points)
        low, high = xz.min(axis=0) - 8.0, xz.max(axis=0) + 8.0
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(high[1], low[1])  # depth grows downwards: the camera is at the top edge
        ax.set_aspect("equal", adjustable="box")
        ax.set_facecolor("#f4f4f4")
        ax.add_patch(
            FancyBboxPatch(
                (low[0] + 3, low[1] + 3), high[0] - low[0] - 6, high[1] - low[1] - 6,
                boxstyle="round,pad=0,rounding_size=3", facecolor="#e3c9a0", edgecolor="#9c7b4f", lw=2,
            )
        )
        for name, point in env.places.items():
            x, z = point[0] * 100.0, point[2] * 100.0
            marker = "x" if name == "rest" else "s"
            ax.plot([x], [z], marker=marker, ms=9, color="#33507a" if name != "rest" else "#555555", ls="none")
            below = name == "rest"  # the rest pose sits next to the work place: label it underneath
            ax.annotate(name.replace("_", " "), (x, z), xytext=(6, -14 if below else 6), textcoords="offset points",
                        fontsize=9, color="#223")
        ax.set_xlabel("x (cm, camera frame)")
        ax.set_ylabel("z: depth from camera (cm)")
        trail = LineCollection([], linewidths=2.5, colors=[(0.1, 0.3, 0.8, 1.0)])
        ax.add_collection(trail)
        (future,) = ax.plot([], [], ls=":", lw=1.5, color="#777777", label="true future")
        (predicted,) = ax.plot([], [], ls="--", marker=".", lw=2, color="#d62728", label="predicted")
        (hand,) = ax.plot([], [], marker="o", ms=11, color="#1f3f99", mec="white", mew=1.5, ls="none", label="wrist")
        ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
        title = ax.set_title("", fontsize=11)
        bar.set_xlim(0, 1)
        bar.set_ylim(0, 1)
        bar.set_yticks([])
        bar.set_xticks([0, 0.25, 0.5, 0.75, 1.0], ["0%", "25%", "50%", "75%", "100%"], fontsize=8)
        bar.barh([0.5], [1.0], height=1.0, color="#dddddd")
        progress = bar.barh([0.5], [0.0], height=1.0, color="#2ca02c")[0]
        label = bar.text(0.01, 0.5, "", va="center", ha="left", fontsize=9)
        bar.set_title("task progress", fontsize=9, loc="left")
        self._artists = {"trail": trail, "future": future, "predicted": predicted, "hand": hand, "title": title, "progress": progress, "label": label}

    def draw(self, env) -> np.ndarray:
        """The current frame as a (height, width, 3) uint8 array."""
        if self._artists is None:
            self.reset(env)
        art = self._artists
        info = env._info()
        t = env._t
        cm = env._positions * 100.0  # (T, 3)
        seen = cm[max(0, t - TRAIL) : t + 1][:, [0, 2]]  # (<=TRAIL+1, 2)
        segments = np.stack([seen[:-1], seen[1:]], axis=1) if len(seen) > 1 else np.zeros((0, 2, 2))
        fade = np.linspace(0.1, 1.0, len(segments))
        art["trail"].set_segments(segments)
        art["trail"].set_color([(0.1, 0.3, 0.8, a) for a in fade])
        art["hand"].set_data([cm[t, 0]], [cm[t, 2]])
        ahead = cm[t : t + env.horizon + 1]
        art["future"].set_data(ahead[:, 0], ahead[:, 2])
        if env._last_prediction is not None:
            path = np.concatenate([cm[t - 1 : t], np.asarray(env._last_prediction[1]) * 100.0])  # (H+1, 3), from the frame it was made
            art["predicted"].set_data(path[:, 0], path[:, 2])
        else:
            art["predicted"].set_data([], [])
        guess = "" if env._last_prediction is None else f"   predicted: {env.graph.actions[env._last_prediction[0]]}"
        art["title"].set_text(
            f"{env.graph.name} · {env.source_name} · frame {t}/{info['frames'] - 1}\n"
            f"now: {info['action_name']} ({info['action_progress']:.0%}){guess}"
        )
        art["progress"].set_width(info["progress"])
        art["label"].set_text(f"{info['progress']:.0%}")
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self.figure.clear()
        self._artists = None
