"""The NumPy mirror in its corners: one weight alone, a padded last frame, NaN padding, huge scores, intention mode."""

import numpy as np
import pytest
import torch

from predictor.adapt import TrajectoryJacobian
from predictor.mirror import JACOBIAN_PARAMS, NumpyMirror, supports

from .test_mirror import MASK, make_model, window


def _both(model, names, x, mask, k=3):
    """(H, H_ref, y, y_ref): the mirror's Jacobian and torch.func's, for one window."""
    H_ref, y_ref = TrajectoryJacobian(model, names, 100.0, backend="func")(x[None], mask[None], k)
    H, y = TrajectoryJacobian(model, names, 100.0, backend="numpy")(x[None], mask[None], k)
    return H, H_ref, y, y_ref


def _all_names(model):
    return [n for n, _ in model.named_parameters() if n in JACOBIAN_PARAMS]


@pytest.mark.parametrize("name", JACOBIAN_PARAMS)
def test_each_weight_alone_equals_torch_func(name):
    # each weight's own branch of the reverse pass, without another wanted weight switching it on
    model = make_model("general")
    H, H_ref, _, _ = _both(model, [name], window(), MASK)
    assert H.shape == H_ref.shape and H_ref.abs().max() > 0
    assert torch.allclose(H, H_ref, rtol=1e-10, atol=1e-12), (H - H_ref).abs().max()


def test_a_padded_last_frame_equals_torch_func():
    # padding comes first in windows the project builds, but the model takes any mask: a padded last
    # frame holds h^E_T = h^E_{T-1}, so the decoder's gradient has to pass through that step
    model = make_model("general")
    mask = torch.tensor([False, True, True, True, True, False])
    H, H_ref, y, y_ref = _both(model, _all_names(model), window(), mask)
    assert torch.allclose(y, y_ref, rtol=1e-12, atol=1e-12)
    assert torch.allclose(H, H_ref, rtol=1e-10, atol=1e-12), (H - H_ref).abs().max()


def test_nan_in_padded_rows_is_ignored():
    model = make_model("general")
    x = window().clone()
    x[:2] = float("nan")  # the rows MASK marks as padding
    H, H_ref, y, y_ref = _both(model, _all_names(model), x, MASK)
    assert torch.isfinite(H_ref).all() and torch.isfinite(y_ref).all()
    assert torch.allclose(y, y_ref, rtol=1e-12, atol=1e-12)
    assert torch.allclose(H, H_ref, rtol=1e-10, atol=1e-12)
    traj, probs = NumpyMirror(model).predict(x.numpy(), MASK.numpy())
    with torch.no_grad():
        out = model(x[None], MASK[None])
    np.testing.assert_allclose(traj, out.trajectory[0].numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(probs, out.probs[0].numpy(), rtol=1e-12, atol=1e-12)


def test_huge_intention_logits_give_the_models_probabilities():
    model = make_model()
    with torch.no_grad():
        model.classifier.fc2.bias[0] += 1000.0  # exp(1000) overflows unless the softmax shifts by the max
        out = model(window()[None])
    _, probs = NumpyMirror(model).predict(window().numpy())
    assert np.isfinite(probs).all()
    np.testing.assert_allclose(probs, out.probs[0].numpy(), rtol=1e-12, atol=1e-12)


def test_huge_attention_scores_give_the_models_trajectory():
    model = make_model("general")
    with torch.no_grad():
        model.attention.weight.mul_(1e4)
        out = model(window()[None])
    traj, _ = NumpyMirror(model).predict(window().numpy())
    assert np.isfinite(traj).all()
    np.testing.assert_allclose(traj, out.trajectory[0].numpy(), rtol=1e-10, atol=1e-12)


def test_intention_mode_is_mirrored_but_has_no_numpy_jacobian():
    # predict is mirrored; a Jacobian is not (the model predicts no trajectory: adaptors refuse it)
    model = make_model(mode="intention")
    assert supports(model)
    assert not supports(model, ["encoder.weight_hh"])
