"""Scores of the online pipeline on whole-task episodes (raw, masked and graph-decoded intentions)."""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["SINCE_SWITCH_BINS", "early_errors", "frames_since_switch", "recovery_frames", "switch_latency",
           "whole_task_metrics"]

#: Lower edges of the bins of ``errors_by_frames_since_switch`` (frames since the true action began).
#: In the first 5 frames the history window (20 frames) still shows mostly the previous action.
SINCE_SWITCH_BINS = (0, 5, 10, 20, 30)


def _segments(truth: np.ndarray):
    """(start, end) of each run of one true action."""
    changes = np.concatenate([[0], np.flatnonzero(np.diff(truth)) + 1, [len(truth)]])
    return itertools.pairwise(changes)


def switch_latency(truth: np.ndarray, decoded: np.ndarray) -> tuple[list[int], int]:
    """Frames from each true change of action until ``decoded`` first names the new action.

    Returns the latencies of the changes that were caught within their segment, and how many were
    missed (the decoded output never named the action before it ended).
    """
    latencies, missed = [], 0
    for start, end in list(_segments(truth))[1:]:  # each run but the first starts at a change
        hit = np.flatnonzero(decoded[start:end] == truth[start])
        if hit.size:
            latencies.append(int(hit[0]))
        else:
            missed += 1
    return latencies, missed


def recovery_frames(trace) -> int | None:
    """After an inserted off-graph action: frames from its end until the decoded intention is right again."""
    where = trace.meta.get("off_graph")
    if not where:
        return None
    start = int(where[1])
    end = start + int(np.argmax(trace.truth[start:] != trace.truth[start]))
    right = np.flatnonzero(trace.filtered[end:] == trace.truth[end:])
    return int(right[0]) if right.size else len(trace.truth) - end


def frames_since_switch(truth: np.ndarray) -> np.ndarray:
    """(T,) ints: frames since the true action of each frame began (0 on its first frame)."""
    out = np.zeros(len(truth), dtype=np.intp)
    for a, b in _segments(truth):
        out[a:b] = np.arange(b - a)
    return out


def _errors_since_switch(traces) -> dict:
    """Frames and errors of each output, binned by :data:`SINCE_SWITCH_BINS` frames since the true switch.

    It shows where errors come from: a classifier whose errors sit in the first frames of each action
    is late (which a decoder cannot undo: it has only the classifier's word that a switch happened),
    one whose errors lie later confuses actions (which the graph can undo where it forbids them).
    """
    scored = np.concatenate([t.scored() for t in traces])
    since = np.concatenate([frames_since_switch(t.truth) for t in traces])[scored]
    which = np.digitize(since, SINCE_SWITCH_BINS) - 1  # (T,) bin index
    edges = list(SINCE_SWITCH_BINS)
    out = {"bins": [[a, b - 1] for a, b in itertools.pairwise(edges)] + [[edges[-1], None]],
           "frames": np.bincount(which, minlength=len(edges)).tolist()}
    truth = np.concatenate([t.truth for t in traces])[scored]
    for kind in ("raw", "masked", "filtered"):
        wrong = np.concatenate([getattr(t, kind) for t in traces])[scored] != truth
        out[kind] = np.bincount(which[wrong], minlength=len(edges)).tolist()
    return out


def early_errors(metrics: dict) -> str:
    """One line: how many of the raw and the filtered errors fall in the first frames after a switch."""
    since = metrics["errors_by_frames_since_switch"]
    parts = []
    for kind in ("raw", "filtered"):
        first, total = since[kind][0], sum(since[kind])
        parts.append(f"{kind} {first} of {total}" + (f" ({100 * first / total:.0f}%)" if total else ""))
    return (f"errors in the first {since['bins'][0][1] + 1} frames of an action (the history window still shows "
            f"mostly the previous one): {', '.join(parts)}")


def _held(outputs: np.ndarray, scored: np.ndarray) -> np.ndarray:
    """``outputs`` with each frame that was not scored holding the last scored output (-1 before the
    first): what an output says between its predictions, for the switch latency."""
    index = np.where(scored, np.arange(len(outputs)), -1)
    np.maximum.accumulate(index, out=index)
    return np.where(index >= 0, outputs[np.maximum(index, 0)], -1)


def _first_quarter(truth: np.ndarray) -> np.ndarray:
    """Boolean (T,): frames in the first quarter of their action segment."""
    out = np.zeros(len(truth), dtype=bool)
    for a, b in _segments(truth):
        out[a : a + max(1, (b - a) // 4)] = True
    return out


def whole_task_metrics(traces, graph) -> dict:
    """Per-frame intention accuracy (overall and in each action's first quarter), progress error in
    actions, switch latency and recovery, over a list of :class:`~predictor.online.EpisodeTrace`;
    ``errors_by_frames_since_switch`` counts each output's errors by frames since the true switch.

    The intentions are scored on the frames with a prediction (``frames_scored`` of ``frames``), the
    same frames for the raw, masked and filtered outputs; the progress error on every frame.

    Progress error is |expected - true progress| times the size of the largest plan: a number of actions.
    """
    import taskgraph as tg

    plan_size = max(len(p) for p in tg.plans(graph))
    scored = np.concatenate([t.scored() for t in traces])
    truth = np.concatenate([t.truth for t in traces])[scored]
    quarter = np.concatenate([_first_quarter(t.truth) for t in traces])[scored]
    out = {"frames": len(scored), "episodes": len(traces), "frames_scored": int(scored.sum())}
    out["intention_accuracy"] = {}
    out["intention_accuracy_first_quarter"] = {}
    out["switch_latency_by_output"] = {}
    out["switches_missed"] = {}
    for kind in ("raw", "masked", "filtered"):
        pred = np.concatenate([getattr(t, kind) for t in traces])[scored]
        out["intention_accuracy"][kind] = float(np.mean(pred == truth)) if truth.size else None
        out["intention_accuracy_first_quarter"][kind] = (float(np.mean(pred[quarter] == truth[quarter]))
                                                         if quarter.any() else None)
        lat, missed = [], 0
        for t in traces:
            a, b = switch_latency(t.truth, _held(getattr(t, kind), t.scored()))
            lat += a
            missed += b
        out["switch_latency_by_output"][kind] = float(np.mean(lat)) if lat else None
        out["switches_missed"][kind] = missed
    out["switch_latency_frames"] = out["switch_latency_by_output"]["filtered"]  # of the decoded intention
    err = np.concatenate([t.progress - t.true_progress for t in traces])
    out["progress_mae_actions"] = float(np.mean(np.abs(err)) * plan_size)
    errors = np.concatenate([t.error_cm2 for t in traces])
    out["mse_cm2"] = float(np.nanmean(errors)) if np.isfinite(errors).any() else None
    ms = np.concatenate([t.ms for t in traces])
    out["ms_per_frame"] = {"median": float(np.median(ms)), "p90": float(np.percentile(ms, 90))}
    rec = [r for r in (recovery_frames(t) for t in traces) if r is not None]
    out["recovery_frames"] = float(np.mean(rec)) if rec else None
    accuracy = out["intention_accuracy"]
    raw_err = None if accuracy["raw"] is None else 1 - accuracy["raw"]
    out["filtered_error_ratio"] = (1 - accuracy["filtered"]) / raw_err if raw_err else None
    out["errors_by_frames_since_switch"] = _errors_since_switch(traces)
    return out
