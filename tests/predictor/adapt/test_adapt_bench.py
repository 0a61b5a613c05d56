"""`aog bench adapt`: its JSON contract, its option errors, and its reference against the fast update."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from aog.cli import main
from aog.commands.bench import load_benchmark

KEYS = {"params", "k", "block", "threads", "median_ms", "p90_ms", "P_bytes", "reference_median_ms"}


def test_bench_adapt_json(capsys):
    code = main(["bench", "adapt", "--sizes", "192", "--steps", "1,2", "--blocks", "dense,neuron", "--threads", "1",
                 "--samples", "2", "--reference-samples", "1", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["results"]
    assert [(r["k"], r["block"]) for r in rows] == [(1, "dense"), (2, "dense"), (1, "neuron"), (2, "neuron")]
    for r in rows:
        assert KEYS <= set(r) and r["params"] == 192 and r["threads"] == 1
        assert r["median_ms"] > 0 and r["reference_median_ms"] > 0 and r["skipped"] == 0
    assert rows[0]["P_bytes"] == 192 * 192 * 4  # dense, float32 (more than 4096 entries)
    assert rows[2]["P_bytes"] == 3 * 64 * 64 * 4  # one 64 x 64 block per output neuron of W^O, float32


def test_bench_adapt_times_every_sample_asked_for(capsys):
    code = main(["bench", "adapt", "--sizes", "192", "--steps", "1", "--blocks", "dense", "--threads", "1",
                 "--samples", "1", "--reference-samples", "6", "--json"])
    assert code == 0
    row = json.loads(capsys.readouterr().out)["results"][0]  # strict JSON: no NaN with one sample
    assert row["samples"] == 1 and row["jacobian_median_ms"] > 0 and row["reference_samples"] == 6


def test_bench_online_streams_as_many_frames_as_asked(capsys):
    online = load_benchmark("online_bench")
    result = online.run_bench(frames=900, threads=(1,), warmup=5)  # longer than one synthetic episode
    assert result["results"][0]["frames"] == 900
    row = dict(result["results"][0])
    for fps, word in ((150.0, "  met"), (50.0, "  MISSED")):  # each row says whether it meets the target
        table = online.format_table({**result, "results": [{**row, "fps": fps}]})
        assert table.splitlines()[1].endswith(word)


def test_bench_online_times_a_trained_model_of_its_own_task(tmp_path, small_graph):
    from predictor.config import PredictorConfig
    from predictor.errors import ConfigError
    from predictor.io import model_header, save_model
    from predictor.model import MultiTaskPredictor

    from ...conftest import SMALL_AOG

    (tmp_path / "small.aog").write_text(SMALL_AOG)
    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(small_graph.actions)).eval()
    save_model(tmp_path / "m.pt", model, model_header(small_graph, model, fps=30))
    online = load_benchmark("online_bench")
    task = tmp_path / "small.aog"
    result = online.run_bench(frames=40, threads=(1,), warmup=5, model_path=tmp_path / "m.pt", task_path=task)
    assert result["task"] == small_graph.name and result["model_fps"] == 30 and result["stream"] == "random walk"
    assert result["adapted_parameters"] == 3 * 8 * 8  # encoder.weight_hh of D = 8
    assert result["results"][0]["frames"] == 40 and result["results"][0]["adapt_median_ms"] > 0
    row = dict(result["results"][0])
    for ms, keeps_up in ((10.0, True), (40.0, False)):  # 30 Hz: 33.3 ms a frame
        line = online.format_table({**result, "results": [{**row, "median_ms": ms, "p90_ms": ms}]}).splitlines()[-1]
        assert f"streams at 30 Hz, 33.3 ms a frame: a step takes {ms * 3:.0f} % of it" in line
        assert line.endswith("it does NOT keep up") != keeps_up
    lines = online.format_table({**result, "fps_assumed": True}).splitlines()
    assert "streams at 30 Hz (assumed: its file names no rate)" in lines[-1]
    only = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8, mode="trajectory"),
                              len(small_graph.actions)).eval()
    save_model(tmp_path / "t.pt", only, model_header(small_graph, only))
    with pytest.raises(ConfigError, match="t.pt: error: a trajectory-only model gives no intentions to decode"):
        online.run_bench(frames=5, threads=(1,), warmup=1, model_path=tmp_path / "t.pt", task_path=task)
    walk = online.random_walk(2000)
    assert np.abs(walk - [0.0, 0.0, 1.0]).max() < 1.5  # within reach
    assert np.abs(np.diff(walk, axis=0)).max() < 0.1  # and smooth


@pytest.mark.parametrize("argv, message", [
    (["--sizes", "100"], "--sizes must be a comma-separated list from 192, 12288; got '100'"),
    (["--steps", "1,x"], "--steps must be a comma-separated list from 1, 2"),
    (["--threads", "0"], "--threads must be a comma-separated list of integers >= 1; got '0'"),
    (["--blocks", "dense,diag"], "--blocks must list some of dense, tensor, neuron, unit, gate; got 'dense,diag'"),
    (["--samples", "0"], "--samples must be >= 1; got 0"),
])
def test_bench_adapt_bad_options(capsys, argv, message):
    assert main(["bench", "adapt", *argv]) == 2
    assert message in capsys.readouterr().err


def test_reference_implementation_agrees_with_the_adaptor():
    # the plain reference (3k backward passes on the full model, textbook products) is the same algorithm
    from predictor.adapt import NrlsAdaptor

    bench = load_benchmark("adapt_bench")
    import numpy as np

    model = bench.make_model()
    rng = np.random.default_rng(0)
    for block in ("dense", "neuron"):
        fast = NrlsAdaptor(model, params="decoder.out.weight", block=block)
        blocks = [np.arange(192)] if block == "dense" else [np.arange(64) + 64 * i for i in range(3)]
        ref = bench.ReferenceNrls(model, ["decoder.out.weight"], blocks, torch.float64)
        for _ in range(3):
            x, fut = bench.random_window(rng)
            fast.update(x, fut[:2])
            ref.update(x, fut[:2])
        a = fast.model.decoder.out.weight
        b = ref.model.decoder.out.weight
        moved = (a - model.decoder.out.weight).abs().max()
        assert moved > 1e-4
        assert (a - b).abs().max() < 1e-3 * moved  # float32 Jacobians: agreement to rounding
