"""Online SGD and Adam: one step against a hand-computed gradient step, guards, and effect."""

from __future__ import annotations

import copy

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from predictor.adapt import AdamAdaptor, AdaptorError, SgdAdaptor
from predictor.adapt.gradient import ADAM_LR, SGD_LR

NAMES = ["encoder.weight_hh", "head.weight"]


def _sample(seed=0, k=2):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0.0, 0.01, size=(10, 3)), axis=0)
    X = np.concatenate([pos[1:7], pos[1:7] - pos[:6]], axis=-1)
    return torch.from_numpy(X), torch.from_numpy(pos[7:7 + k] + 0.01)


def _reference_grad(net, X, Y):
    """The gradient of (1/k) sum_j ||100 y_j - 100 yhat_j||^2 by plain autograd."""
    net = copy.deepcopy(net)
    params = [dict(net.named_parameters())[n] for n in NAMES]
    for p in params:
        p.requires_grad_(True)
    k = Y.shape[0]
    loss = ((net(X[None]).trajectory[0, :k] * 100 - Y * 100) ** 2).sum() / k
    return torch.cat([g.reshape(-1) for g in torch.autograd.grad(loss, params)])


def _flat(model):
    params = dict(model.named_parameters())
    return torch.cat([params[n].detach().reshape(-1) for n in NAMES])


def test_sgd_step_is_minus_lr_times_gradient(tiny_net):
    X, Y = _sample()
    ad = SgdAdaptor(tiny_net, params=NAMES, lr=1e-3)
    before = _flat(ad.model).clone()
    assert ad.update(X, Y)
    assert torch.allclose(_flat(ad.model), before - 1e-3 * _reference_grad(tiny_net, X, Y), rtol=0, atol=1e-12)


