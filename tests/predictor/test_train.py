"""Training as a function: seeded, normalised on the training split only, early stopping, evaluation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from predictor.config import PredictorConfig, TrainConfig
from predictor.errors import ConfigError, DataError, ShapeError
from predictor.train import has_cpp_compiler, train_model

TINY = PredictorConfig(n_history=8, horizon=4, hidden=8, classifier_hidden=8, min_history=4)


@pytest.fixture(scope="module")
def episodes():
    import taskgraph as tg
    from envs.synthetic import synthesize_episodes

    from ..conftest import CARD_TASK

    graph = tg.load(CARD_TASK)
    return graph, synthesize_episodes(graph, subject="steady", episodes=3, seed=0)


def test_training_is_seeded_and_records_each_epoch(episodes):
    graph, eps = episodes
    cfg = TrainConfig(epochs=2, batch_size=256, seed=3)
    a = train_model(eps, graph, TINY, cfg, quiet=True)
    b = train_model(eps, graph, TINY, cfg, quiet=True)
    for (name, x), (_, y) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        assert torch.equal(x, y), name
    assert [r["epoch"] for r in a.history] == [1, 2]
    assert set(a.history[0]) >= {"loss", "val_loss", "val_acc", "val_mse_cm2", "lr"}
    assert a.valid_indices and a.train_episodes + a.valid_episodes == 3
    assert 1 <= a.best_epoch <= 2 and not a.model.training


def test_normalisation_comes_from_the_training_split_only(episodes):
    from predictor.data import make_windows

    graph, eps = episodes
    result = train_model(eps[:2], graph, TINY, TrainConfig(epochs=1), valid_episodes=eps[2:], quiet=True)
    w = make_windows(eps[:2], graph, 8, 4, min_history=4)
    real = w.history[w.mask]  # (M, 6)
    np.testing.assert_allclose(result.model.input_mean.numpy(), real.mean(0), rtol=1e-4, atol=1e-7)
    w_all = make_windows(eps, graph, 8, 4, min_history=4)
    assert not np.allclose(result.model.input_mean.numpy(), w_all.history[w_all.mask].mean(0), rtol=1e-4, atol=1e-7)


def test_early_stopping_and_the_time_limit(episodes):
    graph, eps = episodes
    result = train_model(eps, graph, TINY, TrainConfig(epochs=50, patience=1, lr=0.5), quiet=True)
    assert result.stopped == "early" and len(result.history) < 50
    result = train_model(eps, graph, TINY, TrainConfig(epochs=50, max_seconds=1e-9), quiet=True)
    assert result.stopped == "time" and len(result.history) == 1


def test_the_time_limit_stops_within_an_epoch(episodes, monkeypatch):
    """One slow epoch must not overrun the limit (aog demo's 3 minutes): the batch that ends past it is the last."""
    import torch

    graph, eps = episodes
    steps = []
    step = torch.optim.Adam.step
    monkeypatch.setattr(torch.optim.Adam, "step", lambda self, *a, **k: (steps.append(1), step(self, *a, **k))[1])
    result = train_model(eps, graph, TINY, TrainConfig(epochs=50, batch_size=4, max_seconds=1e-9), quiet=True)
    assert result.train_windows > 8 and len(steps) == 1  # an epoch would have been several batches
    assert result.stopped == "time" and len(result.history) == 1 and result.best_epoch == 1
    assert result.history[0]["windows"] == 4  # the record says the epoch was cut short


def test_augmented_training_runs(episodes):
    from predictor.config import AugmentConfig

    graph, eps = episodes
    aug = AugmentConfig(enabled=True, arc_rotate_deg=90, arc_scale=0.2, valid=True)
    result = train_model(eps, graph, TINY, TrainConfig(epochs=1, augment=aug), quiet=True)
    assert result.valid_windows > 0 and np.isfinite(result.history[0]["loss"])


@pytest.mark.parametrize("decay", [0.0, 0.9])
def test_the_returned_weights_are_the_moving_average_of_the_steps(episodes, decay):
    """ema_decay d: from the initial weights w_0 and each step's w_1..w_T, the model holds
    e_T, with e_0 = w_0 and e_t = d_t e_(t-1) + (1 - d_t) w_t, d_t = min(d, t / (9 + t))."""
    from torch.optim.optimizer import register_optimizer_step_post_hook, register_optimizer_step_pre_hook

    graph, eps = episodes
    weights = []

    def record(optimizer, args, kwargs):
        weights.append([p.detach().double().clone() for group in optimizer.param_groups for p in group["params"]])

    def record_first(optimizer, args, kwargs):
        if not weights:
            record(optimizer, args, kwargs)

    handles = [register_optimizer_step_pre_hook(record_first), register_optimizer_step_post_hook(record)]
    try:  # one epoch: its weights are the ones returned
        result = train_model(eps, graph, TINY, TrainConfig(epochs=1, batch_size=16, ema_decay=decay, augment={
            "enabled": False}), quiet=True)
    finally:
        for handle in handles:
            handle.remove()
    steps = len(weights) - 1
    assert steps > 81  # past the warm-up: d_t reaches d = 0.9 at t = 81
    average = weights[0]
    for t, w in enumerate(weights[1:], start=1):
        d = min(decay, t / (9 + t))
        average = [d * e + (1 - d) * p for e, p in zip(average, w)]
    got = [p.detach().double() for p in result.model.parameters()]
    for e, p in zip(average, got):
        torch.testing.assert_close(p, e, rtol=1e-5, atol=1e-6)
    if decay:
        assert not all(torch.allclose(p, last, atol=1e-6) for p, last in zip(got, weights[-1]))


def test_training_takes_the_largest_seed_and_the_usable_cpus_and_no_more(episodes, monkeypatch):
    # TrainConfig refuses seeds past MAX_SEED, train_model threads past the CPUs (torch overflows or crashes
    # there); the bounds themselves must train
    from predictor.config import MAX_SEED, usable_cpus

    graph, eps = episodes
    before = torch.get_num_threads()
    cfg = TrainConfig(epochs=1, seed=MAX_SEED, threads=usable_cpus(), augment={"enabled": False})
    result = train_model(eps, graph, TINY, cfg, quiet=True)
    assert len(result.history) == 1 and torch.get_num_threads() == before
    monkeypatch.setattr(torch, "set_num_threads", lambda n: pytest.fail(f"torch.set_num_threads({n}) was called"))
    with pytest.raises(ConfigError, match=f"threads must be at most {usable_cpus()}, the CPUs this process may use"):
        train_model(eps, graph, TINY, TrainConfig(epochs=1, threads=usable_cpus() + 1), quiet=True)


def test_training_without_usable_episodes_is_a_data_error(episodes):
    graph, eps = episodes
    with pytest.raises(DataError, match="no training episodes"):
        train_model([], graph, TINY)
    short = [ep for ep in eps]
    from envs.episode import Episode

    tiny = [Episode(e.positions[:5], e.labels[:5], e.valid[:5], e.timestamps[:5]) for e in short]
    with pytest.raises(DataError, match=r"the training episodes give no windows: each needs at least min_history \+ horizon = 8 frames"):
        train_model(tiny, graph, TINY, valid_episodes=eps)
    lost = [Episode(e.positions, e.labels, np.zeros(e.frames, bool), e.timestamps) for e in short]
    frames = sum(e.frames for e in lost)
    with pytest.raises(DataError, match=rf"in a row with a position \({frames} of their {frames} frames are lost: "
                                        r"marked invalid, or without a position\)"):
        train_model(lost, graph, TINY, valid_episodes=eps)


def test_evaluate_model_reports_the_paper_s_metrics(episodes):
    from predictor.evaluate import evaluate_model, format_report
    from predictor.metrics import mse_cm2
    from predictor.train import predict_windows

    graph, eps = episodes
    model = train_model(eps[:2], graph, TINY, TrainConfig(epochs=1), valid_episodes=eps[2:], quiet=True).model
    result = evaluate_model(model, eps[2:], graph, keep_predictions=True)
    w = result["_predictions"]["windows"]
    probs, traj = predict_windows(model, w)
    assert result["windows"] == len(w)
    assert result["accuracy"] == pytest.approx(float((probs.argmax(1) == w.labels).mean()))
    assert result["mse_cm2"] == pytest.approx(mse_cm2(traj, w.future), rel=1e-5)
    assert np.mean(result["mse_cm2_by_step"]) == pytest.approx(result["mse_cm2"], rel=1e-5)
    assert sum(r["windows"] for r in result["per_action"].values()) == len(w)
    assert np.asarray(result["confusion"]).sum() == len(w)
    assert "intention accuracy" in format_report(result)


def test_evaluate_model_refuses_another_task_s_model(episodes, small_graph):
    from predictor.evaluate import evaluate_model
    from predictor.model import MultiTaskPredictor

    graph, eps = episodes
    with pytest.raises(ShapeError, match="predicts 4 actions but task 'card_making' has 12"):
        evaluate_model(MultiTaskPredictor(TINY, 4), eps, graph)


def test_plots_are_written(tmp_path, episodes):
    from predictor.evaluate import evaluate_model, plot_confusion, plot_paths
    from predictor.train import plot_training_curve

    graph, eps = episodes
    fit = train_model(eps[:2], graph, TINY, TrainConfig(epochs=2), valid_episodes=eps[2:], quiet=True)
    result = evaluate_model(fit.model, eps[2:], graph, keep_predictions=True)
    plot_confusion(result, tmp_path / "c.png")
    plot_paths(result, tmp_path / "p.png", count=3)
    plot_training_curve(fit.history, tmp_path / "t.png")
    for name in ("c.png", "p.png", "t.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compile_auto_is_for_long_runs_with_a_compiler(monkeypatch):
    from predictor import train as T

    monkeypatch.setattr("shutil.which", lambda name: f"/usr/bin/{name}")
    auto = TrainConfig(epochs=10, batch_size=100)
    enough = T.COMPILE_MIN_BATCHES * 10  # windows: 10 epochs of COMPILE_MIN_BATCHES / 10 batches
    assert T._compile_wanted(auto, enough)
    assert not T._compile_wanted(auto, enough - 100)
    assert not T._compile_wanted(TrainConfig(), 16050)  # actor A's 2500 batches: a first compile would not pay
    assert not T._compile_wanted(TrainConfig(compile="off"), 10**7)
    assert T._compile_wanted(TrainConfig(compile="on", batch_size=100), 100)
    with pytest.raises(DataError, match="full batch of 100 training windows; these episodes give 99"):
        T._compile_wanted(TrainConfig(compile="on", batch_size=100), 99)
    monkeypatch.setattr("shutil.which", lambda name: None)
    assert not T._compile_wanted(auto, 10**7)


@pytest.mark.parametrize("mode", ["multi", "intention", "trajectory"])
def test_the_compiled_training_step_is_one_graph(mode):
    # a graph break (a tensor read in Python, such as a value check) splits the step that torch.compile
    # compiles, runs the rest eagerly and prints a wall of warnings during aog train
    from predictor.model import MultiTaskPredictor
    from predictor.train import _batch_loss

    model = MultiTaskPredictor(dataclasses.replace(TINY, mode=mode), 4)
    B, T = 4, TINY.n_history
    batch = (torch.randn(B, T, 6), torch.ones(B, T, dtype=torch.bool), torch.randn(B, TINY.horizon, 3),
             torch.tensor([0, 1, 2, 3]))
    found = torch._dynamo.explain(_batch_loss(model))(*batch)
    where = [f"{r.user_stack[-1].filename}:{r.user_stack[-1].lineno}" for r in found.break_reasons]
    assert found.graph_break_count == 0, where


def test_a_failing_compile_falls_back_to_eager_unless_asked_for(episodes, monkeypatch, capsys):
    from predictor import train as T

    graph, eps = episodes

    def broken_compile(fn, **kwargs):
        def call(*args):
            raise RuntimeError("no C++ compiler found")
        return call

    monkeypatch.setattr(torch, "compile", broken_compile)
    with pytest.raises(DataError, match=r"torch.compile failed \(RuntimeError: no C\+\+ compiler found\); train without it: --compile off"):
        train_model(eps, graph, TINY, TrainConfig(epochs=1, batch_size=32, compile="on"), quiet=True)
    monkeypatch.setattr(T, "COMPILE_MIN_BATCHES", 1)
    monkeypatch.setattr("shutil.which", lambda name: f"/usr/bin/{name}")
    result = train_model(eps, graph, TINY, TrainConfig(epochs=2, batch_size=32), quiet=True)
    assert not result.compiled and len(result.history) == 2
    assert all(np.isfinite(r["loss"]) for r in result.history)
    assert "torch.compile failed (RuntimeError: no C++ compiler found); training without it" in capsys.readouterr().err


def test_an_error_eager_training_also_raises_is_not_blamed_on_compile(episodes, monkeypatch):
    from predictor import train as T

    graph, eps = episodes

    class ModelBug(Exception):
        pass

    def failing_loss(model):
        def batch_loss(*batch):
            raise ModelBug("the model's own error")
        return batch_loss

    monkeypatch.setattr(T, "_batch_loss", failing_loss)
    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: lambda *args: fn(*args))  # "compiled": another object
    with pytest.raises(ModelBug, match="the model's own error"):  # as it is, not as a compile failure
        train_model(eps, graph, TINY, TrainConfig(epochs=1, batch_size=32, compile="on"), quiet=True)


@pytest.mark.slow  # about 30 s: the first torch.compile in a process
@pytest.mark.skipif(not has_cpp_compiler(),
                    reason="torch.compile needs a C++ compiler on PATH")
def test_the_compiled_training_step_matches_eager(episodes):
    from predictor.data import make_windows
    from predictor.model import MultiTaskPredictor
    from predictor.train import _batch_loss

    graph, eps = episodes
    config = PredictorConfig(n_history=4, horizon=2, hidden=8, classifier_hidden=8, min_history=2)  # short: compiles sooner
    windows = make_windows(eps, graph, config.n_history, config.horizon, min_history=config.min_history)
    history, future, labels, mask = (t[:64] for t in windows.tensors())
    assert not mask.all()  # short windows padded: the mask's path is compiled too
    torch.manual_seed(0)
    model = MultiTaskPredictor(config, len(graph.actions))
    model.fit_normalisation(history, future, mask)
    grads = []
    for fn in (_batch_loss(model), torch.compile(_batch_loss(model), dynamic=False)):
        model.zero_grad(set_to_none=True)
        loss = fn(history, mask, future, labels)
        loss.backward()
        grads.append((loss.detach(), [p.grad.clone() for p in model.parameters()]))
    (eager_loss, eager_grads), (compiled_loss, compiled_grads) = grads
    assert float(eager_loss) > 0
    torch.testing.assert_close(compiled_loss, eager_loss, rtol=1e-4, atol=1e-5)
    for (name, _), a, b in zip(model.named_parameters(), eager_grads, compiled_grads):
        torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-5, msg=lambda m, name=name: f"{name}: {m}")


