"""Scores of the online pipeline on whole-task episodes (raw, masked and graph-decoded intentions)."""

from __future__ import annotations

import numpy as np

__all__ = ["whole_task_metrics", "switch_latency", "recovery_frames"]


def switch_latency(truth: np.ndarray, decoded: np.ndarray) -> tuple[list[int], int]:
    """Frames from each true change of action until ``decoded`` first names the new action.

    Returns the latencies of the changes that were caught within their segment, and how many were
    missed (the decoded output never named the action before it ended).
    """
    latencies, missed = [], 0
    changes = np.flatnonzero(np.diff(truth)) + 1
    ends = np.append(changes[1:], len(truth))
    for start, end in zip(changes, ends):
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


def _first_quarter(truth: np.ndarray) -> np.ndarray:
    """Boolean (T,): frames in the first quarter of their action segment."""
    out = np.zeros(len(truth), dtype=bool)
    changes = np.concatenate([[0], np.flatnonzero(np.diff(truth)) + 1, [len(truth)]])
    for a, b in zip(changes[:-1], changes[1:]):
        out[a : a + max(1, (b - a) // 4)] = True
    return out


def whole_task_metrics(traces, graph) -> dict:
    """Per-frame intention accuracy (overall and in each action's first quarter), progress error in
    actions, switch latency and recovery, over a list of :class:`~predictor.online.EpisodeTrace`.

    Progress error is |expected - true progress| times the size of the largest plan: a number of actions.
    """
    import taskgraph as tg

    plan_size = max(len(p) for p in tg.plans(graph))
    truth = np.concatenate([t.truth for t in traces])
    quarter = np.concatenate([_first_quarter(t.truth) for t in traces])
    out = {"frames": int(len(truth)), "episodes": len(traces)}
    out["intention_accuracy"] = {}
    out["intention_accuracy_first_quarter"] = {}
    out["switch_latency_by_output"] = {}
    out["switches_missed"] = {}
    for kind in ("raw", "masked", "filtered"):
        pred = np.concatenate([getattr(t, kind) for t in traces])
        out["intention_accuracy"][kind] = float(np.mean(pred == truth))
        out["intention_accuracy_first_quarter"][kind] = float(np.mean(pred[quarter] == truth[quarter]))
        lat, missed = [], 0
        for t in traces:
            a, b = switch_latency(t.truth, getattr(t, kind))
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
    raw_err = 1 - out["intention_accuracy"]["raw"]
    out["filtered_error_ratio"] = (1 - out["intention_accuracy"]["filtered"]) / raw_err if raw_err > 0 else None
    return out
