"""RLS-PAA on W^O: the kernel against the closed-form ridge solution, and the adaptor on a shifted stream."""

from __future__ import annotations

import copy

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import dataclasses

from predictor.adapt import AdaptorError, RlsAdaptor, rls_update
from predictor.adapt.nrls import DEFAULTS
from predictor.adapt.rls import RLS_P0

from .conftest import random_window


@pytest.mark.parametrize("k", [1, 3])
def test_rls_with_lambda_one_is_ridge_regression(k):
    # 1e-8 in float64: 40 recursive steps against one solve, a well-conditioned problem (cond ~ 10)
    rng = np.random.default_rng(0)
    D, C, steps, p0, r = 5, 3, 40, 0.5, 0.7
    Phi = torch.from_numpy(rng.normal(size=(steps * k, D)))
    Y = torch.from_numpy(rng.normal(size=(steps * k, C)))
    theta = torch.zeros(D, C, dtype=torch.float64)
    P = p0 * torch.eye(D, dtype=torch.float64)
    for i in range(steps):
        theta, P = rls_update(theta, P, Phi[i * k:(i + 1) * k], Y[i * k:(i + 1) * k], lam=1.0, r=r)
    ridge = torch.linalg.solve(Phi.T @ Phi + (r / p0) * torch.eye(D, dtype=torch.float64), Phi.T @ Y)
    assert torch.allclose(theta, ridge, rtol=0, atol=1e-8)
    # and P is the inverse of the regularised Gram matrix, divided by r
    assert torch.allclose(P, r * torch.linalg.inv(Phi.T @ Phi + (r / p0) * torch.eye(D, dtype=torch.float64)),
                          rtol=0, atol=1e-8)
    assert torch.equal(P, P.T)


def test_rls_forgetting_weights_recent_samples():
    # lambda < 1 is weighted ridge: P_N^-1 = lambda^N / p0 I + sum_i lambda^(N-i) phi_i phi_i^T / r
    # (Algorithm 1 divides by lambda after each step), i.e. weights lambda^(N-1-i), prior lambda^(N-1) r / p0
    rng = np.random.default_rng(1)
    D, N, p0, r, lam = 4, 30, 0.3, 0.5, 0.9
    Phi = torch.from_numpy(rng.normal(size=(N, D)))
    Y = torch.from_numpy(rng.normal(size=(N, 2)))
    theta, P = torch.zeros(D, 2, dtype=torch.float64), p0 * torch.eye(D, dtype=torch.float64)
    for i in range(N):
        theta, P = rls_update(theta, P, Phi[i:i + 1], Y[i:i + 1], lam=lam, r=r)
    w = lam ** torch.arange(N - 1, -1, -1, dtype=torch.float64)
    A = Phi.T @ (w[:, None] * Phi) + (lam ** (N - 1)) * (r / p0) * torch.eye(D, dtype=torch.float64)
    assert torch.allclose(theta, torch.linalg.solve(A, Phi.T @ (w[:, None] * Y)), rtol=0, atol=1e-9)


def _walk(rng, T, H):
    pos = np.cumsum(rng.normal(0.0, 0.01, size=(T + H + 1, 3)), axis=0) + np.array([0.3, -0.1, 1.2])
    hist = np.concatenate([pos[1:T + 1], pos[1:T + 1] - pos[:T]], axis=-1)
    return torch.from_numpy(hist.astype(np.float32))


def _stream(model, count, seed, shift):
    true = copy.deepcopy(model)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        w = true.decoder.out.weight
        w.add_(shift * w.abs().mean() * torch.randn(w.shape, generator=g))
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        X = _walk(rng, model.config.n_history, model.config.horizon)
        with torch.no_grad():
            out.append((X, true(X[None]).trajectory[0]))
    return out


def _mse(model, samples):
    with torch.no_grad():
        return float(np.mean([float(((model(X[None]).trajectory[0] - Y) * 100).pow(2).sum(-1).mean())
                              for X, Y in samples]))


