"""The NumPy mirror of the predictor: its forward equals the model's, its reverse pass equals torch.func."""

import itertools

import numpy as np
import pytest
import torch

from predictor.adapt import AdaptorError, NrlsAdaptor, TrajectoryJacobian
from predictor.config import PredictorConfig
from predictor.mirror import JACOBIAN_PARAMS, NumpyMirror, supports
from predictor.model import MultiTaskPredictor

VARIANTS = list(itertools.product(["dot", "general"], ["velocity", "position"], ["absolute", "relative"],
                                  ["multi", "trajectory"]))
# an intention-only model has no Jacobian to mirror (adaptors refuse it), but its predict is mirrored
PREDICT_VARIANTS = VARIANTS + [(score, "velocity", "absolute", "intention") for score in ("dot", "general")]


def make_model(score="general", output="velocity", frame="absolute", mode="multi", dtype=torch.float64, seed=0):
    torch.manual_seed(seed)
    cfg = PredictorConfig(hidden=8, score=score, output=output, input_frame=frame, mode=mode, horizon=4,
                          n_history=6, min_history=3)
    model = MultiTaskPredictor(cfg, 3).to(dtype).eval()
    with torch.no_grad():  # non-trivial normalisation, so that a missed mean or std shows
        model.input_mean.copy_(0.1 * torch.randn(6))
        model.input_std.copy_(torch.rand(6) + 0.5)
        for p in model.parameters():  # larger weights than the default init: gates away from 0.5
            p.mul_(2.0)
    return model


def window(dtype=torch.float64, seed=1):
    gen = torch.Generator().manual_seed(seed)
    pos = torch.cumsum(0.05 * torch.randn(7, 3, generator=gen, dtype=torch.float64), dim=0)
    return torch.cat([pos[1:], pos[1:] - pos[:-1]], dim=-1).to(dtype)  # (6, 6)


MASK = torch.tensor([False, False, True, True, True, True])


@pytest.mark.parametrize("score,output,frame,mode", VARIANTS)
@pytest.mark.parametrize("masked", [False, True])
def test_jacobian_equals_torch_func(score, output, frame, mode, masked):
    model = make_model(score, output, frame, mode)
    names = [n for n, _ in model.named_parameters() if n in JACOBIAN_PARAMS]
    x = window()[None]
    mask = MASK[None] if masked else None
    for k in (1, 3, 4):
        H_ref, y_ref = TrajectoryJacobian(model, names, 100.0, backend="func")(x, mask, k)
        H, y = TrajectoryJacobian(model, names, 100.0, backend="numpy")(x, mask, k)
        assert H.shape == H_ref.shape == (3 * k, sum(dict(model.named_parameters())[n].numel() for n in names))
        assert torch.allclose(H, H_ref, rtol=1e-10, atol=1e-12), (k, (H - H_ref).abs().max())
        assert torch.allclose(y, y_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("score,output,frame,mode", PREDICT_VARIANTS)
@pytest.mark.parametrize("masked", [False, True])
def test_predict_equals_the_model(score, output, frame, mode, masked):
    model = make_model(score, output, frame, mode)
    x = window()
    mask = MASK if masked else None
    traj, probs = NumpyMirror(model).predict(x.numpy(), None if mask is None else mask.numpy())
    with torch.no_grad():
        out = model(x[None], None if mask is None else mask[None])
    np.testing.assert_allclose(traj, out.trajectory[0].numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(probs, out.probs[0].numpy(), rtol=1e-12, atol=1e-12)


def test_float32_model_computes_in_float32():
    model = make_model(dtype=torch.float32)
    x = window(torch.float32)[None]
    H_ref, _ = TrajectoryJacobian(model, ["encoder.weight_hh"], 100.0, backend="func")(x, None, 3)
    H, _ = TrajectoryJacobian(model, ["encoder.weight_hh"], 100.0, backend="numpy")(x, None, 3)
    assert H.dtype == torch.float32
    assert (H - H_ref).abs().max() <= 1e-5 * H_ref.abs().max()


def test_mirror_follows_weight_changes():
    # an adaptor changes weights in place; the mirror must not keep serving the old ones
    model = make_model()
    mirror = NumpyMirror(model)
    x = window().numpy()
    before, _ = mirror.predict(x)
    with torch.no_grad():
        model.decoder.out.weight.mul_(1.5)
    after, _ = mirror.predict(x)
    with torch.no_grad():
        expected = model(torch.from_numpy(x)[None]).trajectory[0].numpy()
    assert not np.allclose(before, after)
    np.testing.assert_allclose(after, expected, rtol=1e-12, atol=1e-12)


def test_what_is_not_covered_uses_torch_func():
    cosine = make_model(score="cosine")
    assert not supports(cosine, ["encoder.weight_hh"])
    assert TrajectoryJacobian(cosine, ["encoder.weight_hh"], 100.0).backend == "func"
    model = make_model()
    assert not supports(model, ["classifier.fc1.weight"])
    assert TrajectoryJacobian(model, ["classifier.fc1.weight"], 100.0).backend == "func"
    with pytest.raises(AdaptorError, match="backend='numpy' needs a MultiTaskPredictor with a dot or general"):
        TrajectoryJacobian(cosine, ["encoder.weight_hh"], 100.0, backend="numpy")
    with pytest.raises(AdaptorError, match="backend must be auto, numpy or func"):
        TrajectoryJacobian(model, ["encoder.weight_hh"], 100.0, backend="jax")
    with pytest.raises(ValueError, match="dot or general attention score"):
        NumpyMirror(cosine)


def test_nrls_updates_agree_across_backends():
    # ten adaptation steps with either Jacobian give the same weights (float64: to rounding)
    model = make_model()
    runs = []
    for backend in ("func", "numpy"):
        ad = NrlsAdaptor(model, params="encoder.weight_hh,decoder.out.weight")
        ad.jacobian = TrajectoryJacobian(ad.model, ad.names, ad.output_scale, backend=backend)
        for seed in range(10):
            w = window(seed=seed)
            ad.update(w, w[-3:, :3] + 0.01)
        runs.append(torch.cat([p.detach().reshape(-1) for p in ad.model.parameters()]))
    assert torch.allclose(runs[0], runs[1], rtol=1e-9, atol=1e-12)
    assert not torch.allclose(runs[0], torch.cat([p.detach().reshape(-1) for p in model.parameters()]))


def test_adaptor_predict_window_uses_the_mirror_and_checks_shapes():
    from predictor.adapt import NoAdaptor
    from predictor.errors import ShapeError

    model = make_model()
    adaptor = NoAdaptor(model)
    x = window()
    traj, probs = adaptor.predict_window(x, MASK)
    out = adaptor.predict(x, MASK)
    np.testing.assert_allclose(traj, out.trajectory[0].numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(probs, out.probs[0].numpy(), rtol=1e-12, atol=1e-12)
    assert adaptor._mirror  # the NumPy path was taken
    with pytest.raises(ShapeError, match=r"predict_window takes one window \(T, 6\) and a mask \(T,\); got \(6, 5\)"):
        adaptor.predict_window(np.zeros((6, 5)))
    with pytest.raises(ShapeError, match="and a mask"):
        adaptor.predict_window(x, MASK[:3])
