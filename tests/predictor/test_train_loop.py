"""The training loop: best-epoch restore, patience, schedules, the time limit, seeds, epochs of windows, loss
records, clipping, compiled batches, scoring, divergence (each test fails under a mutant that survived before)."""
import copy

import numpy as np
import pytest
import torch

from predictor.config import PredictorConfig, TrainConfig

TINY = PredictorConfig(n_history=8, horizon=4, hidden=8, classifier_hidden=8, min_history=4)


@pytest.fixture(scope="module")
def episodes():
    from pathlib import Path

    import predictor
    import taskgraph as tg
    from envs.synthetic import synthesize_episodes
    graph = tg.load(Path(predictor.__file__).parents[1] / "tasks" / "card_making.aog")
    return graph, synthesize_episodes(graph, subject="steady", episodes=3, seed=0)


def scripted(monkeypatch, losses, states=None):
    """score_windows returns the given validation losses in turn; records the scored weights of each call."""
    from predictor import train as T
    calls = iter(losses)

    def fake(model, windows, batch_size=2048):
        if states is not None:
            states.append(copy.deepcopy(model.state_dict()))
        loss = next(calls)
        return {"loss": loss, "ce": loss, "l2": 0.0, "accuracy": 0.5, "mse_cm2": 1.0}
    monkeypatch.setattr(T, "score_windows", fake)


NOAUG = {"enabled": False}


def test_the_best_epoch_s_weights_are_returned_not_the_last(episodes, monkeypatch):
    from predictor.train import train_model
    graph, eps = episodes
    states = []
    scripted(monkeypatch, [3.0, 1.0, 2.0, 2.5, 2.7], states)
    r = train_model(eps, graph, TINY, TrainConfig(epochs=5, patience=0, augment=NOAUG), quiet=True)
    assert r.best_epoch == 2 and len(r.history) == 5
    for name, t in r.model.state_dict().items():
        assert torch.equal(t, states[1][name]), name            # epoch 2's weights
    assert not all(torch.equal(t, states[-1][k]) for k, t in r.model.state_dict().items())


def test_patience_counts_epochs_since_the_best_and_stops_at_it(episodes, monkeypatch):
    from predictor.train import train_model
    graph, eps = episodes
    # improves at 1, 2, 4 (the count restarts there), then 3 bad epochs: stops after epoch 7 with patience 3
    scripted(monkeypatch, [5.0, 4.0, 4.5, 3.0, 3.5, 3.2, 3.1, 1.0, 1.0])
    r = train_model(eps, graph, TINY, TrainConfig(epochs=9, patience=3, schedule="none", augment=NOAUG), quiet=True)
    assert r.stopped == "early" and len(r.history) == 7 and r.best_epoch == 4


def test_an_improvement_below_1e_6_is_not_one(episodes, monkeypatch):
    from predictor.train import train_model
    graph, eps = episodes
    scripted(monkeypatch, [1.0, 1.0 - 1e-8, 1.0 - 2e-8])
    r = train_model(eps, graph, TINY, TrainConfig(epochs=3, patience=2, augment=NOAUG), quiet=True)
    assert r.best_epoch == 1 and r.stopped == "early"


def test_the_plateau_schedule_halves_after_three_flat_epochs(episodes, monkeypatch):
    from predictor.train import train_model
    graph, eps = episodes
    scripted(monkeypatch, [1.0, 2.0, 2.0, 2.0, 2.0, 2.0])
    r = train_model(eps, graph, TINY, TrainConfig(epochs=6, patience=0, lr=0.01, augment=NOAUG), quiet=True)
    assert [h["lr"] for h in r.history] == pytest.approx([0.01] * 4 + [0.005] * 2)  # 3 flat epochs: 2, 3, 4


def test_the_cosine_schedule_spans_all_epochs(episodes, monkeypatch):
    from predictor.train import train_model
    graph, eps = episodes
    scripted(monkeypatch, [1.0] * 4)
    r = train_model(eps, graph, TINY, TrainConfig(epochs=4, patience=0, schedule="cosine", augment=NOAUG), quiet=True)
    import math
    assert [h["lr"] for h in r.history] == pytest.approx([0.01 * (1 + math.cos(math.pi * e / 4)) / 2 for e in range(4)])