@pytest.mark.parametrize("output", ["velocity", "position"])
def test_rls_lowers_error_on_shifted_output_layer(tiny_config, output):
    import dataclasses

    from predictor.model import MultiTaskPredictor

    torch.manual_seed(0)
    model = MultiTaskPredictor(dataclasses.replace(tiny_config, output=output), 4).eval()
    with torch.no_grad():
        model.input_std.fill_(0.02)  # outputs of a few cm, as a trained model's
    samples = _stream(model, 150, seed=3, shift=1.0)
    ad = RlsAdaptor(model, p0=1.0, measurement_noise=1e-3)
    before = _mse(ad.model, samples[100:])
    for X, Y in samples[:100]:
        assert ad.update(X, Y[:2])
    after = _mse(ad.model, samples[100:])
    assert before > 1e-2
    # W^O also feeds back into the decoder, which RLS ignores: not exact, but much better
    assert after < 0.2 * before
    assert ad.P.shape == (8, 8) and ad.P_bytes == 8 * 8 * 8


@pytest.mark.parametrize("bad", [float("nan"), 1e30])
def test_rls_non_finite_or_out_of_reach_is_skipped(tiny_predictor, bad):
    ad = RlsAdaptor(tiny_predictor)
    X = _walk(np.random.default_rng(0), 6, 4)
    Y = torch.zeros(2, 3)
    Y[1, 1] = bad
    before = ad.model.decoder.out.weight.clone()
    assert ad.update(X, Y) is False and ad.skipped == 1
    assert torch.equal(ad.model.decoder.out.weight, before) and torch.equal(ad.P, ad.p0 * torch.eye(8).double())


def test_rls_skips_a_step_whose_float32_weights_would_overflow(tiny_predictor, monkeypatch):
    from predictor.adapt import rls

    def huge(theta, P, *args):  # finite in float64, inf in the model's float32
        return torch.full_like(theta, 1e39), P

    monkeypatch.setattr(rls, "rls_update", huge)
    ad = RlsAdaptor(tiny_predictor)
    before = ad.model.decoder.out.weight.clone()
    assert ad.model.decoder.out.weight.dtype == torch.float32
    assert ad.update(_walk(np.random.default_rng(0), 6, 4), torch.zeros(2, 3)) is False and ad.skipped == 1
    assert torch.equal(ad.model.decoder.out.weight, before)


def test_rls_needs_an_output_layer(tiny_net):
    with pytest.raises(AdaptorError, match=r"RLS-PAA adapts 'decoder.out.weight' \(3, D\)"):
        RlsAdaptor(tiny_net)


def test_rls_refuses_bad_settings(tiny_predictor):
    with pytest.raises(AdaptorError, match="forgetting_factor must be a finite number > 0 and <= 1.0"):
        RlsAdaptor(tiny_predictor, forgetting_factor=0.0)
    with pytest.raises(AdaptorError, match="p0 must be a finite number > 0"):
        RlsAdaptor(tiny_predictor, p0=-1)


def test_rls_update_with_forgetting_and_epsilon_is_the_formula():
    rng = np.random.default_rng(2)
    D, k, lam, r, eps = 4, 2, 0.9, 0.5, 1e-3
    P = torch.from_numpy(np.diag(rng.uniform(0.1, 1, D)))
    phi = torch.from_numpy(rng.normal(size=(k, D)))
    y = torch.from_numpy(rng.normal(size=(k, 3)))
    theta = torch.from_numpy(rng.normal(size=(D, 3)))
    eye_k, eye_d = torch.eye(k, dtype=torch.float64), torch.eye(D, dtype=torch.float64)
    K = P @ phi.T @ torch.linalg.inv(phi @ P @ phi.T + r * eye_k)  # the textbook step
    theta_got, P_got = rls_update(theta, P, phi, y, lam=lam, r=r, eps=eps)
    torch.testing.assert_close(P_got, (P - K @ phi @ P + eps * eye_d) / lam, rtol=0, atol=1e-12)
    torch.testing.assert_close(theta_got, theta + K @ (y - phi @ theta), rtol=0, atol=1e-12)


