"""reproduce_table1 / reproduce_table2 with training, evaluation and streaming stubbed: known numbers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from .test_cli import _kinect_file


def _acc(seed, row, full):
    return 0.5 + 0.1 * seed + 0.01 * list(ROWS).index(row) + (0.2 if full else 0.0)


def _mse(seed, row, full):
    return 10.0 + 3.0 * seed ** 2 + list(ROWS).index(row) + (100.0 if full else 0.0)


ROWS = ("single_intention", "single_trajectory", "multi")
MODE_ROW = {"intention": "single_intention", "trajectory": "single_trajectory", "multi": "multi"}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return _kinect_file(tmp_path_factory.mktemp("kinect") / "kinect.pkl", test=True, clips_per_action=(3, 1, 2))


@pytest.fixture
def stubs(monkeypatch):
    import predictor.adapt.stream
    import predictor.evaluate
    import predictor.train

    calls = {"train": [], "evaluate": [], "stream": []}

    def train_model(train_eps, graph, cfg, tcfg, **kwargs):
        calls["train"].append((cfg.mode, tcfg.seed))
        model = SimpleNamespace(mode=cfg.mode, seed=tcfg.seed, n_history=cfg.n_history)
        return SimpleNamespace(model=model, history=[0.0] * 3, best_epoch=2, seconds=0.25)

    def evaluate_model(model, episodes, graph, *, min_history=None, **kwargs):
        calls["evaluate"].append((model.mode, model.seed, min_history))
        full = min_history is not None
        row = MODE_ROW[model.mode]
        return {"windows": 7 if full else 11, "accuracy": _acc(model.seed, row, full),
                "mse_cm2": _mse(model.seed, row, full)}

    def run_stream(model, episodes, graph, adaptor, k=1, *, block=None, **kwargs):
        calls["stream"].append((model.mode, model.seed, adaptor, k, block))
        mse = 8.0 if adaptor == "none" else 8.0 - k
        return SimpleNamespace(accuracy=0.9 + 0.01 * k * (adaptor != "none"), mse_cm2=mse, ms_per_sample=0.5,
                               skipped=10 * k)

    monkeypatch.setattr(predictor.train, "train_model", train_model)
    monkeypatch.setattr(predictor.evaluate, "evaluate_model", evaluate_model)
    monkeypatch.setattr(predictor.adapt.stream, "run_stream", run_stream)
    return calls


def test_two_seeds_give_the_mean_and_the_sample_spread(data, stubs):
    from predictor.config import PredictorConfig
    from predictor.reproduce import reproduce_table1

    config = PredictorConfig()
    result = reproduce_table1(data, seeds=2, quiet=True, config=config)
    assert sorted({seed for _, seed in stubs["train"]}) == [0, 1]
    assert len(stubs["train"]) == 6 and result["seeds"] == 2 and len(result["runs"]) == 6
    for row, metrics in (("single_intention", ("accuracy",)), ("single_trajectory", ("mse_cm2",)),
                         ("multi", ("accuracy", "mse_cm2"))):
        assert set(result["table1"][row]) == set(metrics)
        for m in metrics:
            f = _acc if m == "accuracy" else _mse
            values = [f(0, row, False), f(1, row, False)]
            full = [f(0, row, True), f(1, row, True)]
            assert result["table1"][row][m] == pytest.approx(np.mean(values))
            assert result["spread"][row][m] == pytest.approx(np.std(values, ddof=1))
            assert result["table1_full_history"][row][m] == pytest.approx(np.mean(full))
            assert result["spread_full_history"][row][m] == pytest.approx(np.std(full, ddof=1))
    # each model evaluated twice: padded windows (the model's min_history) and full n_history ones
    assert sorted(h for *_, h in stubs["evaluate"] if h is not None) == [config.n_history] * 6
    assert sum(h is None for *_, h in stubs["evaluate"]) == 6
    assert result["windows"] == {"padded": 11, "full_history": 7, "min_history": config.min_history,
                                 "n_history": config.n_history}
    first = result["runs"][0]
    assert first["full_history_windows"] == 7 and first["windows"] == 11
    assert first["epochs"] == 3 and first["best_epoch"] == 2
    assert result["episodes"] == {"train": 36, "valid": 12, "test": 24}  # 12 actions
    assert result["evaluated_on"] == "test"


def test_table2_streams_seed_0_s_multi_task_model_with_k_1_2_5(data, stubs):
    from predictor.reproduce import PAPER_TABLE2, reproduce_table1

    result = reproduce_table1(data, seeds=2, quiet=True)
    assert result["table2_seed"] == 0 and result["paper_table2"] == PAPER_TABLE2
    assert {(mode, seed) for mode, seed, *_ in stubs["stream"]} == {("multi", 0)}
    assert [(adaptor, k) for _, _, adaptor, k, _ in stubs["stream"]] == [("none", 1), ("nrls", 1), ("nrls", 2),
                                                                       ("nrls", 5)]
    assert [block for *_, block in stubs["stream"][1:]] == ["neuron"] * 3
    table2 = result["table2"]
    assert list(table2) == ["none", "k1", "k2", "k5"]
    assert table2["none"]["mse_cm2"] == 8.0 and "skipped" not in table2["none"]
    for k in (1, 2, 5):
        row = table2[f"k{k}"]
        assert row["mse_cm2"] == 8.0 - k
        assert row["mse_change"] == pytest.approx((8.0 - k) / 8.0 - 1.0)
        assert row["skipped"] == 10 * k
        assert row["method"] == "nrls" and row["block"] == "neuron"


def test_exact_streams_the_dense_p(data, stubs):
    from predictor.reproduce import reproduce_table1

    reproduce_table1(data, seeds=1, quiet=True, exact=True)
    assert [block for *_, block in stubs["stream"][1:]] == ["dense"] * 3


def test_one_seed_has_a_spread_of_zero(data, stubs):
    from predictor.reproduce import reproduce_table1

    result = reproduce_table1(data, seeds=1, quiet=True, table2=False)
    assert "table2" not in result and "table2_seed" not in result
    assert {seed for _, seed in stubs["train"]} == {0}
    for table in (result["spread"], result["spread_full_history"]):
        for row in table.values():
            for value in row.values():
                assert value == 0.0 and isinstance(value, float)  # not NaN, not None
    assert result["table1"]["multi"]["accuracy"] == pytest.approx(_acc(0, "multi", False))


@pytest.mark.parametrize("seeds", [0, -1, 1.0, "2"])
def test_seeds_below_one_or_not_an_integer_are_refused(data, stubs, seeds):
    from predictor.errors import ConfigError
    from predictor.reproduce import reproduce_table1

    with pytest.raises(ConfigError, match="seeds must be an integer >= 1"):
        reproduce_table1(data, seeds=seeds, quiet=True)
    assert stubs["train"] == []


def test_file_digest_counts_every_byte(tmp_path):
    import hashlib

    from predictor.reproduce import _file_digest

    raw = bytes(range(256)) * (3 * 2 ** 20 // 256) + b"tail"
    path = tmp_path / "big.bin"
    path.write_bytes(raw)
    assert _file_digest(path) == {"bytes": 3 * 2 ** 20 + 4, "sha256": hashlib.sha256(raw).hexdigest()}
    path.write_bytes(raw[:3 * 2 ** 20])
    assert _file_digest(path)["bytes"] == 3 * 2 ** 20