def test_time_is_reported_before_patience(episodes, monkeypatch):
    """Epoch 2 is both past the time limit and the patience-th bad epoch: stopped says time."""
    from predictor import train as T
    graph, eps = episodes
    scripted(monkeypatch, [1.0, 2.0])
    ticks = {"n": 0}
    real = T.time.perf_counter
    # the clock passes the limit only once epoch 2 has been validated (score_windows is the fake above)
    fake_scores = T.score_windows
    def scores(model, windows, batch_size=2048):
        out = fake_scores(model, windows, batch_size)
        ticks["n"] += 1
        return out
    monkeypatch.setattr(T, "score_windows", scores)
    base = real()
    monkeypatch.setattr(T.time, "perf_counter", lambda: base + (1000.0 if ticks["n"] >= 2 else 0.0))
    r = T.train_model(eps, graph, TINY, TrainConfig(epochs=5, patience=1, max_seconds=100, augment=NOAUG), quiet=True)
    assert len(r.history) == 2 and r.stopped == "time"


def test_different_seeds_draw_different_initial_weights_splits_and_augmentations(episodes, monkeypatch):
    from torch.optim.optimizer import register_optimizer_step_pre_hook

    from predictor import train as T
    from predictor.data import split_episodes
    graph, eps = episodes
    first, drawn = [], []
    def record(opt, args, kwargs):
        if len(first) == len(drawn_seeds):
            first.append([p.detach().clone() for g in opt.param_groups for p in g["params"]])
    real_aug = T.augment_episode
    def aug(ep, rng, cfg):
        out = real_aug(ep, rng, cfg)
        drawn.append(out.positions.copy())
        return out
    monkeypatch.setattr(T, "augment_episode", aug)
    drawn_seeds = []
    h = register_optimizer_step_pre_hook(record)
    try:
        results = {}
        for seed in (3, 4):
            drawn.clear()
            r = T.train_model(eps[:2], graph, TINY, TrainConfig(epochs=1, seed=seed), valid_episodes=eps[2:], quiet=True)
            results[seed] = [d.copy() for d in drawn]
            drawn_seeds.append(seed)
            # the epoch's augmented episodes are drawn from default_rng(seed), in episode order
            rng = np.random.default_rng(seed)
            for ep, got in zip(eps[:2], results[seed]):
                np.testing.assert_array_equal(got, real_aug(ep, rng, TrainConfig().augment).positions)
    finally:
        h.remove()
    assert not all(torch.equal(a, b) for a, b in zip(*first))  # torch.manual_seed(seed)
    r = T.train_model(eps, graph, TINY, TrainConfig(epochs=1, seed=7, augment=NOAUG), quiet=True)
    assert r.valid_indices == split_episodes(eps, 0.2, 7)[1]


def test_seed_everything_seeds_all_three_generators():
    import random

    from predictor.train import seed_everything
    draws = []
    for s in (1, 2):
        seed_everything(s)
        draws.append((random.random(), np.random.rand(), float(torch.rand(1))))
    assert all(a != b for a, b in zip(*draws))


def test_an_epoch_is_as_many_windows_as_the_recorded_set_and_never_empty(episodes):
    from predictor.train import train_model

    from .conftest import make_episode
    graph, eps = episodes
    clips = [make_episode([0] * 8, seed=s) for s in range(6)]
    for seed in range(5):  # short clips: a fast warp leaves no window (then the recorded clips are trained on)
        r = train_model(clips[:4], graph, TINY, TrainConfig(epochs=4, seed=seed, batch_size=4,
                        augment={"time_warp": 0.5}), valid_episodes=clips[4:], quiet=True)
        assert all(0 < h["windows"] <= r.train_windows for h in r.history), [h["windows"] for h in r.history]
    for seed in range(3):  # long episodes slowed down: more windows, still an epoch of train_windows
        r = train_model(eps[:2], graph, TINY, TrainConfig(epochs=2, seed=seed, augment={"time_warp": 0.5}),
                        valid_episodes=eps[2:], quiet=True)
        assert all(0 < h["windows"] <= r.train_windows for h in r.history)