def test_rls_velocity_targets_start_from_the_last_observed_position(tiny_predictor):
    ad = RlsAdaptor(tiny_predictor)
    assert tiny_predictor.config.output == "velocity"
    x = torch.zeros(1, tiny_predictor.config.n_history, 6)
    x[0, -1, :3] = torch.tensor([0.1, 0.2, 0.3])
    y = torch.tensor([[0.11, 0.2, 0.3], [0.13, 0.2, 0.3]])  # +1 cm, then +2 cm along x
    expected = torch.tensor([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(ad._targets(x, y).double(), expected, rtol=0, atol=1e-5)


def _fitted(config, output, frame):
    """A tiny predictor with a fitted normalisation: position and velocity stds differ, the mean is far from 0."""
    from predictor.model import MultiTaskPredictor

    torch.manual_seed(0)
    model = MultiTaskPredictor(dataclasses.replace(config, output=output, input_frame=frame), 4).eval()
    rng = np.random.default_rng(0)
    pairs = [random_window(rng, T=config.n_history, H=config.horizon, dtype=np.float32) for _ in range(64)]
    model.fit_normalisation(torch.stack([p[0] for p in pairs]), torch.stack([p[1] for p in pairs]))
    std = model.input_std.double()
    assert not torch.allclose(std[:3], std[3:], rtol=0.2)
    assert frame == "relative" or model.input_mean[:3].abs().min() > 0.05  # relative: positions about 0
    return model


@pytest.mark.parametrize("output, frame", [("velocity", "absolute"), ("position", "absolute"),
                                           ("position", "relative")])
def test_rls_updates_are_ridge_regression_of_the_first_step_in_cm(tiny_config, output, frame):
    """k = 1 and lambda = 1: the first decoder state does not depend on W^O, so N updates are one ridge
    regression of the observed first positions (cm) on those states, in the scaled weights g_c w_c
    (g = 100 * the velocity or the position std), starting from the trained ones.

    Kills: the velocity/position std swapped in the gain, the input mean or the relative frame's last
    position left out of position targets, P never updated."""
    model = _fitted(tiny_config, output, frame)
    p0, r = 0.5, 0.7
    ad = RlsAdaptor(model, p0=p0, forgetting_factor=1.0, measurement_noise=r)
    rng = np.random.default_rng(7)
    phis, residuals = [], []
    for _ in range(15):
        hist, fut = random_window(rng, T=tiny_config.n_history, H=tiny_config.horizon, dtype=np.float32)
        observed = fut[:1] + torch.from_numpy(rng.normal(0, 0.02, (1, 3)).astype(np.float32))
        with torch.no_grad():
            out = model(hist[None])  # the trained model: its first state and first predicted position
        phis.append(out.decoder_states[0, 0].double())
        residuals.append(100.0 * (observed[0].double() - out.trajectory[0, 0].double()))  # cm
        assert ad.update(hist, observed)
    std = model.input_std.double()
    g = 100.0 * (std[3:] if output == "velocity" else std[:3])
    Phi, R = torch.stack(phis), torch.stack(residuals)  # (N, D), (N, 3)
    D = Phi.shape[1]
    theta0 = model.decoder.out.weight.detach().double().T * g  # (D, 3)
    theta = theta0 + torch.linalg.solve(Phi.T @ Phi + (r / p0) * torch.eye(D, dtype=torch.float64), Phi.T @ R)
    expected = (theta / g).T
    got = ad.model.decoder.out.weight.detach().double()
    assert (got - model.decoder.out.weight.detach().double()).abs().max() > 1e-3  # it did move
    torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5)


def test_rls_defaults_are_the_papers_and_the_tuned_p0(tiny_predictor):
    """Kills: a changed default forgetting factor, measurement noise, epsilon or p0."""
    d = RlsAdaptor(tiny_predictor).describe()
    assert RLS_P0 == 1e-3 and d["p0"] == RLS_P0
    assert (d["forgetting_factor"], d["measurement_noise"], d["epsilon"]) == (
        DEFAULTS["forgetting_factor"], DEFAULTS["measurement_noise"], DEFAULTS["epsilon"]) == (0.999, 0.95, 0.0)


def test_a_forgetting_factor_of_one_is_accepted(tiny_predictor):
    """lam in (0, 1]: 1.0 (no forgetting) is allowed. Kills: the upper bound made exclusive."""
    from predictor.adapt import make_adaptor

    assert RlsAdaptor(tiny_predictor, forgetting_factor=1.0).forgetting_factor == 1.0
    assert make_adaptor("nrls", tiny_predictor, forgetting_factor=1.0).forgetting_factor == 1.0
