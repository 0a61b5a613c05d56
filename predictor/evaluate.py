"""Offline evaluation: accuracy, MSE (cm^2), per-action accuracy, confusion matrix and path plots."""

from __future__ import annotations

import json
import math

import numpy as np

from taskgraph.atomic import save_figure

from .errors import DataError, ShapeError, check_predictor

__all__ = ["evaluate_model", "finite_or_none", "format_report", "plot_confusion", "plot_paths", "plot_running_errors",
           "public_result", "to_json"]


def evaluate_model(model, episodes, graph, *, min_history: int | None = None, keep_predictions: bool = False,
                   batch_size: int = 2048) -> dict:
    """Score ``model`` on every window of ``episodes``.

    Parameters
    ----------
    model : MultiTaskPredictor
    episodes : list of envs.episode.Episode
    graph : taskgraph.AndOrGraph
        The model's task (its actions are the model's classes).
    min_history : int, optional
        Real frames a window needs (default: the model's ``config.min_history``).
    keep_predictions : bool
        Also return the arrays under ``"_predictions"`` (probs (N, K), trajectory (N, H, 3) m and
        the Windows); keys starting with ``_`` are not JSON (see :func:`public_result`).

    Returns
    -------
    dict
        ``windows``, ``episodes``, ``mode``, ``accuracy`` (None in trajectory mode), ``mse_cm2`` (None
        in intention mode), ``mse_cm2_by_step`` (H,), ``hold_still_mse_cm2`` (the error of predicting no
        motion, for scale), ``per_action`` {name: {accuracy, windows}}, ``actions`` and ``confusion`` (K, K)
        rows = true action.
    """
    from .data import make_windows
    from .metrics import accuracy, confusion_matrix, per_class_accuracy, per_window_sq_error_cm2
    from .train import predict_windows

    check_predictor(model, "evaluate_model")
    if model.num_actions != len(graph.actions):
        raise ShapeError(f"the model predicts {model.num_actions} actions but task {graph.name!r} has "
                         f"{len(graph.actions)}; evaluate it on data of its own task")
    episodes = list(episodes)
    if not episodes:
        raise DataError("no episodes to evaluate on")
    cfg = model.config
    windows = make_windows(episodes, graph, cfg.n_history, cfg.horizon,
                           min_history=cfg.min_history if min_history is None else min_history)
    if len(windows) == 0:
        raise DataError(f"the episodes give no windows: each needs at least "
                        f"{(cfg.min_history if min_history is None else min_history) + cfg.horizon} frames")
    probs, traj = predict_windows(model, windows, batch_size)
    pred = probs.argmax(-1)
    K = model.num_actions
    confusion = confusion_matrix(pred, windows.labels, K)
    recall = per_class_accuracy(confusion)
    step_err = (((traj - windows.future) * 100.0) ** 2).sum(-1)  # (N, H) cm^2
    hold = windows.history[:, -1:, :3]  # (N, 1, 3) the last observed position
    hold_mse = float(per_window_sq_error_cm2(np.broadcast_to(hold, windows.future.shape), windows.future).mean())
    intention = cfg.mode != "trajectory"
    trajectory = cfg.mode != "intention"
    result = {
        "mode": cfg.mode,
        "windows": len(windows),
        "episodes": len(episodes),
        "accuracy": accuracy(pred, windows.labels) if intention else None,
        "mse_cm2": float(step_err.mean(1).mean()) if trajectory else None,
        "mse_cm2_by_step": [float(v) for v in step_err.mean(0)] if trajectory else None,
        "hold_still_mse_cm2": hold_mse,
        "actions": list(graph.actions),
        "per_action": {
            name: {"accuracy": (None if np.isnan(recall[i]) or not intention else float(recall[i])),
                   "windows": int(confusion[i].sum())}
            for i, name in enumerate(graph.actions)
        },
        "confusion": confusion.tolist() if intention else None,
    }
    if keep_predictions:
        result["_predictions"] = {"probs": probs, "trajectory": traj, "windows": windows}
    return result


def public_result(result: dict) -> dict:
    """``result`` without the non-JSON entries (keys starting with ``_``)."""
    return {k: v for k, v in result.items() if not k.startswith("_")}


