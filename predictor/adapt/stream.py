"""Online evaluation over a stream of episodes: predict, score, then update (k-step adaptation).

At every frame t of an episode (in order):

1. **predict** — if frame t ends a window of the offline evaluation (enough real history, all of
   its H future frames in the episode and valid), the adaptor predicts from it with its current
   weights;
2. **score** — that prediction is compared with the H frames that follow t (trajectory MSE in
   cm^2, intention correct or not). The weights that made it have only seen frames <= t;
3. **update** — the window that ended at frame s = t - k has now had its first k future frames
   (s+1 .. t) observed: the adaptor is updated with it (its outputs are re-evaluated at the
   current weights inside the update).

So every scored prediction is made before any update that used its own future. The scored
windows are exactly those of :func:`predictor.data.make_windows` (same history rule, padding and
mask), so a stream without adaptation reproduces the offline evaluation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import check_predictor
from .base import Adaptor, AdaptorError, make_adaptor

__all__ = ["RESETS", "StreamResult", "run_stream"]

#: What is reset between episodes: nothing, only the adaptor's state (P, moments), or weights and state.
RESETS = ("never", "state", "all")


@dataclass
class StreamResult:
    """Per-sample record of one stream.

    Attributes
    ----------
    settings : dict
        ``adaptor.describe()`` plus ``k``, ``reset`` and the model's ``mode``.
    episode, frame : int64 (N,)
        Where each scored prediction was made (frame = its last observed frame).
    sq_error_cm2 : float64 (N,)
        Each scored window's (1/H) sum_t ||y_t - yhat_t||^2 in cm^2.
    predicted, label : int64 (N,)
        Predicted and true class indices (``graph.index`` order).
    predict_ms : float64 (N,)
        Time of each prediction.
    update_episode, update_frame : int64 (U,)
        The window each update used (its last observed frame s; it observed s+1 .. s+k).
    update_ms : float64 (U,)
        Time of each update (Jacobian + gain + P update for NRLS-PAA).
    update_ok : bool (U,)
        False where the update was skipped as non-finite.
    trajectories : float32 (N, H, 3) or None
        The predictions, when asked for.
    """

    settings: dict
    episode: np.ndarray
    frame: np.ndarray
    sq_error_cm2: np.ndarray
    predicted: np.ndarray
    label: np.ndarray
    predict_ms: np.ndarray
    update_episode: np.ndarray
    update_frame: np.ndarray
    update_ms: np.ndarray
    update_ok: np.ndarray
    trajectories: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def samples(self) -> int:
        return int(self.sq_error_cm2.shape[0])

    @property
    def mse_cm2(self) -> float:
        """NaN without samples, or for an intention-only model (it predicts no path)."""
        if not self.samples or self.settings.get("mode") == "intention":
            return float("nan")
        return float(self.sq_error_cm2.mean())

    @property
    def accuracy(self) -> float:
        """NaN without samples, or for a trajectory-only model (it has no classifier)."""
        if not self.samples or self.settings.get("mode") == "trajectory":
            return float("nan")
        return float((self.predicted == self.label).mean())

    @property
    def skipped(self) -> int:
        return int((~self.update_ok).sum())

    @property
    def updates(self) -> int:
        return int(self.update_ok.sum())

    def update_percentile_ms(self, q: float) -> float:
        return float(np.percentile(self.update_ms, q)) if self.update_ms.size else 0.0

    @property
    def ms_per_sample(self) -> float:
        """Median time per frame that had a prediction: the prediction plus the update made at that frame."""
        if not self.samples:
            return float("nan")
        per = dict(zip(zip(self.episode.tolist(), self.frame.tolist()), self.predict_ms.tolist()))
        k = int(self.settings.get("k", 1))
        for e, s, ms in zip(self.update_episode.tolist(), self.update_frame.tolist(), self.update_ms.tolist()):
            key = (e, s + k)  # the update with window s runs at frame s + k
            if key in per:
                per[key] += ms
        return float(np.median(list(per.values())))

    def summary(self, baseline: StreamResult | None = None) -> dict:
        """Plain-data row: accuracy, MSE (cm^2), its change against ``baseline``, skipped, timings."""
        row = {**self.settings, "samples": self.samples, "accuracy": self.accuracy, "mse_cm2": self.mse_cm2,
               "updates": self.updates, "skipped": self.skipped, "ms_per_sample": self.ms_per_sample,
               "median_update_ms": self.update_percentile_ms(50), "p90_update_ms": self.update_percentile_ms(90)}
        if baseline is not None:
            row["mse_change"] = self.mse_cm2 / baseline.mse_cm2 - 1.0
            row["accuracy_change"] = self.accuracy - baseline.accuracy
        return row

    def running_mse(self, window: int = 200) -> np.ndarray:
        """Moving average of the per-sample error over the stream (for plots), (N,)."""
        from ..metrics import running_mean

        return running_mean(self.sq_error_cm2, window)


def _class_lookup(graph):
    by_label = {graph.labels[a]: graph.index[a] for a in graph.actions}
    return by_label


def _history_ok(good: np.ndarray, n: int, min_history: int) -> np.ndarray:
    """ok[s]: the window ending at frame s has >= min_history real frames (its run's, as make_windows)."""
    from ..data import run_starts

    frames = np.arange(good.shape[0])
    return np.minimum(n, frames - run_starts(good) + 1) >= min_history


def run_stream(model, episodes, graph, adaptor, k: int = 1, *, reset: str = "never", joint: int = 0,
               min_history: int | None = None, keep_predictions: bool = False, progress: bool = False,
               max_updates: int | None = None, threads: int | None = 1, **adaptor_options) -> StreamResult:
    """Stream ``episodes`` through ``adaptor``: predict, score, then update with k-step stacking.

    Parameters
    ----------
    model : MultiTaskPredictor
        Gives the window sizes (``config.n_history``, ``horizon``, ``min_history``); when
        ``adaptor`` is a method name, the adaptor is built on (a copy of) it.
    episodes : sequence of Episode
        Streamed one after another, in order; the adaptation carries over from one to the next
        (a new person's session) unless ``reset`` says otherwise.
    graph : AndOrGraph
        Maps labels to class indices.
    adaptor : Adaptor or str
        An adaptor, or a method name for :func:`~predictor.adapt.base.make_adaptor` (``adaptor_options`` go to it).
    k : int >= 1
        Steps stacked per update (1, 2, 5 in the paper); at most the horizon.
    reset : {"never", "state", "all"}
        Between episodes: keep everything, reset the adaptor's state only, or weights and state.
    joint : int
        Which joint of the episodes to use (0: right wrist).
    min_history : int, optional
        Real frames a window needs; default ``model.config.min_history``.
    keep_predictions : bool
        Keep every predicted trajectory in the result.
    progress : bool
        A tqdm bar on stderr (off when stderr is not a terminal).
    max_updates : int, optional
        Stop adapting after this many updates (the rest of the stream is still scored).
    threads : int or None
        torch threads while streaming (restored afterwards); None leaves torch's setting. One by
        default: a per-sample update is a long chain of tiny operations, which a second thread slows
        down (20x on a busy 2-core machine), except the dense P of a large layer.

    Returns
    -------
    StreamResult
    """
    import torch

    check_predictor(model, "run_stream", AdaptorError)
    cfg = model.config
    n, H = int(cfg.n_history), int(cfg.horizon)
    min_history = int(cfg.min_history if min_history is None else min_history)
    if not 1 <= min_history <= n:
        raise AdaptorError(f"min_history must be in 1..{n} (the model's n_history); got {min_history}")
    if not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= H:
        raise AdaptorError(f"k must be an integer in 1..{H} (the horizon); got {k!r}")
    if reset not in RESETS:
        raise AdaptorError(f"reset must be one of {', '.join(RESETS)}; got {reset!r}")
    if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool) or threads < 1):
        raise AdaptorError(f"threads must be an integer >= 1 or None; got {threads!r}")
    if isinstance(adaptor, str):
        adaptor = make_adaptor(adaptor, model, **adaptor_options)
    elif not isinstance(adaptor, Adaptor):
        raise AdaptorError(f"adaptor must be an Adaptor or a method name; got {type(adaptor).__name__}")
    elif adaptor_options:
        raise AdaptorError(f"options {sorted(adaptor_options)} only apply when adaptor is a method name")
    lookup = _class_lookup(graph)
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        return _stream(adaptor, episodes, n, H, min_history, k, reset, joint, lookup, graph, keep_predictions,
                       progress, max_updates)
    finally:
        torch.set_num_threads(before)