def test_augment_valid_adds_one_fixed_copy_of_each_held_out_episode(episodes):
    from predictor.data import augment_episode, make_windows
    from predictor.train import train_model
    graph, eps = episodes
    cfg = TrainConfig(epochs=1, seed=5, augment={"valid": True})
    r = train_model(eps[:2], graph, TINY, cfg, valid_episodes=eps[2:], quiet=True)
    rng = np.random.default_rng([5, 1])
    copies = [augment_episode(ep, rng, cfg.augment) for ep in eps[2:]]
    want = make_windows(eps[2:] + copies, graph, 8, 4, min_history=4)
    assert r.valid_windows == len(want)


def test_the_recorded_loss_is_the_mean_over_windows(episodes, monkeypatch):
    """batch 100 over N windows: the last batch is partial; the record weighs each batch by its windows."""
    from predictor import train as T
    graph, eps = episodes
    losses = []
    real = T._backward
    def spy(batch_loss, batch, opt):
        loss = real(batch_loss, batch, opt)
        losses.append((float(loss.detach()), len(batch[0])))
        return loss
    monkeypatch.setattr(T, "_backward", spy)
    r = T.train_model(eps[:2], graph, TINY, TrainConfig(epochs=1, batch_size=100, augment=NOAUG),
                      valid_episodes=eps[2:], quiet=True)
    assert r.train_windows % 100 != 0
    want = sum(l * n for l, n in losses) / sum(n for _, n in losses)
    assert r.history[0]["loss"] == pytest.approx(want, rel=1e-6)


def test_the_validation_scores_are_the_returned_model_s(episodes):
    from predictor.data import make_windows
    from predictor.train import score_windows, train_model
    graph, eps = episodes
    r = train_model(eps[:2], graph, TINY, TrainConfig(epochs=1), valid_episodes=eps[2:], quiet=True)
    w = make_windows(eps[2:], graph, 8, 4, min_history=4)
    assert r.history[0]["val_loss"] == pytest.approx(score_windows(r.model, w)["loss"], rel=1e-5)


def test_grad_clip_0_turns_clipping_off_and_the_clip_bounds_the_step(episodes, monkeypatch):
    from predictor import train as T
    graph, eps = episodes
    norms = []
    real = torch.nn.utils.clip_grad_norm_
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", lambda params, m, *a, **k: norms.append(m) or real(params, m, *a, **k))
    T.train_model(eps[:2], graph, TINY, TrainConfig(epochs=1, grad_clip=0.0, augment=NOAUG), valid_episodes=eps[2:], quiet=True)
    assert norms == []
    T.train_model(eps[:2], graph, TINY, TrainConfig(epochs=1, grad_clip=0.5, augment=NOAUG), valid_episodes=eps[2:], quiet=True)
    assert norms and set(norms) == {0.5}


def test_compiled_epochs_are_full_batches_only(episodes, monkeypatch):
    from predictor import train as T
    graph, eps = episodes
    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: lambda *args: fn(*args))
    sizes = []
    real = T._backward
    monkeypatch.setattr(T, "_backward", lambda bl, batch, opt: (sizes.append(len(batch[0])), real(bl, batch, opt))[1])
    r = T.train_model(eps[:2], graph, TINY, TrainConfig(epochs=1, batch_size=100, compile="on", augment=NOAUG),
                      valid_episodes=eps[2:], quiet=True)
    assert r.compiled and set(sizes) == {100} and len(sizes) == r.train_windows // 100


