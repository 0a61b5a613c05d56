"""NRLS-PAA against a literal float64 transcription of Algorithm 1, its block layouts, guards and effect."""

from __future__ import annotations

import copy

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from predictor.adapt import AdaptorError, NrlsAdaptor
from predictor.adapt import nrls as nrls_module
from predictor.errors import ShapeError

NAMES = ["encoder.weight_hh", "head.weight"]


def random_window(rng, T=6, H=3, dtype=np.float64):
    """A random-walk window: history (T, 6) (positions m, velocities m/frame) and its future (H, 3)."""
    pos = np.cumsum(rng.normal(0.0, 0.01, size=(T + H + 1, 3)), axis=0) + np.array([0.3, -0.1, 1.2])
    hist = np.concatenate([pos[1:T + 1], pos[1:T + 1] - pos[:T]], axis=-1)
    return torch.from_numpy(hist.astype(dtype)), torch.from_numpy(pos[T + 1:].astype(dtype))


def _flat(net, names):
    params = dict(net.named_parameters())
    return torch.cat([params[n].detach().reshape(-1) for n in names])


def _set(net, names, theta):
    params = dict(net.named_parameters())
    start = 0
    with torch.no_grad():
        for n in names:
            p = params[n]
            p.copy_(theta[start:start + p.numel()].reshape(p.shape))
            start += p.numel()


def literal_algorithm1(net, names, samples, *, p0, lam, r, eps, bound=None, scale=100.0, block_mask=None):
    """Algorithm 1 written out literally in float64: one backward pass per output row, textbook products.

    ``block_mask`` (n, n) bool restricts P to a block-diagonal pattern after each step (the decoupled
    variant: the update of a block-diagonal P, kept block-diagonal). ``bound``: a step that starts with
    trace(P) / n above bound * p0 uses lambda = 1.
    """
    net = copy.deepcopy(net)
    theta = _flat(net, names).clone()
    n = theta.numel()
    P = p0 * torch.eye(n, dtype=torch.float64)
    if block_mask is not None:
        P = P * block_mask
    history = []
    for X, Y in samples:
        k = Y.shape[0]
        _set(net, names, theta)
        params = [dict(net.named_parameters())[nm] for nm in names]
        for p in params:
            p.requires_grad_(True)
        out = net(X[None]).trajectory[0, :k].reshape(-1) * scale  # Y_hat = f(theta, X)
        rows = []
        for i in range(out.numel()):  # H = df/dtheta, row by row
            grads = torch.autograd.grad(out[i], params, retain_graph=True)
            rows.append(torch.cat([g.reshape(-1) for g in grads]))
        H = torch.stack(rows)  # (3k, n)
        for p in params:
            p.requires_grad_(False)
        Y_hat = out.detach()
        K = P @ H.T @ torch.linalg.inv(H @ P @ H.T + r * torch.eye(H.shape[0], dtype=torch.float64))
        lam_t = 1.0 if bound is not None and torch.trace(P) / n > bound * p0 else lam
        P = (P - K @ H @ P + eps * torch.eye(n, dtype=torch.float64)) / lam_t
        if block_mask is not None:
            P = P * block_mask
        theta = theta + K @ (Y.reshape(-1) * scale - Y_hat)
        history.append((theta.clone(), P.clone()))
    return history


