"""The whole-task scores (predictor.whole_task) on hand-made traces: each figure `aog progress` reports."""

from __future__ import annotations

import numpy as np
import pytest

import taskgraph as tg
from predictor.online import EpisodeTrace
from predictor.whole_task import early_errors, frames_since_switch, recovery_frames, switch_latency, whole_task_metrics


def _trace(truth, raw=None, filtered=None, **kw):
    truth = np.asarray(truth)
    T = len(truth)
    zeros = np.zeros(T)
    return EpisodeTrace(truth, truth.copy() if raw is None else np.asarray(raw), truth.copy(),
                        truth.copy() if filtered is None else np.asarray(filtered),
                        kw.pop("progress", zeros), kw.pop("true_progress", zeros),
                        kw.pop("error_cm2", np.full(T, np.nan)), kw.pop("ms", zeros), **kw)


def test_a_switch_named_only_after_its_segment_is_missed_not_late():
    truth = np.array([0] * 4 + [11] * 3 + [1] * 3)
    decoded = np.array([0] * 7 + [11, 1, 1])  # names 11 only once action 1 has begun
    assert switch_latency(truth, decoded) == ([1], 1)


def test_recovery_counts_from_the_end_of_the_off_graph_action_on_the_filtered_output(card_graph):
    truth = np.array([0] * 5 + [3] * 4 + [1] * 6)  # off-graph action 3 on frames 5..8, ends at 9
    filtered = truth.copy()
    filtered[5:11] = 0  # wrong until frame 11: 2 frames after the end
    raw = truth.copy()  # raw is right at once: recovery is of the decoded (filtered) intention
    trace = _trace(truth, raw=raw, filtered=filtered, meta={"off_graph": ("take_scissors", 5)})
    assert recovery_frames(trace) == 2
    never = _trace(truth, filtered=np.zeros(15, int), meta={"off_graph": ("take_scissors", 5)})
    assert recovery_frames(never) == 15 - 9  # never right again: the frames left after the action
    at_once = _trace(truth, meta={"off_graph": ("take_scissors", 5)})
    assert recovery_frames(at_once) == 0
    # a recovery of 0 frames counts in the mean
    assert whole_task_metrics([trace, at_once], card_graph)["recovery_frames"] == 1.0
    assert whole_task_metrics([_trace(truth)], card_graph)["recovery_frames"] is None


def test_an_output_scored_on_frame_0_is_held_over_the_following_unscored_frames(card_graph):
    truth = np.array([0, 0, 1, 1])
    raw = np.array([1, 0, 0, 1])  # frame 0's prediction (1) is what raw says until frame 3
    trace = _trace(truth, raw=raw, predicted=np.array([True, False, False, True]))
    assert whole_task_metrics([trace], card_graph)["switch_latency_by_output"]["raw"] == 0.0


def test_first_quarter_accuracy(card_graph):
    truth = np.array([0] * 3 + [1] * 12)  # quarters: frame 0 (at least one frame), frames 3..5
    raw = truth.copy()
    raw[0] = 5  # in the first quarter of a 3-frame action
    raw[6] = 5  # the 4th frame of a 12-frame action: not in its first quarter
    m = whole_task_metrics([_trace(truth, raw=raw)], card_graph)
    assert m["intention_accuracy"]["raw"] == pytest.approx(13 / 15)
    assert m["intention_accuracy_first_quarter"]["raw"] == 0.75
    assert m["intention_accuracy_first_quarter"]["filtered"] == 1.0


def test_progress_error_is_a_mean_absolute_error_in_actions_of_the_largest_plan():
    graph = tg.parse("task t\naction a\naction b\naction c\naction d\nb <- a\nd <- b | c\ngoal <- d\n", "x.aog")
    assert sorted(len(p) for p in tg.plans(graph)) == [2, 3]
    err = np.array([0.1, -0.1, 0.1, -0.1])
    trace = _trace(np.zeros(4, int), progress=0.5 + err, true_progress=np.full(4, 0.5))
    assert whole_task_metrics([trace], graph)["progress_mae_actions"] == pytest.approx(0.3)


