"""Model files: the digests, every refusal, the atomic write, the header's config and rate (each test fails under a
mutant that survived before)."""
import json

import pytest
import torch

from predictor.errors import ModelFileError
from predictor.io import _header_digest, load_model, model_header, save_model, tensor_digest


@pytest.fixture
def graph():
    from pathlib import Path

    import predictor
    import taskgraph as tg
    return tg.load(Path(predictor.__file__).parents[1] / "tasks" / "card_making.aog")


@pytest.fixture
def model(graph):
    from predictor.config import PredictorConfig
    from predictor.model import MultiTaskPredictor
    torch.manual_seed(0)
    return MultiTaskPredictor(PredictorConfig(n_history=5, horizon=3, hidden=8, classifier_hidden=6, min_history=2),
                              len(graph.actions))


def _resave(path, out, edit_header=None, edit_tensors=None, redigest=True):
    blob = torch.load(path, weights_only=True)
    header, tensors = json.loads(blob["header"]), dict(blob["tensors"])
    if edit_tensors:
        edit_tensors(tensors)
    if edit_header:
        edit_header(header)
    if redigest:
        header["tensor_digest"] = tensor_digest(tensors)
        header["header_digest"] = _header_digest(header)
    torch.save({"header": json.dumps(header), "tensors": tensors}, out)


def test_an_interrupted_save_leaves_the_old_file(tmp_path, graph, model, monkeypatch):
    path = tmp_path / "m.pt"
    save_model(path, model, model_header(graph, model))
    before = path.read_bytes()
    real = torch.save
    def half(obj, f, *a, **k):
        real(obj, f, *a, **k)
        with open(f, "r+b") as fh:
            fh.truncate(100)
        raise OSError("disk full")
    monkeypatch.setattr(torch, "save", half)
    with pytest.raises(OSError):
        save_model(path, model, model_header(graph, model))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]  # no temp file left behind


def test_a_file_missing_a_tensor_is_refused_even_with_a_good_digest(tmp_path, graph, model):
    path = tmp_path / "m.pt"
    save_model(path, model, model_header(graph, model))
    _resave(path, tmp_path / "bad.pt", edit_tensors=lambda t: t.pop(min(t)))
    with pytest.raises(ModelFileError, match="config does not match its tensors"):
        load_model(tmp_path / "bad.pt")


def test_a_tensor_of_the_wrong_shape_is_a_model_file_error(tmp_path, graph, model):
    path = tmp_path / "m.pt"
    save_model(path, model, model_header(graph, model))
    def grow(header):
        header["config"]["model"]["hidden"] = 16
    _resave(path, tmp_path / "bad.pt", edit_header=grow)
    with pytest.raises(ModelFileError, match="config does not match its tensors"):
        load_model(tmp_path / "bad.pt")


def test_the_digest_covers_dtype_and_shape():
    a = torch.arange(6, dtype=torch.float32)
    assert tensor_digest({"w": a}) != tensor_digest({"w": a.reshape(2, 3)})
    assert tensor_digest({"w": a}) != tensor_digest({"w": a.view(torch.int32)})


def test_the_digest_does_not_depend_on_the_order_of_the_names():
    a, b = torch.zeros(2), torch.ones(3)
    assert tensor_digest({"a": a, "b": b}) == tensor_digest({"b": b, "a": a})


def test_a_non_tensor_in_the_tensors_is_refused_by_name(tmp_path, graph, model):
    path = tmp_path / "m.pt"
    save_model(path, model, model_header(graph, model))
    blob = torch.load(path, weights_only=True)
    blob["tensors"]["extra"] = 3
    torch.save(blob, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="holds something other than tensors"):
        load_model(tmp_path / "bad.pt")


def test_an_older_format_version_and_a_missing_digest_are_refused(tmp_path, graph, model):
    path = tmp_path / "m.pt"
    save_model(path, model, model_header(graph, model))
    _resave(path, tmp_path / "old.pt", edit_header=lambda h: h.update(format_version=0))
    with pytest.raises(ModelFileError, match="format version 0 is not supported"):
        load_model(tmp_path / "old.pt")
    _resave(path, tmp_path / "nodigest.pt", edit_header=lambda h: [h.pop(k) for k in ("tensor_digest", "header_digest")],
            redigest=False)  # no digest of the header either, as files written before it
    with pytest.raises(ModelFileError, match="do not match the digest"):
        load_model(tmp_path / "nodigest.pt")


def test_a_foreign_format_is_refused(tmp_path, graph, model):
    path = tmp_path / "m.pt"
    save_model(path, model, model_header(graph, model))
    _resave(path, tmp_path / "x.pt", edit_header=lambda h: h.update(format="something-else"))
    with pytest.raises(ModelFileError, match="format 'something-else', expected 'aog-hrc-predictor'"):
        load_model(tmp_path / "x.pt")


def test_the_saved_config_is_the_model_s_not_the_header_s(tmp_path, graph, model):
    import dataclasses
    header = model_header(graph, model)
    header["config"]["model"] = dict(header["config"]["model"], input_frame="relative")  # a stale header
    save_model(tmp_path / "m.pt", model, header)
    loaded, h = load_model(tmp_path / "m.pt")
    assert loaded.config == model.config and h["config"]["model"] == dataclasses.asdict(model.config)


def test_the_graph_check_is_by_hash_not_name(tmp_path, graph, model):
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    _resave(tmp_path / "m.pt", tmp_path / "x.pt", edit_header=lambda h: h.update(graph_hash="sha256:" + "0" * 64))
    with pytest.raises(ModelFileError, match="this model was trained for task 'card_making'"):
        load_model(tmp_path / "x.pt", graph)


@pytest.mark.parametrize("fps, want", [(20.0, 20.0), (True, None), (-5, None), ("20", None), (0, None)])
def test_frame_rate_is_only_a_positive_number(tmp_path, graph, model, fps, want):
    save_model(tmp_path / "m.pt", model, model_header(graph, model, fps=fps))
    assert load_model(tmp_path / "m.pt")[0].frame_rate == want


def test_a_model_s_buffers_are_saved_and_digested(tmp_path, graph, model):
    with torch.no_grad():
        model.input_std.fill_(0.25)
    save_model(tmp_path / "m.pt", model, model_header(graph, model))
    blob = torch.load(tmp_path / "m.pt", weights_only=True)
    assert set(blob["tensors"]) == set(model.state_dict())
    assert json.loads(blob["header"])["tensor_digest"] == tensor_digest(model.state_dict())
