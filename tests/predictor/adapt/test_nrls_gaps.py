"""NRLS-PAA's bookkeeping: symmetrisation schedules, commit counters, resumed counters, size boundaries, defaults."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from predictor.adapt import NrlsAdaptor
from predictor.adapt import nrls as nrls_module

from .conftest import TinyNet
from .test_adapt_nrls import NAMES, _samples


def _asym(P):
    return float((P - P.T).abs().max())


def test_tiled_diagonal_is_symmetrised_on_the_16th_update_not_before(tiny_net, monkeypatch):
    monkeypatch.setattr(nrls_module, "TILED_ABOVE", 16)
    ad = NrlsAdaptor(tiny_net, params=NAMES, tile=16, dtype="float32", symmetrize=16)
    for i, j, B in ad.parts[0].tiles:
        if i == j:
            B[0, 1] += 1e-4
    samples = _samples(17, 2, seed=6)
    assert ad.update(*samples[0])
    assert _asym(ad.covariance()) > 5e-5  # the injected asymmetry is still there after one update
    for X, Y in samples[1:]:
        assert ad.update(X, Y)
    # the 16th update's symmetrisation ran in the 17th's pass, on the stored tiles themselves
    assert ad.parts[0].due is False
    for i, j, B in ad.parts[0].tiles:
        if i == j:
            assert _asym(B) <= 1e-6 * float(B.abs().max())


@pytest.mark.parametrize("block, tiled", [("neuron", False), ("dense", True)])
def test_every_part_counts_its_commits(tiny_net, monkeypatch, block, tiled):
    if tiled:
        monkeypatch.setattr(nrls_module, "TILED_ABOVE", 16)
    ad = NrlsAdaptor(tiny_net, params=NAMES, block=block, tile=16)
    assert isinstance(ad.parts[0], nrls_module._TiledBlock if tiled else nrls_module._BatchedBlocks)
    for X, Y in _samples(5, 2):
        assert ad.update(X, Y)
    assert [p.commits for p in ad.parts] == [5] * len(ad.parts)


def test_resume_restores_every_counter(tiny_net, monkeypatch):
    monkeypatch.setattr(nrls_module, "TILED_ABOVE", 16)
    options = {"params": NAMES, "tile": 16, "forgetting_factor": 0.9, "variance_bound": 1.0}
    ad = NrlsAdaptor(tiny_net, **options)
    for X, Y in _samples(32, 2):
        ad.update(X, Y)
    state = ad.state()  # flushes the 32nd update: its symmetrisation is due at the next pass
    assert state.counters["unforgetting"] > 0 and state.counters["commits0"] == 32 and state.counters["due0"] == 1
    other = NrlsAdaptor(tiny_net, **options)
    other.resume(state)
    assert other.state().counters == state.counters


@pytest.mark.parametrize("symmetrize, asymmetric_after", [(3, [True, True, False]), (True, [False, False, False]),
                                                          (False, [True, True, True])])
def test_symmetrize_option_sets_the_schedule(tiny_net, symmetrize, asymmetric_after):
    # P - Z Z^T keeps a symmetric P bitwise symmetric: only an injected asymmetry shows when symmetrising ran
    ad = NrlsAdaptor(tiny_net, params=NAMES, symmetrize=symmetrize)
    ad.parts[0].P[0, 0, 1] += 1e-7
    for (X, Y), want in zip(_samples(3, 2), asymmetric_after):
        assert ad.update(X, Y)
        assert (_asym(ad.covariance()) > 0) == want


def test_size_boundaries_are_inclusive(tiny_net, monkeypatch):
    # n = 60: a dense P of exactly TILED_ABOVE parameters and 3600 entries, at every limit
    monkeypatch.setattr(nrls_module, "FLOAT64_MAX_ENTRIES", 3600)
    monkeypatch.setattr(nrls_module, "SYMMETRIZE_EVERY_STEP_MAX", 3600)
    monkeypatch.setattr(nrls_module, "TILED_ABOVE", 60)
    ad = NrlsAdaptor(tiny_net, params=NAMES)
    assert ad.n == 60
    assert isinstance(ad.parts[0], nrls_module._BatchedBlocks)
    assert ad.parts[0].dtype == torch.float64
    assert ad._symmetrize_every(ad.parts[0]) == 1


def test_a_single_large_tile_is_float32_under_auto(tiny_predictor, monkeypatch):
    # W_hh of 8 units: 192 weights in one 192 x 192 diagonal tile, 36864 entries > FLOAT64_MAX_ENTRIES
    monkeypatch.setattr(nrls_module, "TILED_ABOVE", 16)
    ad = NrlsAdaptor(tiny_predictor, tile=256)
    assert isinstance(ad.parts[0], nrls_module._TiledBlock) and len(ad.parts[0].tiles) == 1
    assert ad.parts[0].dtype == torch.float32


def test_defaults_are_the_papers_with_the_variance_bound():
    assert nrls_module.DEFAULTS == {"p0": 0.01, "forgetting_factor": 0.999, "measurement_noise": 0.95,
                                    "epsilon": 0.0, "variance_bound": 1.0}
    ad = NrlsAdaptor(TinyNet(), params=NAMES)
    assert (ad.p0, ad.forgetting_factor, ad.measurement_noise, ad.epsilon, ad.variance_bound) == (
        0.01, 0.999, 0.95, 0.0, 1.0)
