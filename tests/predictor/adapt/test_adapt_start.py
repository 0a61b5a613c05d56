"""A person's adapted weights: saved after a stream, refused when they do not fit, and started from."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from predictor.adapt import AdaptorError, RlsAdaptor, make_adaptor
from predictor.adapt.base import MAX_REACH_M
from predictor.errors import ModelFileError
from predictor.io import _header_digest, load_adaptation, save_adaptation

from .conftest import card_model_on_disk, random_window

torch = pytest.importorskip("torch")


@pytest.fixture
def saved(tmp_path):
    """A tiny card-task model on disk and its header as load_model gives it."""
    return card_model_on_disk(tmp_path / "m.pt", hidden=8)


def _adapted(model, steps: int = 20, method: str = "nrls", **options):
    """An adaptor after ``steps`` updates on random windows whose futures run away from the prediction."""
    adaptor = make_adaptor(method, model, intention="trained", **options)
    rng = np.random.default_rng(1)
    for _ in range(steps):
        hist, fut = random_window(rng, T=6, H=3, dtype=np.float32)
        assert adaptor.update(hist, fut[:2] + 0.05)
    return adaptor


def test_started_weights_predict_like_the_adaptor_they_were_saved_from(saved, tmp_path):
    model, header = saved
    before = copy.deepcopy(model.state_dict())
    adaptor = _adapted(model, block="tensor")
    save_adaptation(tmp_path / "person.pt", adaptor, header, which="last", source="test")
    weights, meta = load_adaptation(tmp_path / "person.pt", header)
    assert set(weights) == {"encoder.weight_hh"} and meta["updates"] == 20 and meta["source"] == "test"
    assert meta["weights"] == "last"
    assert meta["model_digest"] == header["tensor_digest"] and meta["adaptor"]["method"] == "nrls"
    hist, _ = random_window(np.random.default_rng(5), T=6, H=3, dtype=np.float32)
    for method in ("none", "nrls"):
        started = make_adaptor(method, model, intention="trained", start=weights)
        traj, probs = started.predict_window(hist)
        want_traj, _ = adaptor.predict_window(hist)
        np.testing.assert_allclose(traj, want_traj, rtol=0, atol=1e-6)
        trained_traj, trained_probs = make_adaptor("none", model).predict_window(hist)
        np.testing.assert_allclose(probs, trained_probs, rtol=0, atol=1e-7)  # the intention stays the trained one
        assert np.abs(traj - trained_traj).max() > 1e-4  # and the trajectory is not the trained one
        assert started.describe()["started_from"] == ["encoder.weight_hh"]
    for name, value in model.state_dict().items():  # the caller's model is never changed
        assert torch.equal(value, before[name]), name


def test_reset_comes_back_to_the_started_weights_and_adaptation_goes_on_from_them(saved):
    model, _ = saved
    person = _adapted(model, steps=10)
    weights = {"encoder.weight_hh": person.model.encoder.weight_hh.detach().clone()}
    started = _adapted(model, steps=0, start=weights)
    assert torch.equal(started.model.encoder.weight_hh, weights["encoder.weight_hh"])
    hist, fut = random_window(np.random.default_rng(2), T=6, H=3, dtype=np.float32)
    assert started.update(hist, fut[:2] + 0.05)
    assert not torch.equal(started.model.encoder.weight_hh, weights["encoder.weight_hh"])
    started.reset()
    assert torch.equal(started.model.encoder.weight_hh, weights["encoder.weight_hh"]) and started.updates == 0


@pytest.mark.parametrize("weights, message", [
    ({"encoder.weight_xx": torch.zeros(3)}, "weights hold 'encoder.weight_xx', which this model lacks"),
    ({"encoder.weight_hh": torch.zeros(3, 3)}, r"must have this model's shape \(24, 8\); got \(3, 3\)"),
    ({"encoder.weight_hh": torch.full((24, 8), float("nan"))}, "holds NaN or inf"),
    ({}, "start_from takes the adapted weights"),
])
def test_weights_that_do_not_fit_the_model_are_refused(saved, weights, message):
    model, _ = saved
    with pytest.raises(AdaptorError, match=message):
        make_adaptor("nrls", model, block="tensor", start=weights)


def test_adapted_weights_files_are_refused_by_name(saved, tmp_path):
    model, header = saved
    adaptor = _adapted(model, steps=3, block="tensor")
    path = tmp_path / "person.pt"
    save_adaptation(path, adaptor, header)
    other = dict(header, tensor_digest="sha256:" + "0" * 64, task="other")
    with pytest.raises(ModelFileError, match=r"person.pt: error: these weights were adapted from another model "
                                             r"\(task 'card_making'.*than m.pt \(task 'other'"):
        load_adaptation(path, other, "m.pt")
    with pytest.raises(ModelFileError, match=r"m.pt: error: not a file of adapted weights \(format "
                                             r"'aog-hrc-predictor'.*it is a predictor model \(give it to --model\)"):
        load_adaptation(tmp_path / "m.pt", header)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ModelFileError, match="cut.pt: error: not a readable file of adapted weights; it may be "
                                             "truncated"):
        load_adaptation(cut, header)
    with pytest.raises(ModelFileError, match="no such weights file"):
        load_adaptation(tmp_path / "missing.pt", header)
    tensors, meta = load_adaptation(path, header)
    tensors["encoder.weight_hh"] += 1.0  # one weight edited: the digest no longer matches
    meta.pop("state"), meta.pop("state_digest")  # (written without the state section)
    meta["header_digest"] = _header_digest(meta)
    torch.save({"header": json.dumps(meta), "tensors": tensors}, tmp_path / "edited.pt")
    with pytest.raises(ModelFileError, match="edited.pt: error: the weights do not match the digest"):
        load_adaptation(tmp_path / "edited.pt", header)


def test_an_adaptor_that_changes_nothing_has_nothing_to_save(saved, tmp_path):
    model, header = saved
    with pytest.raises(ModelFileError, match="none adapts no weight: there is nothing to save"):
        save_adaptation(tmp_path / "x.pt", make_adaptor("none", model), header)
    assert not (tmp_path / "x.pt").exists()
    with pytest.raises(ModelFileError, match="lacks graph_hash, tensor_digest"):
        save_adaptation(tmp_path / "x.pt", _adapted(model, steps=1, block="tensor"), {"task": "card_making"})


@pytest.mark.parametrize("method, options", [("nrls", {"block": "neuron"}), ("rls", {}), ("adam", {})])
def test_the_saved_weights_are_by_default_their_mean_over_the_updates(saved, tmp_path, method, options):
    model, header = saved
    adaptor = make_adaptor(method, model, **options)
    name = adaptor.names[0]
    rng = np.random.default_rng(4)
    after = []  # the weights after each accepted update, by hand
    for _ in range(12):
        hist, fut = random_window(rng, T=6, H=3, dtype=np.float32)
        if adaptor.update(hist, fut[:2] + 0.05):
            after.append(dict(adaptor.model.named_parameters())[name].detach().double().clone())
    assert len(after) == adaptor.updates == 12
    save_adaptation(tmp_path / "p.pt", adaptor, header)
    weights, meta = load_adaptation(tmp_path / "p.pt", header)
    assert meta["weights"] == "average" and set(weights) == {name}
    np.testing.assert_allclose(weights[name].double().numpy(), torch.stack(after).mean(0).numpy(), rtol=0, atol=1e-6)
    assert not torch.equal(weights[name], dict(adaptor.model.named_parameters())[name].detach())  # not the last
    adaptor.reset()  # the mean starts again: before an update it is the starting weights
    assert torch.equal(adaptor.averaged()[name], dict(model.named_parameters())[name].detach())
    with pytest.raises(ModelFileError, match="which must be 'average' or 'last'; got 'best'"):
        save_adaptation(tmp_path / "q.pt", adaptor, header, which="best")


def test_a_start_after_updates_is_a_fresh_start(saved):
    model, _ = saved
    adaptor = _adapted(model, steps=5, block="tensor")
    weights = {"encoder.weight_hh": torch.zeros(24, 8)}
    adaptor.start_from(weights)
    assert adaptor.updates == 0 and torch.equal(adaptor.averaged()["encoder.weight_hh"], weights["encoder.weight_hh"])
    none = make_adaptor("none", model, intention="adapted", start=weights)  # its intention is now the person's
    assert none.describe()["intention"] == "adapted"
    assert make_adaptor("none", model).describe()["intention"] == "trained"


def test_extra_header_fields_may_not_replace_the_files_own(saved, tmp_path):
    model, header = saved
    with pytest.raises(ModelFileError, match="extra fields may not replace its own: format, updates"):
        save_adaptation(tmp_path / "p.pt", _adapted(model, steps=1, block="tensor"), header, format="x", updates=3)
    assert not (tmp_path / "p.pt").exists()


def _window(seed, model):
    cfg = model.config
    return random_window(np.random.default_rng(seed), T=cfg.n_history, H=cfg.horizon, dtype=np.float32)


def _weights(model, scale=0.3, seed=0):
    g = torch.Generator().manual_seed(seed)
    w = model.encoder.weight_hh.detach()
    return {"encoder.weight_hh": w + scale * torch.randn(w.shape, generator=g)}


def test_weights_started_from_are_changed_and_kept_in_the_mean(tiny_predictor):
    """``changed`` is the adapted weights and those start_from set; averaged() holds both.
    Kills: the started names left out of ``changed`` (save_adaptation would drop the person's
    weights, or find nothing to save for a started NoAdaptor)."""
    weights = _weights(tiny_predictor)
    ad = make_adaptor("rls", tiny_predictor, start=weights)  # adapts decoder.out.weight only
    assert ad.changed == {"decoder.out.weight", "encoder.weight_hh"}
    hist, fut = _window(1, tiny_predictor)
    assert ad.update(hist, fut[:2] + 0.05)
    avg = ad.averaged()
    assert set(avg) == {"decoder.out.weight", "encoder.weight_hh"}
    assert torch.equal(avg["encoder.weight_hh"], weights["encoder.weight_hh"])
    assert make_adaptor("none", tiny_predictor, start=weights).changed == {"encoder.weight_hh"}


def test_a_no_adaptor_started_after_a_prediction_predicts_with_the_started_weights(tiny_predictor):
    """Kills: start_from on the caller's model (NoAdaptor) keeping the NumPy mirror of the trained model."""
    weights = _weights(tiny_predictor)
    hist, _ = _window(2, tiny_predictor)
    late = make_adaptor("none", tiny_predictor)
    trained, _ = late.predict_window(hist)
    late.start_from(weights)
    got, _ = late.predict_window(hist)
    want, _ = make_adaptor("none", tiny_predictor, start=weights).predict_window(hist)
    assert np.abs(want - trained).max() > 1e-4
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-7)