def _stream(adaptor, episodes, n, H, min_history, k, reset, joint, lookup, graph, keep_predictions, progress,
            max_updates) -> StreamResult:
    import torch

    from ..data import episode_windows, has_position, history_window

    rec = {key: [] for key in ("episode", "frame", "err", "pred", "label", "pms", "traj")}
    upd = {key: [] for key in ("episode", "frame", "ms", "ok")}
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=sum(ep.frames for ep in episodes), desc=f"{adaptor.name} k={k}", unit="frame",
                   disable=not sys.stderr.isatty(), file=sys.stderr)
    done_updates = 0
    for e, ep in enumerate(episodes):
        if e > 0 and reset == "all":
            adaptor.reset()
        elif e > 0 and reset == "state":
            adaptor._reset_state()
        pos = ep.positions[:, joint, :].astype(np.float64)  # (T, 3)
        T = pos.shape[0]
        good = np.asarray(ep.valid, bool) & has_position(pos)  # (T,) lost: invalid, non-finite or at (0, 0, 0)
        unknown = set(np.unique(ep.labels).tolist()) - set(lookup)
        if unknown:
            raise AdaptorError(f"episode {e} ({ep.source or ep.subject}): label(s) {sorted(unknown)} are not "
                               f"actions of task {graph.name!r}")
        hist, fut, mask, last = episode_windows(pos, ep.valid, n, H, min_history)
        scored = {int(t): i for i, t in enumerate(last)}
        hist_ok = _history_ok(good, n, min_history)
        labels = np.array([lookup[int(label)] for label in ep.labels], dtype=np.int64) if T else np.zeros(0, int)

        if adaptor.is_static:  # fixed weights: one batched prediction is the same thing, faster
            if not scored:  # an episode too short for a window: nothing to predict, nothing to update
                if bar is not None:
                    bar.update(T)
                continue
            t0 = time.perf_counter()
            out = adaptor.predict(torch.from_numpy(hist), torch.from_numpy(mask))
            ms = (time.perf_counter() - t0) * 1e3 / len(last)
            traj = out.trajectory.detach().double().numpy()  # (W, H, 3)
            rec["episode"] += [e] * len(last)
            rec["frame"] += last.tolist()
            rec["err"] += (((traj - fut) * 100.0) ** 2).sum(-1).mean(-1).tolist()
            rec["pred"] += out.probs.argmax(-1).tolist()
            rec["label"] += labels[last].tolist()
            rec["pms"] += [ms] * len(last)
            if keep_predictions:
                rec["traj"] += list(traj.astype(np.float32))
            if bar is not None:
                bar.update(T)
            continue

        for t in range(T):
            i = scored.get(t)
            if i is not None:  # 1. predict and 2. score
                t0 = time.perf_counter()
                out = adaptor.predict(torch.from_numpy(hist[i]), torch.from_numpy(mask[i]))
                rec["pms"].append((time.perf_counter() - t0) * 1e3)
                traj = out.trajectory[0].detach().double().numpy()  # (H, 3)
                rec["episode"].append(e)
                rec["frame"].append(t)
                rec["err"].append(float((((traj - fut[i]) * 100.0) ** 2).sum(-1).mean()))
                rec["pred"].append(int(out.probs[0].argmax()))
                rec["label"].append(int(labels[t]))
                if keep_predictions:
                    rec["traj"].append(traj.astype(np.float32))
            s = t - k  # 3. update with the window that ended k frames ago and its k observed frames
            if (s >= 0 and hist_ok[s] and good[s + 1:t + 1].all()
                    and (max_updates is None or done_updates < max_updates)):
                window, wmask = history_window(pos, s, n, valid=good)
                observed = pos[s + 1:t + 1].astype(np.float32)  # (k, 3)
                t0 = time.perf_counter()
                ok = adaptor.update(torch.from_numpy(window), torch.from_numpy(observed), torch.from_numpy(wmask))
                upd["ms"].append((time.perf_counter() - t0) * 1e3)
                upd["episode"].append(e)
                upd["frame"].append(s)
                upd["ok"].append(bool(ok))
                done_updates += 1
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    mode = getattr(getattr(adaptor.model, "config", None), "mode", "multi")
    settings = {**adaptor.describe(), "k": k, "reset": reset, "mode": mode}
    return StreamResult(
        settings=settings,
        episode=np.asarray(rec["episode"], dtype=np.int64),
        frame=np.asarray(rec["frame"], dtype=np.int64),
        sq_error_cm2=np.asarray(rec["err"], dtype=np.float64),
        predicted=np.asarray(rec["pred"], dtype=np.int64),
        label=np.asarray(rec["label"], dtype=np.int64),
        predict_ms=np.asarray(rec["pms"], dtype=np.float64),
        update_episode=np.asarray(upd["episode"], dtype=np.int64),
        update_frame=np.asarray(upd["frame"], dtype=np.int64),
        update_ms=np.asarray(upd["ms"], dtype=np.float64),
        update_ok=np.asarray(upd["ok"], dtype=bool),
        trajectories=np.stack(rec["traj"]) if keep_predictions and rec["traj"] else None,
    )
