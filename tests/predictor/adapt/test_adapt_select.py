"""Parameter selection by name pattern, block partitions, and the vectorised network Jacobian."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from predictor.adapt import AdaptorError, TrajectoryJacobian, parameter_blocks, select_parameters
from predictor.adapt.base import make_adaptor, trajectory_parameters


def test_select_by_patterns(tiny_predictor):
    assert select_parameters(tiny_predictor) == ["encoder.weight_hh"]
    assert select_parameters(tiny_predictor, "encoder.*weight_hh*") == ["encoder.weight_hh"]
    assert select_parameters(tiny_predictor, "*.weight_hh") == ["encoder.weight_hh", "decoder.weight_hh"]
    # model order, duplicates dropped, list or comma-separated string
    assert select_parameters(tiny_predictor, "decoder.out.weight, encoder.bias_*,decoder.out.*") == [
        "encoder.bias_ih", "encoder.bias_hh", "decoder.out.weight"]
    assert select_parameters(tiny_predictor, ["decoder.out.weight"]) == ["decoder.out.weight"]


def test_select_refuses_unknown_and_empty(tiny_predictor):
    with pytest.raises(AdaptorError, match=r"parameter pattern 'Encoder.weight_hh' matches none of the model's "
                                           r"parameters; they are: encoder.weight_ih, encoder.weight_hh"):
        select_parameters(tiny_predictor, "Encoder.weight_hh")
    with pytest.raises(AdaptorError, match="params must name at least one parameter pattern"):
        select_parameters(tiny_predictor, " , ")
    with pytest.raises(AdaptorError, match="params must be a pattern string or a list of patterns"):
        select_parameters(tiny_predictor, 3)


def test_weights_off_the_trajectory_path_are_dropped_or_refused(tiny_predictor, tiny_config):
    on_path = ["encoder.weight_ih", "encoder.weight_hh", "encoder.bias_ih", "encoder.bias_hh", "attention.weight",
               "decoder.weight_ih", "decoder.weight_hh", "decoder.bias_ih", "decoder.bias_hh", "decoder.out.weight"]
    every = select_parameters(tiny_predictor, "*")
    assert set(every) - set(on_path) == {"pool_encoder.query", "pool_decoder.query", "classifier.fc1.weight",
                                         "classifier.fc1.bias", "classifier.fc2.weight", "classifier.fc2.bias"}
    assert trajectory_parameters(tiny_predictor, every) == on_path  # "*": every weight that matters
    for method in ("nrls", "sgd", "adam"):
        assert make_adaptor(method, tiny_predictor, params="*").names == on_path
        with pytest.raises(AdaptorError, match=r"the predicted trajectory does not depend on pool_encoder.query, "
                                               r"classifier.fc1.weight: adaptation fits the trajectory error"):
            make_adaptor(method, tiny_predictor, params="classifier.fc1.weight,pool_encoder.query")
    from predictor.model import MultiTaskPredictor

    intention_only = MultiTaskPredictor(dataclasses.replace(tiny_config, mode="intention"), 4).eval()
    with pytest.raises(AdaptorError, match=r"an intention-only model \(mode 'intention'\) predicts no trajectory, "
                                           r".*stream it without adaptation \(adapt 'none'\)"):
        make_adaptor("nrls", intention_only)


def _spans(blocks):
    """Contiguous blocks as (start, size); fails on a non-contiguous one."""
    out = []
    for b in blocks:
        assert (b == b[0] + np.arange(b.size)).all()
        out.append((int(b[0]), int(b.size)))
    return out


def test_blocks_of_each_layout():
    shapes = [("encoder.weight_hh", (6, 2)), ("decoder.out.weight", (3, 2)), ("encoder.bias_hh", (6,))]
    assert _spans(parameter_blocks(shapes, "dense")) == [(0, 24)]
    assert _spans(parameter_blocks(shapes, "tensor")) == [(0, 12), (12, 6), (18, 6)]
    assert _spans(parameter_blocks(shapes, "neuron")) == [(0, 2), (2, 2), (4, 2), (6, 2), (8, 2), (10, 2),
                                                          (12, 2), (14, 2), (16, 2)] + [(18 + i, 1) for i in range(6)]
    # gates: the r, z, n thirds of GRU parameters; the output layer is one block
    assert _spans(parameter_blocks(shapes, "gate")) == [(0, 4), (4, 4), (8, 4), (12, 6), (18, 2), (20, 2), (22, 2)]
    # units: rows j, D + j, 2D + j of a GRU parameter (D = 2 here); the output layer by rows
    units = [b.tolist() for b in parameter_blocks(shapes, "unit")]
    assert units == [[0, 1, 4, 5, 8, 9], [2, 3, 6, 7, 10, 11], [12, 13], [14, 15], [16, 17],
                     [18, 20, 22], [19, 21, 23]]
    for block in ("dense", "tensor", "neuron", "unit", "gate"):  # a partition of 0..n-1
        assert sorted(np.concatenate(parameter_blocks(shapes, block)).tolist()) == list(range(24))
    with pytest.raises(AdaptorError, match="block must be one of dense, tensor, neuron, unit, gate; got 'row'"):
        parameter_blocks(shapes, "row")


def test_the_papers_layer_sizes():
    from predictor.config import PredictorConfig
    from predictor.model import MultiTaskPredictor

    model = MultiTaskPredictor(PredictorConfig(), 12)
    jac_hh = TrajectoryJacobian(model, select_parameters(model, "encoder.weight_hh"), 100.0)
    jac_out = TrajectoryJacobian(model, select_parameters(model, "decoder.out.weight"), 100.0)
    assert (jac_hh.n, jac_out.n) == (12288, 192)
    assert len(parameter_blocks(jac_hh.shapes, "neuron")) == 192
    assert len(parameter_blocks(jac_hh.shapes, "gate")) == 3
    assert [b.size for b in parameter_blocks(jac_hh.shapes, "unit")] == [192] * 64


@pytest.mark.parametrize("backend", ["func", "numpy"])
@pytest.mark.parametrize("names", [["encoder.weight_hh"], ["decoder.out.weight", "encoder.bias_ih"]])
@pytest.mark.parametrize("masked", [False, True])
def test_jacobian_matches_one_backward_pass_per_row(tiny_predictor, names, masked, backend):
    # both passes (vmapped torch.func on the k-step view, the NumPy reverse pass) equal 3k plain backward passes
    k = 2
    gen = torch.Generator().manual_seed(0)
    x = torch.cumsum(0.01 * torch.randn(1, 6, 6, generator=gen), dim=1)
    mask = torch.tensor([[False, False, True, True, True, True]]) if masked else None
    jac = TrajectoryJacobian(tiny_predictor, names, 100.0, backend=backend)
    assert jac.backend == backend
    H, y_hat = jac(x, mask, k)
    assert jac.view(k) is not tiny_predictor  # the cheaper k-step view was accepted
    params = dict(tiny_predictor.named_parameters())
    for p in params.values():
        p.requires_grad_(True)
    out = tiny_predictor(x, mask=mask).trajectory[0, :k].reshape(-1) * 100
    rows = [torch.cat([g.reshape(-1) for g in torch.autograd.grad(out[i], [params[n] for n in names],
                                                                   retain_graph=True)]) for i in range(3 * k)]
    assert torch.allclose(y_hat, out.detach(), rtol=1e-6, atol=1e-6)
    assert torch.allclose(H, torch.stack(rows), rtol=1e-5, atol=1e-6)


def test_make_adaptor_by_name(tiny_predictor):
    assert make_adaptor("nrls", tiny_predictor, block="gate").block == "gate"
    assert make_adaptor("none", tiny_predictor).is_static
    for name in ("rls", "sgd", "adam"):
        assert make_adaptor(name, tiny_predictor).name == name


def test_compiled_jacobian_falls_back_to_eager(tiny_predictor, monkeypatch):
    # when torch.compile cannot build the pass (here: it raises on the first call), the eager pass is used
    def broken_compile(fn, **kwargs):
        def call(*args):
            raise RuntimeError("no C++ compiler")
        return call

    monkeypatch.setattr(torch, "compile", broken_compile)
    x = torch.cumsum(0.01 * torch.randn(1, 6, 6, generator=torch.Generator().manual_seed(1)), dim=1)
    eager = TrajectoryJacobian(tiny_predictor, ["encoder.weight_hh"], 100.0, backend="func")
    compiled = TrajectoryJacobian(tiny_predictor, ["encoder.weight_hh"], 100.0, compile=True)
    with pytest.warns(RuntimeWarning, match="torch.compile of the Jacobian failed .*no C\\+\\+ compiler"):
        H, y = compiled(x, None, 2)
    H0, y0 = eager(x, None, 2)
    assert torch.equal(H, H0) and torch.equal(y, y0)
    H2, _ = compiled(x, None, 2)  # later calls go straight to the eager pass, without a warning
    assert torch.equal(H2, H0)


def test_a_gru_named_parameter_not_divisible_by_3_is_an_ordinary_one():
    """The docstring: a GRU parameter is one whose first size is divisible by 3. Kills: the divisibility
    check dropped (gate/unit blocks would no longer cover theta)."""
    shapes = [("cell.weight_hh", (4, 2)), ("cell.bias_ih", (6,))]
    assert [b.tolist() for b in parameter_blocks(shapes, "gate")] == [list(range(8)), [8, 9], [10, 11], [12, 13]]
    assert [b.tolist() for b in parameter_blocks(shapes, "unit")] == [[0, 1], [2, 3], [4, 5], [6, 7],
                                                                      [8, 10, 12], [9, 11, 13]]
    for block in ("tensor", "neuron", "unit", "gate"):
        assert sorted(np.concatenate(parameter_blocks(shapes, block)).tolist()) == list(range(14))


def test_no_block_is_empty():
    """Kills: the empty-block filter dropped (a zero-size parameter gave a block of no entries)."""
    blocks = parameter_blocks([("a.weight", (2, 3)), ("b.bias", (0,))], "tensor")
    assert [b.tolist() for b in blocks] == [list(range(6))]