def test_mse_skips_frames_without_a_prediction_and_timings_are_median_and_p90(card_graph):
    trace = _trace(np.zeros(3, int), error_cm2=np.array([np.nan, 2.0, 4.0]), ms=np.array([1.0, 1.0, 10.0]))
    m = whole_task_metrics([trace], card_graph)
    assert m["mse_cm2"] == 3.0
    assert m["ms_per_frame"] == {"median": 1.0, "p90": pytest.approx(8.2)}
    assert whole_task_metrics([_trace(np.zeros(3, int))], card_graph)["mse_cm2"] is None


def test_filtered_error_ratio_is_filtered_errors_over_raw_errors(card_graph):
    truth = np.zeros(4, int)
    raw = np.array([0, 0, 5, 5])  # 2 errors
    filtered = np.array([0, 0, 0, 5])  # 1 error
    m = whole_task_metrics([_trace(truth, raw=raw, filtered=filtered)], card_graph)
    assert m["filtered_error_ratio"] == 0.5


def test_switch_latency_on_a_hand_made_trace():
    truth = np.array([0, 0, 0, 0, 11, 11, 11, 1, 1, 1])
    decoded = np.array([0, 0, 0, 0, 0, 11, 11, 1, 1, 1])
    assert switch_latency(truth, decoded) == ([1, 0], 0)
    assert switch_latency(truth, np.zeros(10, int)) == ([], 2)


def test_errors_are_binned_by_frames_since_the_true_switch(card_graph):
    truth = np.array([0] * 8 + [11] * 40)  # a switch at frame 8; 40 frames of the second action
    assert frames_since_switch(truth).tolist() == list(range(8)) + list(range(40))
    raw = truth.copy()
    raw[8:14] = 0  # late by 6 frames: 5 errors in the bin 0-4, 1 in 5-9
    raw[[20, 40]] = 3  # one confusion in 10-19 (12 frames in), one at 32 frames in (bin 30+)
    filtered = truth.copy()
    filtered[8:11] = 0  # late by 3
    trace = _trace(truth, raw=raw, filtered=filtered)
    since = whole_task_metrics([trace, trace], card_graph)["errors_by_frames_since_switch"]
    assert since["bins"] == [[0, 4], [5, 9], [10, 19], [20, 29], [30, None]]
    assert since["frames"] == [20, 16, 20, 20, 20]  # per trace: 5 + 5, 3 + 5, 10, 10 and 10 frames
    assert since["raw"] == [10, 2, 2, 0, 2] and since["filtered"] == [6, 0, 0, 0, 0] and since["masked"] == [0] * 5
    line = early_errors({"errors_by_frames_since_switch": since})
    assert "first 5 frames" in line and "raw 10 of 16 (62%)" in line and "filtered 6 of 6 (100%)" in line


def test_intentions_are_scored_only_on_frames_with_a_prediction(card_graph):
    """Before the history fills, and after a lost frame, raw is 0 by convention: those frames must
    not credit action 0 (take_card) nor count against another."""
    truth = np.array([0] * 6 + [1] * 10)
    predicted = np.ones(16, bool)
    predicted[:3] = predicted[8:10] = False  # no prediction: at the start, and a loss in the second action
    raw = np.where(predicted, truth, 0)
    raw[10] = 3  # one real error
    filtered = truth.copy()
    filtered[6] = 0  # late by one frame
    trace = _trace(truth, raw=raw, filtered=filtered, predicted=predicted)
    m = whole_task_metrics([trace], card_graph)
    assert m["frames"] == 16 and m["frames_scored"] == 11
    assert m["intention_accuracy"]["raw"] == 10 / 11 and m["intention_accuracy"]["filtered"] == 10 / 11
    assert m["filtered_error_ratio"] == 1.0
    assert sum(m["errors_by_frames_since_switch"]["raw"]) == 1
    # A switch to action 0 on a frame without a prediction: raw's conventional 0 there is no catch.
    truth = np.array([1] * 6 + [0] * 10)
    raw = truth.copy()  # 0 on frame 6, by the convention for a frame without a prediction
    late = _trace(truth, raw=raw, predicted=np.arange(16) != 6)
    assert whole_task_metrics([late], card_graph)["switch_latency_by_output"]["raw"] == 1
    unscored = _trace(truth, raw=raw, filtered=filtered, predicted=np.zeros(16, bool))
    m = whole_task_metrics([unscored], card_graph)
    assert m["frames_scored"] == 0 and m["intention_accuracy"]["raw"] is None and m["filtered_error_ratio"] is None
