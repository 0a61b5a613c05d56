"""Carrying on from where a stream left an adaptor: Adaptor.state / resume, and through a file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from predictor.adapt import AdaptorError, StateLayoutError, make_adaptor
from predictor.errors import ModelFileError
from predictor.io import (
    _header_digest,
    load_adaptation,
    load_adaptor_state,
    save_adaptation,
    tensor_digest,
)

from .conftest import card_model_on_disk, random_window

torch = pytest.importorskip("torch")

# (method, options): every adaptor with a state, and NRLS-PAA's three kinds of covariance part
CASES = [
    ("nrls", {"block": "neuron"}),  # batched blocks, float32
    ("nrls", {"block": "dense", "params": "decoder.out.weight"}),  # one small float64 block
    ("nrls", {"block": "dense", "params": "encoder.weight_hh", "tile": 100}),  # 3072 weights: the tiled triangle
    ("rls", {}),
    ("sgd", {}),
    ("adam", {}),
]


@pytest.fixture
def saved(tmp_path):
    """A tiny card-task model on disk (W_hh of 32 units: 3072 weights) and its header."""
    return card_model_on_disk(tmp_path / "m.pt", hidden=32)


def _windows(seed: int, count: int):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        hist, fut = random_window(rng, T=6, H=3, dtype=np.float32)
        out.append((hist, fut[:2] + 0.03))  # a future that runs away from the prediction
    return out


def _go(adaptor, windows):
    """Update on each window; the trajectories predicted before each update."""
    seen = []
    for hist, fut in windows:
        seen.append(adaptor.predict_window(hist)[0])
        assert adaptor.update(hist, fut)
    return np.array(seen)


@pytest.mark.parametrize("method, options", CASES)
def test_a_resumed_stream_goes_on_as_the_stream_it_was_left_by(saved, tmp_path, method, options):
    model, header = saved
    first, second = _windows(1, 16), _windows(2, 12)  # 16: the large parts' symmetrisation falls due at the save
    whole = make_adaptor(method, model, **options)
    _go(whole, first)
    want = _go(whole, second)

    left = make_adaptor(method, model, **options)
    _go(left, first)
    save_adaptation(tmp_path / "p.pt", left, header)
    state = load_adaptor_state(tmp_path / "p.pt", header)
    weights, meta = load_adaptation(tmp_path / "p.pt", header)
    assert set(weights) == set(left.names) and meta["state"]["layout"]["method"] == method  # the mean, as before
    resumed = make_adaptor(method, model, **options, resume=state)
    got = _go(resumed, second)
    np.testing.assert_array_equal(got, want)  # the same operations in the same order: exactly
    assert resumed.updates == 12 and whole.updates == 28  # this stream's updates are counted from 0
    for name, mean in whole.averaged().items():  # the mean spans both streams
        torch.testing.assert_close(resumed.averaged()[name], mean, rtol=0, atol=1e-7)
    fresh = make_adaptor(method, model, **options, start=weights)  # the mean weights with a fresh state differ
    assert np.abs(_go(fresh, second) - want).max() > 1e-5


def test_the_state_is_a_copy_and_reset_comes_back_to_its_weights_with_a_fresh_state(saved):
    model, _ = saved
    first = _windows(1, 6)
    left = make_adaptor("nrls", model, block="neuron")
    _go(left, first)
    state = left.state()
    before = state.tensors["P0"].clone()
    _go(left, _windows(3, 3))  # the adaptor goes on: the state taken before does not move
    assert torch.equal(state.tensors["P0"], before)
    resumed = make_adaptor("nrls", model, block="neuron", resume=state)
    assert not torch.equal(resumed.parts[0].P, torch.eye(before.shape[-1]).expand_as(before) * resumed.p0)
    resumed.reset()
    torch.testing.assert_close(resumed.parts[0].P, torch.eye(before.shape[-1]).expand_as(before) * resumed.p0)
    weight = dict(resumed.model.named_parameters())["encoder.weight_hh"]
    assert torch.equal(weight, state.weights["encoder.weight_hh"])


@pytest.mark.parametrize("method, options, message", [
    ("nrls", {"block": "tensor"}, r"block 'neuron' \(this adaptor: 'tensor'\)"),
    ("nrls", {"block": "neuron", "params": "encoder.weight_ih"}, r"params \['encoder.weight_hh'\]"),
    ("adam", {}, r"another adaptor, method 'nrls' \(this adaptor: 'adam'\): a state"),
])
def test_a_state_of_another_layout_is_refused(saved, method, options, message):
    model, _ = saved
    left = make_adaptor("nrls", model, block="neuron")
    _go(left, _windows(1, 3))
    with pytest.raises(StateLayoutError, match=message):  # the kind aog progress falls back from
        make_adaptor(method, model, **options, resume=left.state())
    with pytest.raises(AdaptorError, match="none adapts nothing, so it has no state to carry on from"):
        make_adaptor("none", model, resume=left.state())
    with pytest.raises(AdaptorError, match="not both"):
        make_adaptor("nrls", model, block="neuron", resume=left.state(), start=left.averaged())


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.tensors.update(P0=s.tensors["P0"][:-1]), "'P0' does not fit"),
    (lambda s: s.tensors["P0"].view(-1)[0].fill_(float("nan")), "'P0' holds NaN"),
    (lambda s: s.tensors.pop("P0"), "'P0' does not fit"),
    (lambda s: s.counters.pop("trace"), "counters"),
    (lambda s: s.counters.update(trace=float("inf")), "counters"),
    (lambda s: s.sums.clear(), "summed updates"),
    (lambda s: s.weights.update({"encoder.weight_hh": torch.zeros(2, 2)}), "shape"),
    (lambda s: s.weights.clear(), r"lacks the adapted weight\(s\) encoder.weight_hh"),  # P with trained weights
    (lambda s: s.counters.update(unforgetting=2.5), "counters"),  # a count
    (lambda s: s.counters.update(trace=-1.0), "counters"),
])
def test_a_state_that_does_not_fit_is_refused(saved, edit, message):
    model, _ = saved
    left = make_adaptor("nrls", model, block="neuron")
    _go(left, _windows(1, 3))
    state = left.state()
    edit(state)
    with pytest.raises(AdaptorError, match=message):
        make_adaptor("nrls", model, block="neuron", resume=state)
    target = make_adaptor("nrls", model, block="neuron")
    _go(target, _windows(4, 2))
    before = target.state()
    with pytest.raises(AdaptorError, match=message):
        target.resume(state)
    after = target.state()  # a refused state changes nothing
    for name, weight in before.weights.items():
        assert torch.equal(after.weights[name], weight)
    assert torch.equal(after.tensors["P0"], before.tensors["P0"]) and after.counters == before.counters


def test_the_files_state_is_checked_and_optional(saved, tmp_path):
    model, header = saved
    left = make_adaptor("nrls", model, block="neuron")
    _go(left, _windows(1, 3))
    path = tmp_path / "p.pt"
    save_adaptation(path, left, header, state=False)
    assert load_adaptor_state(path, header) is None and load_adaptation(path, header)[0]
    save_adaptation(path, left, header)
    blob = torch.load(path, weights_only=True)
    blob["state"]["own P0"] += 1.0  # the covariance edited: its digest no longer matches
    torch.save(blob, tmp_path / "edited.pt")
    for load in (load_adaptor_state, load_adaptation):
        with pytest.raises(ModelFileError, match="edited.pt: error: the weights do not match the digest"):
            load(tmp_path / "edited.pt", header)
    blob = torch.load(path, weights_only=True)
    del blob["state"]  # the section dropped, the header still naming its digest
    torch.save(blob, tmp_path / "dropped.pt")
    for load in (load_adaptor_state, load_adaptation):
        with pytest.raises(ModelFileError, match="dropped.pt: error: the header and the file disagree on whether it "
                                                 "holds an adaptor state"):
            load(tmp_path / "dropped.pt", header)
    other = dict(header, tensor_digest="sha256:" + "0" * 64)
    with pytest.raises(ModelFileError, match="adapted from another model"):
        load_adaptor_state(path, other)
    blob = torch.load(path, weights_only=True)
    meta = json.loads(blob["header"])
    blob["state"]["odd thing"] = blob["state"].pop("own P0")
    meta["state_digest"] = tensor_digest(blob["state"])
    meta["header_digest"] = _header_digest(meta)
    blob["header"] = json.dumps(meta)
    torch.save(blob, tmp_path / "odd.pt")
    with pytest.raises(ModelFileError, match="odd.pt: error: the state section holds 'odd thing'"):
        load_adaptor_state(tmp_path / "odd.pt", header)