def test_clips_as_short_as_a_window_train_whatever_the_time_warp(episodes):
    """A clip of min_history + horizon frames has one window; sped up by the time warp it has none. Such an
    epoch trains on the clips as recorded instead of stopping the run (it did, for some seeds)."""
    from .conftest import make_episode

    graph, _ = episodes
    clips = [make_episode([0] * 8, seed=s) for s in range(6)]  # TINY: min_history 4 + horizon 4 = 8 frames
    for seed in range(5):
        cfg = TrainConfig(epochs=4, seed=seed, batch_size=4, augment={"time_warp": 0.5})
        result = train_model(clips[:4], graph, TINY, cfg, valid_episodes=clips[4:], quiet=True)
        assert len(result.history) == 4


def test_predict_windows_refuses_a_batch_size_below_one(episodes):
    from predictor.data import make_windows
    from predictor.model import MultiTaskPredictor
    from predictor.train import predict_windows

    graph, eps = episodes
    windows = make_windows(eps[:1], graph, TINY.n_history, TINY.horizon, min_history=TINY.min_history)
    model = MultiTaskPredictor(TINY, len(graph.actions))
    for bad in (0, -1, 2.0):
        with pytest.raises(ConfigError, match=f"batch_size must be an integer >= 1; got {bad!r}"):
            predict_windows(model, windows, bad)
