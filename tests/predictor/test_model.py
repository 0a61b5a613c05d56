"""The predictor's shapes, masks, boundary checks, loss, and that it can learn at all."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from predictor.errors import PredictorError, ShapeError
from predictor.model import MultiTaskPredictor


def _history(B=2, T=5):
    return torch.randn(B, T, 6) * 0.02 + torch.tensor([0.0, 0.0, 0.8, 0.0, 0.0, 0.0])


@pytest.mark.parametrize("mode", ["multi", "intention", "trajectory"])
@pytest.mark.parametrize("output", ["velocity", "position"])
def test_output_shapes_in_every_mode(tiny_config, mode, output, seed):
    import dataclasses

    model = MultiTaskPredictor(dataclasses.replace(tiny_config, mode=mode, output=output), 4)
    history = _history()
    out = model(history)
    assert out.trajectory.shape == (2, 3, 3)
    assert out.logits.shape == (2, 4) and out.probs.shape == (2, 4)
    assert out.decoder_states.shape == (2, 3, 8)
    assert torch.allclose(out.probs.sum(-1), torch.ones(2))
    if mode == "intention":  # no decoder: the hold-still prediction
        assert torch.equal(out.trajectory, history[:, -1:, :3].expand(2, 3, 3))
    if mode == "trajectory":  # no classifier: uniform
        assert torch.allclose(out.probs, torch.full((2, 4), 0.25))
    assert ("decoder.weight_hh" in dict(model.named_parameters())) == (mode != "intention")
    assert ("classifier.fc2.weight" in dict(model.named_parameters())) == (mode != "trajectory")


def test_velocity_output_starts_from_the_last_observed_position(tiny_model):
    history = _history()
    with torch.no_grad():
        tiny_model.decoder.out.weight.zero_()  # W^O = 0: no predicted motion
    out = tiny_model(history)
    assert torch.allclose(out.trajectory, history[:, -1:, :3].expand(2, 3, 3))


def test_velocity_trajectory_is_the_integral_of_W_O_times_decoder_states(tiny_model):
    history = _history()
    out = tiny_model(history)
    steps = out.decoder_states @ tiny_model.decoder.out.weight.T * tiny_model.input_std[3:]  # (B, H, 3)
    assert torch.allclose(out.trajectory, history[:, -1:, :3] + steps.cumsum(1), atol=1e-6)


def test_padded_frames_do_not_change_the_prediction(tiny_model):
    history = _history()
    mask = torch.tensor([[False, False, True, True, True], [True] * 5])
    other = history.clone()
    other[0, :2] = 123.0  # garbage in the padding
    a, b = tiny_model(history, mask), tiny_model(other, mask)
    assert torch.allclose(a.trajectory, b.trajectory) and torch.allclose(a.logits, b.logits)
    # and the mask matters: without it, the garbage changes the output
    assert not torch.allclose(tiny_model(other).logits, a.logits)


def test_a_padded_window_equals_its_real_frames_alone_in_outputs_and_gradients(tiny_model):
    """Padding holds h0 and is masked out of attention and pooling: a window padded on its first two
    frames predicts, and trains, as its last three frames would with no padding. The forward skips
    the select on steps where no window is padded (the last three here), which must not change that."""
    history = _history()
    mask = torch.tensor([[False, False, True, True, True], [True] * 5])
    out = tiny_model(history, mask)
    alone = tiny_model(history[:1, 2:])
    assert torch.allclose(out.trajectory[0], alone.trajectory[0], atol=1e-6)
    assert torch.allclose(out.logits[0], alone.logits[0], atol=1e-6)
    weight = tiny_model.encoder.weight_hh
    (g_padded,) = torch.autograd.grad(out.logits[0].sum() + out.trajectory[0].sum(), weight)
    (g_alone,) = torch.autograd.grad(alone.logits[0].sum() + alone.trajectory[0].sum(), weight)
    assert torch.allclose(g_padded, g_alone, atol=1e-6) and g_alone.abs().sum() > 0


def test_a_full_mask_equals_no_mask(tiny_model):
    history = _history()
    full = torch.ones(2, 5, dtype=torch.bool)
    assert torch.allclose(tiny_model(history, full).trajectory, tiny_model(history).trajectory)


@pytest.mark.parametrize("bad, message", [
    (torch.zeros(2, 5, 7), r"history must be \(B, T, F=6\).*got \(2, 5, 7\)"),
    (torch.zeros(5, 6), r"history must be \(B, T, F=6\).*got \(5, 6\)"),
    (torch.zeros(2, 0, 6), r"got \(2, 0, 6\)"),
    (torch.zeros(2, 5, 6, dtype=torch.int64), "history must be torch.float32 like the model's weights; got torch.int64"),
    (torch.zeros(2, 5, 6, dtype=torch.float64), r"history must be torch.float32 .* got torch.float64 \(convert it"),
    ([[0.0] * 6], "history must be a torch.Tensor"),
])
def test_bad_history_is_a_shape_error(tiny_model, bad, message):
    with pytest.raises(ShapeError, match=message):
        tiny_model(bad)


@pytest.mark.parametrize("mask, message", [
    (torch.ones(2, 4, dtype=torch.bool), r"mask must be a bool tensor \(B, T\) = \(2, 5\).*got \(2, 4\)"),
    (torch.ones(2, 5), r"got \(2, 5\) torch.float32"),
])
def test_bad_mask_is_a_shape_error(tiny_model, mask, message):
    with pytest.raises(ShapeError, match=message):
        tiny_model(_history(), mask)


def test_shape_error_is_a_predictor_error_and_a_value_error():
    assert issubclass(ShapeError, PredictorError) and issubclass(ShapeError, ValueError)
    assert PredictorError.exit_code == 2


def test_bad_targets_are_shape_errors(tiny_model):
    out = tiny_model(_history())
    with pytest.raises(ShapeError, match=r"future must be \(B, H, 3\) = \(2, 3, 3\)"):
        tiny_model.loss(out, torch.zeros(2, 4, 3), torch.zeros(2, dtype=torch.int64))
    with pytest.raises(ShapeError, match="labels must be an int64 tensor"):
        tiny_model.loss(out, torch.zeros(2, 3, 3), torch.zeros(2))


def test_num_actions_is_checked(tiny_config):
    for bad in (0, True, 2.0):
        with pytest.raises(ShapeError, match="num_actions must be an integer >= 1"):
            MultiTaskPredictor(tiny_config, bad)


def test_a_one_action_task_has_a_model(tiny_config):
    # a valid task of one action (checked, recorded, streamed) used to be refused here, so aog train failed
    model = MultiTaskPredictor(tiny_config, 1)
    out = model(torch.randn(4, tiny_config.n_history, 6))
    assert out.probs.shape == (4, 1) and torch.allclose(out.probs, torch.ones(4, 1))
    with torch.no_grad():
        terms = model.loss(out, torch.zeros(4, tiny_config.horizon, 3), torch.zeros(4, dtype=torch.int64))
    assert terms.ce.item() == 0.0 and terms.l2.item() > 0.0


@pytest.mark.parametrize("units", ["relative", "cm2"])
def test_multi_task_loss_is_gamma_ce_plus_one_minus_gamma_l2_by_hand(tiny_config, units, seed):
    import dataclasses

    model = MultiTaskPredictor(dataclasses.replace(tiny_config, gamma=0.3, l2_units=units), 4)
    with torch.no_grad():
        model.loss_scale.fill_(0.02)
    history = _history()
    future = history[:, -1:, :3] + torch.randn(2, 3, 3) * 0.01
    labels = torch.tensor([1, 3])
    with torch.no_grad():
        out = model(history)
        terms = model.loss(out, future, labels)
    # by hand: cross-entropy = mean of -log softmax at the label; L2 = mean over windows of mean over steps
    ce = -(math.log(out.probs[0, 1].item()) + math.log(out.probs[1, 3].item())) / 2
    sq = 0.0
    for b in range(2):
        sq += sum(float(((out.trajectory[b, t] - future[b, t]) ** 2).sum()) for t in range(3)) / 3
    sq /= 2  # m^2
    l2 = sq / 0.02 ** 2 if units == "relative" else sq * 1e4
    assert terms.ce.item() == pytest.approx(ce, rel=1e-5)
    assert terms.l2.item() == pytest.approx(l2, rel=1e-5)
    assert terms.total.item() == pytest.approx(0.3 * ce + 0.7 * l2, rel=1e-5)


def test_single_task_losses_are_ce_alone_and_l2_alone(tiny_config, seed):
    import dataclasses

    history, future, labels = _history(), torch.randn(2, 3, 3), torch.tensor([0, 2])
    m_int = MultiTaskPredictor(dataclasses.replace(tiny_config, mode="intention"), 4)
    out = m_int(history)
    assert m_int.loss(out, future, labels).total.item() == pytest.approx(F.cross_entropy(out.logits, labels).item())
    m_traj = MultiTaskPredictor(dataclasses.replace(tiny_config, mode="trajectory"), 4)
    terms = m_traj.loss(m_traj(history), future, labels)
    assert terms.total.item() == pytest.approx(terms.l2.item())


def test_fit_normalisation_ignores_padding(tiny_model):
    history = _history(B=3)
    mask = torch.ones(3, 5, dtype=torch.bool)
    mask[0, :2] = False
    history[0, :2] = 1000.0
    future = history[:, -1:, :3] + 0.01
    tiny_model.fit_normalisation(history, future, mask)
    real = history[mask]
    assert torch.allclose(tiny_model.input_mean, real.mean(0))
    assert torch.allclose(tiny_model.input_std, real.std(0))
    assert tiny_model.loss_scale.item() == pytest.approx(math.sqrt(3 * 0.01 ** 2), rel=1e-4)


@pytest.mark.parametrize("mode", ["multi", "intention", "trajectory"])
def test_a_tiny_model_overfits_a_tiny_dataset(tiny_config, mode, seed):
    import dataclasses

    model = MultiTaskPredictor(dataclasses.replace(tiny_config, mode=mode, hidden=16), 4)
    gen = torch.Generator().manual_seed(0)
    history = torch.zeros(8, 5, 6)
    future = torch.zeros(8, 3, 3)
    for i in range(8):  # eight straight motions in different directions, label = direction class
        direction = torch.tensor([math.cos(i * 0.8), math.sin(i * 0.8), 0.3]) * 0.01
        start = torch.randn(3, generator=gen) * 0.02
        pos = start + direction * torch.arange(8).unsqueeze(1)  # (8, 3)
        history[i, :, :3] = pos[:5]
        history[i, 1:, 3:] = pos[1:5] - pos[:4]
        future[i] = pos[5:]
    labels = torch.arange(8) % 4
    model.fit_normalisation(history, future)
    opt = torch.optim.Adam(model.parameters(), lr=0.01)
    first = None
    for _ in range(150):  # seeds 0-2 reach 18x to 10000x within 150 steps
        terms = model.loss(model(history), future, labels)
        first = terms.total.item() if first is None else first
        opt.zero_grad()
        terms.total.backward()
        opt.step()
    assert terms.total.item() < first / 10, (first, terms.total.item())


def test_misuse_gives_the_project_errors_not_torchs(tiny_model):
    history = _history(B=2)
    out = tiny_model(history)
    future = history[:, -3:, :3]
    for labels in (torch.tensor([0, 4]), torch.tensor([-1, 0])):  # 4 actions: 0..3
        with pytest.raises(ShapeError, match=r"labels must be class indices in 0\.\.3"):
            tiny_model.loss(out, future, labels)
    for bad in (history[:, -3:, :2], history[:1, -3:, :3]):  # 2 coordinates; one future for two windows
        with pytest.raises(ShapeError, match=r"future must be \(N, H, 3\) = \(2, H, 3\)"):
            tiny_model.fit_normalisation(history, bad)
    with pytest.raises(ShapeError, match="the normalisation needs at least 2 real frames in the windows; got 0"):
        tiny_model.fit_normalisation(history, future, torch.zeros(2, 5, dtype=torch.bool))
    with pytest.raises(ShapeError, match=r"got torch.int64 \(convert it with history.to\(torch.float32\)\)$"):
        tiny_model(history.long())


def test_the_model_vmaps_over_batches_of_masked_windows(tiny_model):
    """The class promises vmap: the encoder's select skip must not read a batched mask's data."""
    from torch.func import functional_call, vmap

    history = torch.stack([_history(), _history()])  # (2, B, T, 6)
    mask = torch.ones(2, 2, 5, dtype=torch.bool)
    mask[0, 0, :2] = False
    params = dict(tiny_model.named_parameters())
    buffers = dict(tiny_model.named_buffers())
    logits = vmap(lambda h, m: functional_call(tiny_model, (params, buffers), (h,), {"mask": m}).logits)(history, mask)
    for i in range(2):
        assert torch.allclose(logits[i], tiny_model(history[i], mask[i]).logits, atol=1e-6)
