"""The main job and aog progress, end to end on a reduced size."""

from __future__ import annotations

import json

import pytest

from aog.cli import main

from ..conftest import CARD_TASK  # noqa: TID252


@pytest.mark.slow
def test_demo_runs_end_to_end_small(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out), "--train-episodes", "4", "--test-episodes", "1", "--train-seconds", "4",
                 "--epochs", "1"])
    text = capsys.readouterr().out
    assert code == 0
    for name in ("card_making_graph.png", "training_curve.png", "timeline.png", "adaptation_error.png", "model.pt"):
        assert (out / name).stat().st_size > 1000, name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["metrics"]) == {"none", "nrls"}
    assert "NRLS-PAA k=5 (neuron)" in text and "progress err" in text


@pytest.mark.slow
def test_progress_json_keys_and_bad_input(tmp_path, capsys):
    import taskgraph as tg
    from predictor.config import PredictorConfig
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor

    graph = tg.load(CARD_TASK)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    out_json = tmp_path / "p.json"
    code = main(["progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"), "--synthetic", "brisk", "--chain", "1",
                 "--adapt", "rls", "--off-graph", "--json", str(out_json)])
    assert code == 0
    result = json.loads(out_json.read_text())
    assert set(result["intention_accuracy"]) == {"raw", "masked", "filtered"}
    assert result["progress_mae_actions"] >= 0 and result["switch_latency_frames"] is not None
    assert result["recovery_frames"] is not None and "without_adaptation" in result
    assert (tmp_path / "progress_timeline.png").stat().st_size > 1000
    code = main(["progress", str(CARD_TASK), "--model", str(tmp_path / "m.pt"), "--synthetic", "nobody"])
    err = capsys.readouterr().err
    assert code == 2 and "'nobody' is neither a dataset folder nor a synthetic subject" in err
