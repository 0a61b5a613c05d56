"""The hand-written GRU cell against torch.nn.GRUCell, and torch.func through the whole model."""

from __future__ import annotations

import pytest
import torch

from predictor.gru import GRUCell


def test_gru_cell_matches_torch_gru_cell_with_copied_weights(seed):
    ref = torch.nn.GRUCell(5, 7).double()
    mine = GRUCell(5, 7).double()
    with torch.no_grad():
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            getattr(mine, name).copy_(getattr(ref, name))
    x = torch.randn(4, 5, dtype=torch.float64)
    h = torch.randn(4, 7, dtype=torch.float64)
    # 1e-6: both compute the same float64 expression; only the order of the sums may differ
    assert torch.allclose(mine(x, h), ref(x, h), atol=1e-6, rtol=0)
    # and over a few steps, where a wrong gate order would compound
    h1, h2 = h, h
    for _ in range(5):
        h1, h2 = mine(x, h1), ref(x, h2)
    assert torch.allclose(h1, h2, atol=1e-6, rtol=0)


def test_gru_cell_parameter_layout_is_torch_s():
    cell = GRUCell(6, 64)
    shapes = {n: tuple(p.shape) for n, p in cell.named_parameters()}
    assert shapes == {"weight_ih": (192, 6), "weight_hh": (192, 64), "bias_ih": (192,), "bias_hh": (192,)}
    assert cell.weight_hh.numel() == 12288


def test_model_parameter_names_of_the_contract():
    from predictor.config import PredictorConfig
    from predictor.model import MultiTaskPredictor

    params = dict(MultiTaskPredictor(PredictorConfig(), 12).named_parameters())
    assert params["encoder.weight_ih"].shape == (192, 6)
    assert params["encoder.weight_hh"].numel() == 12288
    assert params["decoder.weight_ih"].shape == (192, 3 + 64)
    assert params["decoder.out.weight"].shape == (3, 64) and params["decoder.out.weight"].numel() == 192
    assert "decoder.out.bias" not in params
    assert params["classifier.fc1.weight"].shape == (64, 128) and params["classifier.fc2.weight"].shape == (12, 64)


@pytest.mark.parametrize("score", ["dot", "general", "cosine"])
def test_jacrev_through_functional_call_matches_finite_differences(score, seed):
    from torch.func import functional_call, jacrev

    from predictor.config import PredictorConfig
    from predictor.model import MultiTaskPredictor

    model = MultiTaskPredictor(PredictorConfig(n_history=4, horizon=2, hidden=3, classifier_hidden=4, score=score,
                                               min_history=1), 3).double()
    history = torch.randn(2, 4, 6, dtype=torch.float64) * 0.05
    mask = torch.tensor([[True] * 4, [False, True, True, True]])
    params = {k: v.detach() for k, v in model.named_parameters()}

    def traj(w_hh):
        return functional_call(model, {**params, "encoder.weight_hh": w_hh}, (history, mask)).trajectory

    def logits(w_out):
        return functional_call(model, {**params, "decoder.out.weight": w_out}, (history, mask)).logits

    for fn, name in ((traj, "encoder.weight_hh"), (logits, "decoder.out.weight")):
        w = params[name]
        jac = jacrev(fn)(w)  # output shape + w shape
        numeric = torch.zeros_like(jac)
        eps = 1e-6
        for idx in range(w.numel()):
            dw = torch.zeros_like(w).view(-1)
            dw[idx] = eps
            dw = dw.view_as(w)
            numeric.view(*fn(w).shape, -1)[..., idx] = (fn(w + dw) - fn(w - dw)) / (2 * eps)
        # central differences in float64: truncation O(eps^2) and rounding ~1e-16/eps = 1e-10
        assert torch.allclose(jac, numeric, atol=1e-7, rtol=1e-5), name


def test_vmap_of_jacrev_gives_per_sample_jacobians(seed):
    from torch.func import functional_call, jacrev, vmap

    from predictor.config import PredictorConfig
    from predictor.model import MultiTaskPredictor

    model = MultiTaskPredictor(PredictorConfig(n_history=4, horizon=2, hidden=3, classifier_hidden=4,
                                               min_history=1), 3)
    history = torch.randn(5, 4, 6) * 0.05
    params = {k: v.detach() for k, v in model.named_parameters()}

    def one(w, h):  # one sample
        return functional_call(model, {**params, "encoder.weight_hh": w}, (h.unsqueeze(0),)).trajectory[0]

    per_sample = vmap(jacrev(one), in_dims=(None, 0))(params["encoder.weight_hh"], history)
    assert per_sample.shape == (5, 2, 3, 9, 3)
    direct = jacrev(one)(params["encoder.weight_hh"], history[3])
    assert torch.allclose(per_sample[3], direct, atol=1e-6)