@pytest.mark.parametrize("method", ["rls", "sgd", "nrls"])
def test_reset_starts_the_mean_and_the_counters_again(tiny_predictor, method):
    """After reset() and one update the mean is that update's weights; skipped is zeroed too.
    Kills: reset keeping the running sums, or the skipped count."""
    ad = make_adaptor(method, tiny_predictor)
    name = ad.names[0]
    for seed in range(3):
        hist, fut = _window(seed, tiny_predictor)
        assert ad.update(hist, fut[:2] + 0.05)
    hist, fut = _window(9, tiny_predictor)
    assert ad.update(hist, fut[:2] + 1e3) is False and ad.skipped == 1  # out of reach
    ad.reset()
    assert ad.skipped == 0 and ad.updates == 0
    hist, fut = _window(5, tiny_predictor)
    assert ad.update(hist, fut[:2] + 0.05)
    current = dict(ad.model.named_parameters())[name].detach()
    torch.testing.assert_close(ad.averaged()[name], current, rtol=0, atol=1e-7)


def test_a_position_exactly_at_max_reach_is_not_beyond_it(tiny_predictor):
    """"More than MAX_REACH_M" is out of reach; exactly 10 m is not. Kills: > made >=."""
    ad = RlsAdaptor(tiny_predictor)
    hist, fut = _window(3, tiny_predictor)
    hist = hist.clone()
    fut = fut.clone()
    fut[0, 0] = MAX_REACH_M
    hist[-1, 0] = -MAX_REACH_M
    assert ad.update(hist, fut[:2]) is True and ad.skipped == 0
