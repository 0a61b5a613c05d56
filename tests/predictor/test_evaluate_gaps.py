"""evaluate_model's figures checked against stubbed predictions that differ from the labels."""

from __future__ import annotations

import numpy as np
import pytest

from predictor.config import PredictorConfig

from .conftest import make_episode

CFG = PredictorConfig(n_history=5, horizon=3, hidden=8, classifier_hidden=6, min_history=2)


def _episodes(graph):
    """Two clips that use only the task's first two actions (the others get no windows)."""
    a, b = (graph.labels[name] for name in graph.actions[:2])
    return [make_episode([a] * 6 + [b] * 6, seed=1), make_episode([b] * 5 + [a] * 7, seed=2)]


def _stub(monkeypatch, offset_cm=(1.0, 2.0, 3.0)):
    """predict_windows that guesses class (label + 1) % K on every other window and misses the future by
    offset_cm[h] cm in x at step h; returns the dict it fills with the windows it saw."""
    import predictor.train

    seen = {}

    def fake(model, windows, batch_size=2048):
        K = model.num_actions
        labels = windows.labels
        guess = np.where(np.arange(len(labels)) % 2 == 0, (labels + 1) % K, labels)
        probs = np.full((len(labels), K), 0.01, np.float32)
        probs[np.arange(len(labels)), guess] = 0.9
        traj = windows.future.copy()
        traj[:, :, 0] += np.asarray(offset_cm)[None, :] / 100.0
        seen.update(windows=windows, guess=guess, traj=traj)
        return probs, traj

    monkeypatch.setattr(predictor.train, "predict_windows", fake)
    return seen


def _model(graph, mode):
    import dataclasses

    from predictor.model import MultiTaskPredictor

    return MultiTaskPredictor(dataclasses.replace(CFG, mode=mode), len(graph.actions))


def test_confusion_per_action_steps_and_hold_still_are_those_of_the_predictions(card_graph, monkeypatch):
    from predictor.evaluate import evaluate_model
    from predictor.metrics import confusion_matrix, per_window_sq_error_cm2

    seen = _stub(monkeypatch)
    result = evaluate_model(_model(card_graph, "multi"), _episodes(card_graph), card_graph)
    w, guess, K = seen["windows"], seen["guess"], len(card_graph.actions)
    expected = confusion_matrix(guess, w.labels, K)
    assert not np.array_equal(expected, expected.T)  # rows and columns differ: the orientation is tested
    assert result["confusion"] == expected.tolist()
    for i, name in enumerate(card_graph.actions):
        row = result["per_action"][name]
        assert row["windows"] == int((w.labels == i).sum())
        if row["windows"]:
            assert row["accuracy"] == pytest.approx(float((guess[w.labels == i] == i).mean()))
        else:
            assert row["accuracy"] is None  # not NaN
    assert any(result["per_action"][n]["windows"] == 0 for n in card_graph.actions)
    assert result["accuracy"] == pytest.approx(float((guess == w.labels).mean()))
    assert result["accuracy"] < 1.0
    assert len(result["mse_cm2_by_step"]) == CFG.horizon
    assert result["mse_cm2_by_step"] == pytest.approx([1.0, 4.0, 9.0], rel=1e-4)
    assert result["mse_cm2"] == pytest.approx(14.0 / 3.0, rel=1e-4)
    hold = np.broadcast_to(w.history[:, -1:, :3], w.future.shape)
    assert result["hold_still_mse_cm2"] == pytest.approx(float(per_window_sq_error_cm2(hold, w.future).mean()))
    assert result["hold_still_mse_cm2"] > 0
    assert result["windows"] == len(w) and result["episodes"] == 2


def test_each_mode_reports_only_its_own_metrics(card_graph, monkeypatch):
    from predictor.evaluate import evaluate_model

    _stub(monkeypatch)
    eps = _episodes(card_graph)
    intention = evaluate_model(_model(card_graph, "intention"), eps, card_graph)
    assert intention["mse_cm2"] is None and intention["mse_cm2_by_step"] is None
    assert intention["accuracy"] is not None and intention["confusion"] is not None
    assert intention["mode"] == "intention"
    trajectory = evaluate_model(_model(card_graph, "trajectory"), eps, card_graph)
    assert trajectory["accuracy"] is None and trajectory["confusion"] is None
    assert all(row["accuracy"] is None for row in trajectory["per_action"].values())
    assert sum(row["windows"] for row in trajectory["per_action"].values()) == trajectory["windows"]
    assert trajectory["mse_cm2"] is not None and len(trajectory["mse_cm2_by_step"]) == CFG.horizon


def test_public_result_drops_the_predictions(card_graph, monkeypatch):
    from predictor.evaluate import evaluate_model, public_result, to_json

    _stub(monkeypatch)
    result = evaluate_model(_model(card_graph, "multi"), _episodes(card_graph), card_graph, keep_predictions=True)
    assert "_predictions" in result
    public = public_result(result)
    assert "_predictions" not in public
    assert set(public) == set(result) - {"_predictions"}
    assert public["confusion"] == result["confusion"]
    to_json(public)  # JSON now


def test_format_report_prints_zero_accuracies_as_numbers():
    from predictor.evaluate import format_report

    result = {"windows": 4, "episodes": 1, "mode": "multi", "accuracy": 0.0, "mse_cm2": 0.0,
              "hold_still_mse_cm2": 0.0, "actions": ["a", "bb"],
              "per_action": {"a": {"accuracy": 0.0, "windows": 4}, "bb": {"accuracy": None, "windows": 0}}}
    text = format_report(result)
    assert "intention accuracy: 0.0000" in text
    assert "trajectory MSE: 0.000 cm^2 (holding still: 0.000)" in text
    assert "  a   0.0000  (4 windows)" in text
    assert "  bb     -    (0 windows)" in text


def test_running_error_legend_skips_nan_and_says_when_nothing_was_scored(tmp_path, monkeypatch):
    import matplotlib.axes

    from predictor.evaluate import plot_running_errors

    labels = []
    real_legend = matplotlib.axes.Axes.legend

    def legend(self, *args, **kwargs):
        labels.extend(line.get_label() for line in self.get_lines())
        return real_legend(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "legend", legend)
    plot_running_errors({"some": [1.0, np.nan, 2.0], "none": [np.nan, np.inf]}, tmp_path / "run.png", window=2)
    assert labels == ["some (mean 1.50 cm$^2$)", "none (no scored prediction)"]
    assert (tmp_path / "run.png").is_file()