def _samples(count, k, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        X, fut = random_window(rng)
        out.append((X, fut[:k] + torch.from_numpy(rng.normal(0, 0.004, size=(k, 3)))))
    return out


def _run(adaptor, samples):
    states = []
    for X, Y in samples:
        assert adaptor.update(X, Y)
        states.append((_flat(adaptor.model, adaptor.names).clone(), adaptor.covariance()))
    return states


# the paper's algorithm, and a fast-forgetting one whose P reaches the variance bound
SETTINGS = [dict(p0=0.01, lam=0.999, r=0.95, eps=0.0, bound=None), dict(p0=0.05, lam=0.98, r=0.5, eps=1e-4, bound=1.0)]


@pytest.mark.parametrize("setting", SETTINGS)
@pytest.mark.parametrize("k", [1, 2])
def test_dense_matches_literal_algorithm1(tiny_net, setting, k):
    # 1e-9: both are float64; they differ only in the order of operations (Cholesky vs inverse)
    samples = _samples(50, k)
    ref = literal_algorithm1(tiny_net, NAMES, samples, **setting)
    ad = NrlsAdaptor(tiny_net, params=NAMES, block="dense", p0=setting["p0"], forgetting_factor=setting["lam"],
                     measurement_noise=setting["r"], epsilon=setting["eps"],
                     variance_bound=setting["bound"])
    got = _run(ad, samples)
    for (t_ref, P_ref), (t_got, P_got) in zip(ref, got):
        assert torch.allclose(t_got, t_ref, rtol=0, atol=1e-9)
        assert torch.allclose(P_got, P_ref, rtol=0, atol=1e-9)
    assert (ad.unforgetting > 0) == (setting["bound"] is not None)  # the bound was reached, and matters
    # the adaptation really moved the weights (the comparison is not between two unchanged vectors)
    assert (got[-1][0] - _flat(tiny_net, NAMES)).abs().max() > 1e-3


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("k", [2, 3])
def test_tiled_triangle_matches_literal(tiny_net, monkeypatch, threads, k):
    # the lazily applied, tiled upper-triangle storage (uneven tiles of 7 for n = 60) is the same algorithm,
    # on one thread and with its tiles split over two (k=3: 9 outputs, padded to 16 columns)
    monkeypatch.setattr(nrls_module, "TILED_ABOVE", 16)
    setting = SETTINGS[1]
    samples = _samples(50, k, seed=3)
    ref = literal_algorithm1(tiny_net, NAMES, samples, **setting)
    ad = NrlsAdaptor(tiny_net, params=NAMES, block="dense", p0=setting["p0"], forgetting_factor=setting["lam"],
                     measurement_noise=setting["r"], epsilon=setting["eps"],
                     variance_bound=setting["bound"], tile=7, dtype="float64",
                     tile_threads=threads)
    assert isinstance(ad.parts[0], nrls_module._TiledBlock)
    got = _run(ad, samples)
    for (t_ref, P_ref), (t_got, P_got) in zip(ref, got):
        assert torch.allclose(t_got, t_ref, rtol=0, atol=1e-9)
        assert torch.allclose(P_got, P_ref, rtol=0, atol=1e-9)


def _block_mask(n, blocks):
    mask = torch.zeros(n, n, dtype=torch.float64)
    for index in blocks:
        idx = torch.from_numpy(index)
        mask[idx[:, None], idx[None, :]] = 1.0
    return mask


@pytest.mark.parametrize("block", ["tensor", "neuron", "unit", "gate"])
def test_decoupled_matches_block_diagonal_reference(tiny_net, block):
    # the decoupled update is the dense algorithm on a P that is kept block-diagonal (global innovation S)
    from predictor.adapt import parameter_blocks

    setting = SETTINGS[1]
    samples = _samples(30, 2, seed=1)
    ad = NrlsAdaptor(tiny_net, params=NAMES, block=block, p0=setting["p0"], forgetting_factor=setting["lam"],
                     measurement_noise=setting["r"], epsilon=setting["eps"],
                     variance_bound=setting["bound"])
    blocks = parameter_blocks(ad.jacobian.shapes, block)
    expected_count = {"tensor": 2, "neuron": 12 + 3, "unit": 4 + 3, "gate": 3 + 1}[block]
    assert len(blocks) == expected_count
    ref = literal_algorithm1(tiny_net, NAMES, samples, block_mask=_block_mask(ad.n, blocks), **setting)
    got = _run(ad, samples)
    for (t_ref, P_ref), (t_got, P_got) in zip(ref, got):
        assert torch.allclose(t_got, t_ref, rtol=0, atol=1e-9)
        assert torch.allclose(P_got, P_ref, rtol=0, atol=1e-9)


def test_decoupled_equals_dense_with_a_single_block(tiny_net):
    samples = _samples(20, 2, seed=2)
    dense = _run(NrlsAdaptor(tiny_net, params="encoder.weight_hh", block="dense"), samples)
    for block in ("tensor", "gate"):
        single = NrlsAdaptor(tiny_net, params="head.weight" if block == "gate" else "encoder.weight_hh",
                             block=block)
        if block == "gate":  # head.weight is not a GRU weight: one block, i.e. dense on it
            ref = _run(NrlsAdaptor(tiny_net, params="head.weight", block="dense"), samples)
        else:
            ref = dense
        got = _run(single, samples)
        assert single.block_count == 1
        assert torch.allclose(got[-1][0], ref[-1][0], rtol=0, atol=1e-12)
        assert torch.allclose(got[-1][1], ref[-1][1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("block", ["dense", "neuron"])
def test_covariance_stays_symmetric(tiny_net, block):
    ad = NrlsAdaptor(tiny_net, params=NAMES, block=block, forgetting_factor=0.95)
    for X, Y in _samples(40, 3, seed=5):
        ad.update(X, Y)
    P = ad.covariance()
    assert torch.equal(P, P.T)  # symmetrised every step: exactly, not approximately
    assert torch.linalg.eigvalsh(P).min() > 0


def test_float32_covariance_stays_symmetric(tiny_net, monkeypatch):
    monkeypatch.setattr(nrls_module, "TILED_ABOVE", 16)
    ad = NrlsAdaptor(tiny_net, params=NAMES, tile=16, dtype="float32")
    for X, Y in _samples(40, 3, seed=6):
        assert ad.update(X, Y)
    P = ad.covariance()
    assert (P - P.T).abs().max() <= 1e-6 * P.abs().max()  # rounding only; the off-diagonal tiles are exact
    assert torch.linalg.eigvalsh(P).min() > 0


@pytest.mark.parametrize("what", ["nan_observation", "inf_observation", "nan_history", "glitch_observation",
                                  "glitch_history", "centimetres"])
def test_non_finite_or_out_of_reach_update_is_skipped_and_weights_kept(tiny_net, what):
    ad = NrlsAdaptor(tiny_net, params=NAMES)
    samples = _samples(3, 2, seed=7)
    for X, Y in samples:
        ad.update(X, Y)
    before_theta = _flat(ad.model, NAMES).clone()
    before_P = ad.covariance()
    X, Y = samples[0]
    X, Y = X.clone(), Y.clone()
    if what == "nan_observation":
        Y[1, 2] = float("nan")
    elif what == "inf_observation":
        Y[0, 0] = float("inf")
    elif what == "nan_history":
        X[2, 1] = float("nan")
    elif what == "glitch_observation":  # finite, but no wrist: fitted, it would throw the weights far off
        Y[1, 0] = 3.4e38
    elif what == "glitch_history":
        X[4, 2] = -1e3
    else:
        X, Y = X * 100.0, Y * 100.0  # a stream in cm: positions near 120
    assert ad.update(X, Y) is False
    assert ad.skipped == 1 and ad.updates == 3
    assert torch.equal(_flat(ad.model, NAMES), before_theta)
    assert torch.equal(ad.covariance(), before_P)
    assert ad.update(*samples[1]) is True  # and it goes on adapting afterwards


@pytest.mark.parametrize("case", ["gain_overflows", "innovation_overflows"])
def test_overflowing_step_is_skipped(tiny_net, case):
    # finite inputs whose update is not finite: K (Y - Y_hat) overflows, or S = H P H^T + r I does
    ad = NrlsAdaptor(tiny_net, params=NAMES, p0=1e300 if case == "gain_overflows" else 0.01)
    g = torch.Generator().manual_seed(0)
    H = torch.randn(6, ad.n, generator=g, dtype=torch.float64) * (1e-10 if case == "gain_overflows" else 1e200)
    err = torch.full((6,), 1e300 if case == "gain_overflows" else 1.0, dtype=torch.float64)
    before, P_before = _flat(ad.model, NAMES).clone(), ad.covariance()
    assert ad._step(H, err) is False and ad.skipped == 1
    assert torch.equal(_flat(ad.model, NAMES), before) and torch.equal(ad.covariance(), P_before)


def test_a_step_whose_float32_weights_would_overflow_is_skipped():
    # delta ~ 1e43: finite in the float64 arithmetic of the update, inf once cast to the model's float32
    from .conftest import TinyNet

    net = TinyNet(dtype=torch.float32)
    ad = NrlsAdaptor(net, params=NAMES, p0=1e300)
    g = torch.Generator().manual_seed(0)
    H = torch.randn(6, ad.n, generator=g, dtype=torch.float64) * 1e-10
    before = _flat(ad.model, NAMES).clone()
    assert ad._step(H, torch.full((6,), 1e35, dtype=torch.float64)) is False and ad.skipped == 1
    assert torch.equal(_flat(ad.model, NAMES), before)


def test_reset_restores_weights_and_covariance(tiny_net):
    ad = NrlsAdaptor(tiny_net, params=NAMES)
    P0 = ad.covariance()
    theta0 = _flat(ad.model, NAMES).clone()
    for X, Y in _samples(5, 2):
        ad.update(X, Y)
    assert not torch.equal(_flat(ad.model, NAMES), theta0)
    ad.reset()
    assert torch.equal(_flat(ad.model, NAMES), theta0) and torch.equal(ad.covariance(), P0)
    assert ad.updates == 0 and ad.skipped == 0


def test_caller_model_is_not_modified(tiny_net):
    theta0 = _flat(tiny_net, NAMES).clone()
    ad = NrlsAdaptor(tiny_net, params=NAMES)
    for X, Y in _samples(5, 2):
        ad.update(X, Y)
    assert torch.equal(_flat(tiny_net, NAMES), theta0)


def _shifted_stream(model, param, shift, count, seed):
    """Windows of a 'new person': targets come from the model with ``param`` shifted."""
    true = copy.deepcopy(model)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        p = dict(true.named_parameters())[param]
        p.add_(shift * p.abs().mean() * torch.randn(p.shape, generator=g))
    rng = np.random.default_rng(seed)
    cfg = model.config
    out = []
    for _ in range(count):
        X, _ = random_window(rng, T=cfg.n_history, H=cfg.horizon, dtype=np.float32)
        with torch.no_grad():
            Y = true(X[None]).trajectory[0]
        out.append((X, Y))
    return out


def _mse_cm2(model, samples):
    with torch.no_grad():
        errs = [((model(X[None]).trajectory[0] - Y) * 100).pow(2).sum(-1).mean() for X, Y in samples]
    return float(torch.stack(errs).mean())


@pytest.mark.parametrize("block", ["dense", "neuron"])
def test_adaptation_lowers_error_on_shifted_stream(tiny_predictor, block):
    # fails if the update's sign or the Jacobian is wrong: the error would then grow or stay
    train = _shifted_stream(tiny_predictor, "encoder.weight_hh", 0.8, 200, seed=11)
    test = train[150:]
    # noise-free targets: a small r (cm^2) lets the filter trust them
    ad = NrlsAdaptor(tiny_predictor, block=block, p0=1.0, measurement_noise=1e-3)
    before = _mse_cm2(ad.model, test)
    for X, Y in train[:150]:
        assert ad.update(X, Y[:2])
    after = _mse_cm2(ad.model, test)
    assert before > 1e-3  # the shift is visible (cm^2)
    assert after < 0.1 * before


def test_sign_flipped_update_does_not_lower_error(tiny_predictor, monkeypatch):
    # the same stream with the error's sign flipped: the shifted-stream test above would catch it
    train = _shifted_stream(tiny_predictor, "encoder.weight_hh", 0.8, 200, seed=11)
    test = train[150:]
    ad = NrlsAdaptor(tiny_predictor, p0=1.0, measurement_noise=1e-3)
    original = ad._step
    monkeypatch.setattr(ad, "_step", lambda H, err: original(H, -err))
    before = _mse_cm2(ad.model, test)
    for X, Y in train[:150]:
        ad.update(X, Y[:2])
    assert _mse_cm2(ad.model, test) > 0.5 * before


def test_float32_auto_for_large_dense(tiny_predictor, monkeypatch):
    monkeypatch.setattr(nrls_module, "FLOAT64_MAX_ENTRIES", 100)
    ad = NrlsAdaptor(tiny_predictor)  # encoder.weight_hh (24, 8): 192 values, 36864 entries > 100
    assert ad.parts[0].dtype == torch.float32
    assert NrlsAdaptor(tiny_predictor, dtype="float64").parts[0].dtype == torch.float64
    assert ad.P_bytes == 192 * 192 * 4


@pytest.mark.parametrize("kwargs, match", [
    (dict(block="diagonal"), "block must be one of dense, tensor, neuron, unit, gate"),
    (dict(dtype="float16"), "dtype must be auto, float32 or float64"),
    (dict(p0=0.0), "p0 must be a finite number > 0"),
    (dict(p0=float("nan")), "p0 must be a finite number > 0"),
    (dict(forgetting_factor=1.5), r"forgetting_factor must be a finite number > 0 and <= 1.0"),
    (dict(measurement_noise=-1.0), "measurement_noise must be a finite number > 0"),
    (dict(epsilon=-1e-3), "epsilon must be a finite number >= 0"),
    (dict(tile=0), "tile must be an integer >= 1"),
    (dict(tile=2.5), "tile must be an integer >= 1"),
    (dict(tile_threads=0), "tile_threads must be an integer >= 1 or None"),
    (dict(variance_bound=0.0), "variance_bound must be"),
    (dict(symmetrize=0), "symmetrize must be True, False or an integer >= 1"),
    (dict(params="encoder.nothing*"), "parameter pattern 'encoder.nothing\\*' matches none"),
    (dict(params=""), "params must name at least one parameter pattern"),
    (dict(output_scale=0), "output_scale must be a finite number > 0"),
])
def test_invalid_settings_are_refused(tiny_net, kwargs, match):
    with pytest.raises(AdaptorError, match=match):
        NrlsAdaptor(tiny_net, **kwargs)


def test_not_a_module_is_refused():
    with pytest.raises(AdaptorError, match="model must be a torch.nn.Module"):
        NrlsAdaptor("model.pt")


def test_bad_shapes_are_refused(tiny_net):
    ad = NrlsAdaptor(tiny_net, params=NAMES)
    X, Y = _samples(1, 2)[0]
    with pytest.raises(ShapeError, match=r"observed_future_k must be \(k, 3\)"):
        ad.update(X, Y[:, :2])
    with pytest.raises(ShapeError, match=r"an adaptation window must be \(T, F\) or \(1, T, F\)"):
        ad.update(X[None].expand(2, -1, -1), Y)
    with pytest.raises(ShapeError, match=r"mask must be \(T,\)"):
        ad.update(X, Y, mask=torch.ones(3, dtype=torch.bool))


def test_intention_from_trained_weights(tiny_predictor, tiny_config):
    rng = np.random.default_rng(4)
    pairs = [random_window(rng, T=tiny_config.n_history, H=tiny_config.horizon, dtype=np.float32) for _ in range(20)]
    X = torch.stack([p[0] for p in pairs])
    ads = {which: NrlsAdaptor(tiny_predictor, params="encoder.weight_hh", intention=which)
           for which in ("trained", "adapted")}
    for ad in ads.values():
        for x, y in pairs:
            assert ad.update(x, y[:2] + 0.02)
    with torch.no_grad():
        trained = tiny_predictor(X)
    from predictor.adapt import make_adaptor

    assert make_adaptor("none", tiny_predictor, intention="adapted").describe()["intention"] == "trained"  # as is
    for which, ad in ads.items():
        out = ad.predict(X)
        assert ad.describe()["intention"] == which
        assert (out.trajectory - trained.trajectory).abs().max() > 1e-4  # adapted trajectory either way
        probs = torch.from_numpy(np.stack([ad.predict_window(x)[1] for x in X]))
        if which == "trained":
            assert torch.equal(out.probs, trained.probs)
            assert torch.allclose(probs, trained.probs, atol=1e-6)
        else:
            assert (out.probs - trained.probs).abs().max() > 1e-5
            assert torch.allclose(probs, out.probs, atol=1e-6)
    with pytest.raises(AdaptorError, match="intention must be one of adapted, trained; got 'frozen'"):
        NrlsAdaptor(tiny_predictor, intention="frozen")


@pytest.mark.parametrize("block", ["dense", "neuron"])
def test_variance_bound_bounds_the_covariance(tiny_net, block):
    # lambda = 0.9 winds P up within a few dozen steps in the directions the data hardly excites
    samples = _samples(120, 2, seed=8)
    free = NrlsAdaptor(tiny_net, params=NAMES, block=block, forgetting_factor=0.9, variance_bound=None)
    bounded = NrlsAdaptor(tiny_net, params=NAMES, block=block, forgetting_factor=0.9, p0=0.01, variance_bound=2.0)
    for X, Y in samples:
        assert free.update(X, Y) and bounded.update(X, Y)
    mean_free = torch.diagonal(free.covariance()).mean()
    mean_bounded = torch.diagonal(bounded.covariance()).mean()
    assert mean_free > 1.0  # without the bound: windup, a hundredfold above p0
    assert mean_bounded <= 0.02 / 0.9 * (1 + 1e-9)  # one step above the bound at most
    assert 0 < bounded.unforgetting < len(samples)
    # the trace kept without reading P is P's
    for ad in (free, bounded):
        assert ad._trace == pytest.approx(float(torch.diagonal(ad.covariance()).sum()), rel=1e-9)


def test_variance_bound_above_the_reach_of_the_stream_changes_nothing(tiny_net):
    samples = _samples(30, 2, seed=9)
    plain = _run(NrlsAdaptor(tiny_net, params=NAMES, variance_bound=None), samples)
    high = _run(NrlsAdaptor(tiny_net, params=NAMES, variance_bound=100.0), samples)
    for (t_a, P_a), (t_b, P_b) in zip(plain, high):
        assert torch.equal(t_a, t_b) and torch.equal(P_a, P_b)


def test_symmetrisation_removes_an_asymmetry_of_the_batched_p(tiny_net):
    # P - Z Z^T comes out bitwise symmetric from a symmetric P: only an injected asymmetry shows the step works
    ad = NrlsAdaptor(tiny_net, params=NAMES, block="dense")
    ad.parts[0].P[0, 0, 1] += 1e-7
    assert ad.update(*_samples(1, 2)[0])
    P = ad.covariance()
    assert torch.equal(P, P.T)


def test_symmetrisation_of_the_tiled_diagonal_every_16_steps(tiny_net, monkeypatch):
    monkeypatch.setattr(nrls_module, "TILED_ABOVE", 16)
    ad = NrlsAdaptor(tiny_net, params=NAMES, tile=16, dtype="float32")
    for i, j, B in ad.parts[0].tiles:
        if i == j:
            B[0, 1] += 1e-4
    for X, Y in _samples(16, 2, seed=6):
        assert ad.update(X, Y)
    P = ad.covariance()
    assert torch.equal(P, P.T)


def test_an_indefinite_innovation_covariance_is_skipped(tiny_net):
    ad = NrlsAdaptor(tiny_net, params=NAMES, block="dense")
    ad.parts[0].P.neg_().mul_(1e6)  # a corrupted P: S = H P H^T + r I is indefinite, yet finite
    before = ad.covariance()
    assert ad.update(*_samples(1, 2)[0]) is False and ad.skipped == 1
    assert torch.equal(ad.covariance(), before)