def finite_or_none(value):
    """``value`` with every non-finite float (an undefined figure: a mean of nothing) made None, through
    dicts, lists and tuples; NumPy arrays and numbers become lists and Python numbers."""
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    if isinstance(value, (np.ndarray, np.generic)):
        return finite_or_none(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def to_json(value) -> str:
    """Indented JSON text of ``value``, ending in a newline; NaN and infinities are written as null
    (bare NaN is not JSON), and an object JSON does not know (a path) as its ``str``."""
    return json.dumps(finite_or_none(value), indent=2, allow_nan=False, default=str) + "\n"


def format_report(result: dict) -> str:
    """The human-readable summary ``aog evaluate`` prints."""
    lines = [f"windows: {result['windows']} from {result['episodes']} episodes (mode {result['mode']})"]
    if result["accuracy"] is not None:
        lines.append(f"intention accuracy: {result['accuracy']:.4f}")
    if result["mse_cm2"] is not None:
        ahead = (f" over the next {result['horizon_frames']} frames ({result['horizon_s']:.3g} s at {result['fps']:g} Hz)"
                 if "fps" in result else "")
        lines.append(f"trajectory MSE{ahead}: {result['mse_cm2']:.3f} cm^2 (holding still: "
                     f"{result['hold_still_mse_cm2']:.3f})")
    if result["accuracy"] is not None:
        lines.append("per-action accuracy:")
        width = max(len(a) for a in result["actions"])
        for name, row in result["per_action"].items():
            acc = "   -  " if row["accuracy"] is None else f"{row['accuracy']:.4f}"
            lines.append(f"  {name:<{width}}  {acc}  ({row['windows']} windows)")
    return "\n".join(lines)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_confusion(result: dict, path, title: str = "") -> None:
    """Row-normalised confusion matrix (true action down, predicted across) with counts, as a PNG."""
    plt = _pyplot()
    counts = np.asarray(result["confusion"], dtype=float)
    rows = counts.sum(1, keepdims=True)
    share = np.divide(counts, rows, out=np.zeros_like(counts), where=rows > 0)
    names = result["actions"]
    K = len(names)
    fig, ax = plt.subplots(figsize=(1.0 + 0.55 * K, 0.8 + 0.5 * K))
    im = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for i in range(K):
        for j in range(K):
            if counts[i, j]:
                ax.text(j, i, f"{int(counts[i, j])}", ha="center", va="center", fontsize=7,
                        color="white" if share[i, j] > 0.6 else "black")
    ax.set_xticks(range(K), names, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(K), names, fontsize=8)
    ax.set_xlabel("predicted action")
    ax.set_ylabel("true action")
    acc = result.get("accuracy")
    ax.set_title(title or (f"accuracy {acc:.3f}" if acc is not None else "confusion"))
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="share of the true action's windows")
    fig.tight_layout()
    save_figure(fig, path)


def plot_paths(result: dict, path, count: int = 6, seed: int = 0) -> None:
    """History, true and predicted future of ``count`` windows (one per action where possible), in cm.

    Top row: the x-y plane (the camera's view); bottom row: x-z (seen from above, z = depth).
    Needs ``result`` from ``evaluate_model(..., keep_predictions=True)``.
    """
    plt = _pyplot()
    pred = result["_predictions"]
    windows, traj, probs = pred["windows"], pred["trajectory"], pred["probs"]
    rng = np.random.default_rng(seed)
    labels = windows.labels
    classes = rng.permutation(np.unique(labels))[:count]
    chosen = [int(rng.choice(np.flatnonzero(labels == c))) for c in classes]
    while len(chosen) < min(count, len(windows)):
        chosen.append(int(rng.integers(len(windows))))
    names = result["actions"]
    fig, axes = plt.subplots(2, len(chosen), figsize=(2.8 * len(chosen), 5.6), squeeze=False)
    for col, i in enumerate(chosen):
        hist = windows.history[i, windows.mask[i], :3] * 100  # (T', 3) cm
        true = np.concatenate([hist[-1:], windows.future[i] * 100])  # (H+1, 3)
        guess = np.concatenate([hist[-1:], traj[i] * 100])
        for row, (a, b, name) in enumerate(((0, 1, "y"), (0, 2, "z"))):
            ax = axes[row, col]
            ax.plot(hist[:, a], hist[:, b], "-", color="0.6", lw=1.5, label="observed")
            ax.plot(true[:, a], true[:, b], "o-", color="C2", ms=2.5, lw=1.2, label="true future")
            if result["mode"] != "intention":
                ax.plot(guess[:, a], guess[:, b], "s--", color="C3", ms=2.5, lw=1.2, label="predicted")
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x (cm)", fontsize=8)
            ax.set_ylabel(f"{name} (cm)", fontsize=8)
            ax.tick_params(labelsize=7)
            if row == 0:
                err = float((((traj[i] - windows.future[i]) * 100) ** 2).sum(-1).mean())
                guess_name = names[int(probs[i].argmax())] if result["mode"] != "trajectory" else "-"
                ax.set_title(f"true {names[int(labels[i])]}\npred {guess_name}\n{err:.2f} cm$^2$", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    save_figure(fig, path)


def plot_running_errors(series: dict, path, *, title: str = "", window: int = 100, colours: dict | None = None) -> None:
    """Running MSE over a stream, one line per setting: ``series`` maps a label to per-sample errors (cm^2)."""
    from .metrics import running_mean

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.8))
    for label, errors in series.items():
        errors = np.asarray(errors, dtype=np.float64)
        errors = errors[np.isfinite(errors)]
        mean = f" (mean {errors.mean():.2f} cm$^2$)" if errors.size else " (no scored prediction)"
        ax.plot(running_mean(errors, window), label=f"{label}{mean}", color=(colours or {}).get(label))
    ax.set_xlabel("scored prediction (the stream in order)")
    ax.set_ylabel(f"running MSE (cm$^2$, {window} predictions)")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