def test_adam_two_steps_match_the_textbook(tiny_net):
    lr, (b1, b2), eps = 1e-2, (0.9, 0.999), 1e-8
    ad = AdamAdaptor(tiny_net, params=NAMES, lr=lr)
    ref = copy.deepcopy(tiny_net)
    theta = _flat(ref).clone()
    m = v = torch.zeros_like(theta)
    for t, seed in enumerate((0, 1), start=1):
        X, Y = _sample(seed)
        g = _reference_grad(ref, X, Y)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        theta = theta - lr * (m / (1 - b1 ** t)) / ((v / (1 - b2 ** t)).sqrt() + eps)
        start = 0
        with torch.no_grad():
            for n in NAMES:
                p = dict(ref.named_parameters())[n]
                p.copy_(theta[start:start + p.numel()].reshape(p.shape))
                start += p.numel()
        assert ad.update(X, Y)
        assert torch.allclose(_flat(ad.model), theta, rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad", [float("nan"), 50.0])
@pytest.mark.parametrize("cls", [SgdAdaptor, AdamAdaptor])
def test_non_finite_or_out_of_reach_step_is_skipped_and_state_kept(tiny_net, cls, bad):
    ad = cls(tiny_net, params=NAMES, lr=1e-3)
    ad.update(*_sample(0))
    state = copy.deepcopy(ad._state)
    before = _flat(ad.model).clone()
    X, Y = _sample(1)
    Y[0, 0] = bad
    assert ad.update(X, Y) is False and ad.skipped == 1 and ad.updates == 1
    assert torch.equal(_flat(ad.model), before)
    if state is not None:
        assert all(torch.equal(a, b) for a, b in zip(state[:2], ad._state[:2])) and state[2] == ad._state[2]


@pytest.mark.parametrize("cls, lr", [(SgdAdaptor, 1.0), (AdamAdaptor, 3e-3)])
def test_gradient_adaptation_lowers_error(tiny_predictor, cls, lr):
    # a "new person": targets from the model with its encoder W_hh shifted; the step sizes suit this tiny model
    true = copy.deepcopy(tiny_predictor)
    g = torch.Generator().manual_seed(11)
    with torch.no_grad():
        w = true.encoder.weight_hh
        w.add_(0.8 * w.abs().mean() * torch.randn(w.shape, generator=g))
    rng = np.random.default_rng(11)
    samples = []
    for _ in range(200):
        pos = np.cumsum(rng.normal(0.0, 0.01, size=(11, 3)), axis=0) + np.array([0.3, -0.1, 1.2])
        X = torch.from_numpy(np.concatenate([pos[1:7], pos[1:7] - pos[:6]], axis=-1).astype(np.float32))
        with torch.no_grad():
            samples.append((X, true(X[None]).trajectory[0]))

    def mse(model):
        with torch.no_grad():
            return float(np.mean([float(((model(X[None]).trajectory[0] - Y) * 100).pow(2).sum(-1).mean())
                                  for X, Y in samples[150:]]))

    ad = cls(tiny_predictor, lr=lr)
    before = mse(ad.model)
    for X, Y in samples[:150]:
        assert ad.update(X, Y[:2])
    assert before > 1e-3
    assert mse(ad.model) < 0.5 * before


@pytest.mark.parametrize("kwargs, match", [
    (dict(lr=0.0), "lr must be a finite number > 0"),
    (dict(lr=float("inf")), "lr must be a finite number > 0"),
    (dict(betas=(0.9,)), r"betas must be two numbers in \[0, 1\)"),
    (dict(betas=(1.0, 0.9)), r"betas must be two numbers in \[0, 1\)"),
    (dict(eps=0.0), "eps must be a finite number > 0"),
])
def test_adam_refuses_bad_settings(tiny_net, kwargs, match):
    with pytest.raises(AdaptorError, match=match):
        AdamAdaptor(tiny_net, params=NAMES, **kwargs)


def test_a_step_that_overflows_the_weights_is_skipped(tiny_net):
    ad = SgdAdaptor(tiny_net, params=NAMES, lr=1e308)  # a finite gradient, a step past the float64 range
    X, Y = _sample(3)
    before = _flat(ad.model).clone()
    assert ad.update(X, Y + 5.0) is False and ad.skipped == 1 and ad.updates == 0
    assert torch.equal(_flat(ad.model), before)


def test_an_adam_step_that_overflows_leaves_the_moments_unchanged(tiny_predictor):
    """The module says a skipped update leaves Adam's moments unchanged, also when it is the step that
    overflows. Kills: the new moments committed before the overflow check."""
    from .conftest import random_window

    ad = AdamAdaptor(tiny_predictor, lr=1e39)  # finite as a float, past float32's range: the step is +-inf
    weight = ad.model.encoder.weight_hh
    before = weight.detach().clone()
    rng = np.random.default_rng(3)
    hist, fut = random_window(rng, T=6, H=4, dtype=np.float32)
    assert ad.update(hist, fut[:2] + 0.05) is False and ad.skipped == 1 and ad.updates == 0
    assert torch.equal(weight, before)
    mean, var, t = ad._state
    assert t == 0 and not mean.any() and not var.any()
    # and the next update is the first step of a fresh Adam
    fresh = AdamAdaptor(tiny_predictor, lr=1e-3)
    ad.lr = 1e-3
    hist, fut = random_window(rng, T=6, H=4, dtype=np.float32)
    assert ad.update(hist, fut[:2] + 0.05) and fresh.update(hist, fut[:2] + 0.05)
    assert torch.equal(weight, fresh.model.encoder.weight_hh)


def test_gradient_defaults_are_the_tuned_ones(tiny_net):
    """The module notes' tuned rates (SGD 1e-2, Adam 3e-4) and Adam's textbook betas and eps are the defaults.
    Kills: SGD defaulting to Adam's rate, a changed tuned constant, changed betas or eps."""
    assert (SGD_LR, ADAM_LR) == (1e-2, 3e-4)
    assert SgdAdaptor(tiny_net, params=NAMES).lr == SGD_LR
    adam = AdamAdaptor(tiny_net, params=NAMES)
    assert adam.lr == ADAM_LR and adam.betas == (0.9, 0.999) and adam.eps == 1e-8