def test_score_windows_weighs_batches_by_their_windows(episodes):
    from predictor.data import make_windows
    from predictor.model import MultiTaskPredictor
    from predictor.train import score_windows
    graph, eps = episodes
    w = make_windows(eps, graph, 8, 4, min_history=4)
    torch.manual_seed(0)
    model = MultiTaskPredictor(TINY, len(graph.actions))
    whole = score_windows(model, w, batch_size=len(w))
    split = score_windows(model, w, batch_size=len(w) // 3 + 1)
    for k in ("loss", "ce", "l2", "accuracy"):
        assert split[k] == pytest.approx(whole[k], rel=1e-5), k


def test_a_diverged_run_is_an_error(episodes, monkeypatch):
    from predictor import train as T
    from predictor.errors import DataError
    graph, eps = episodes
    real = T._backward
    monkeypatch.setattr(T, "_backward", lambda bl, batch, opt: real(bl, batch, opt) * float("nan"))
    with pytest.raises(DataError, match="training diverged at epoch 1"):
        T.train_model(eps[:2], graph, TINY, TrainConfig(epochs=2, augment=NOAUG), valid_episodes=eps[2:], quiet=True)


def test_validation_accuracy_is_the_share_of_argmax_hits(episodes):
    from predictor.data import make_windows
    from predictor.model import MultiTaskPredictor
    from predictor.train import predict_windows, score_windows
    graph, eps = episodes
    w = make_windows(eps, graph, 8, 4, min_history=4)
    torch.manual_seed(1)
    model = MultiTaskPredictor(TINY, len(graph.actions))
    probs, _ = predict_windows(model, w)
    assert score_windows(model, w)["accuracy"] == pytest.approx(float((probs.argmax(1) == w.labels).mean()))


def test_a_compiled_step_that_fails_after_working_raises_instead_of_falling_back(episodes, monkeypatch):
    from predictor import train as T
    graph, eps = episodes
    monkeypatch.setattr(T, "COMPILE_MIN_BATCHES", 1)
    monkeypatch.setattr("shutil.which", lambda name: f"/usr/bin/{name}")
    def flaky_compile(fn, **kwargs):
        calls = {"n": 0}
        def call(*args):
            calls["n"] += 1
            if calls["n"] > 1:
                raise RuntimeError("a later batch's own error")
            return fn(*args)
        return call
    monkeypatch.setattr(torch, "compile", flaky_compile)
    with pytest.raises(RuntimeError, match="a later batch's own error"):
        T.train_model(eps, graph, TINY, TrainConfig(epochs=1, batch_size=32, augment=NOAUG), quiet=True)


def test_a_validation_loss_that_is_not_finite_is_an_error(episodes, monkeypatch):
    """No epoch could be chosen as the best: before, the last raw weights came back with best_epoch 0."""
    from predictor.errors import DataError
    from predictor.train import train_model

    graph, eps = episodes
    scripted(monkeypatch, [float("nan")] * 3)
    with pytest.raises(DataError, match=r"the validation loss was not finite at any epoch \(nan at the last\)"):
        train_model(eps, graph, TINY, TrainConfig(epochs=3, augment=NOAUG), quiet=True)


def test_a_validation_loss_that_is_not_finite_after_a_finite_one_is_a_bad_epoch(episodes, monkeypatch):
    from predictor.train import train_model

    graph, eps = episodes
    states = []
    scripted(monkeypatch, [1.0, 0.5, float("nan"), 0.6, 0.7], states)
    r = train_model(eps, graph, TINY, TrainConfig(epochs=5, patience=0, augment=NOAUG), quiet=True)
    assert r.best_epoch == 2 and len(r.history) == 5
    for name, t in r.model.state_dict().items():
        assert torch.equal(t, states[1][name]), name


def test_valid_episodes_counts_the_held_out_episodes_not_their_perturbed_copies(episodes):
    from predictor.train import train_model

    graph, eps = episodes
    for valid in (False, True):
        r = train_model(eps[:2], graph, TINY, TrainConfig(epochs=1, augment={"valid": valid}), valid_episodes=eps[2:],
                        quiet=True)
        assert r.valid_episodes == 1 and r.train_episodes == 2
