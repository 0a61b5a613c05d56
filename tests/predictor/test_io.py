"""Model files: round trip, header, and every refusal."""

from __future__ import annotations

import json

import pytest
import torch

from predictor.errors import ModelFileError
from predictor.io import _header_digest, load_model, model_header, read_header, save_model, software_versions


@pytest.fixture
def saved(tmp_path, small_graph, tiny_config, seed):
    from predictor.model import MultiTaskPredictor

    model = MultiTaskPredictor(tiny_config, len(small_graph.actions))
    with torch.no_grad():
        model.input_std.fill_(0.5)
    path = tmp_path / "m.pt"
    save_model(path, model, model_header(small_graph, model, training={"epochs": 3}))
    return path, model


def test_round_trip_gives_the_same_predictions(saved, small_graph):
    path, model = saved
    loaded, _ = load_model(path, small_graph)
    history = torch.randn(3, 5, 6) * 0.01
    a, b = model(history), loaded(history)
    assert torch.equal(a.trajectory, b.trajectory) and torch.equal(a.logits, b.logits)
    assert not loaded.training
    assert loaded.config == model.config


def test_header_holds_task_hash_labels_normalisation_and_config(saved, small_graph):
    path, _ = saved
    header = read_header(path)
    assert header["task"] == "small" and header["graph_hash"] == small_graph.canonical_hash
    assert header["actions"] == list(small_graph.actions) and header["labels"] == dict(small_graph.labels)
    assert header["normalisation"]["input_std"] == [0.5] * 6
    assert header["config"]["model"]["hidden"] == 8 and header["training"] == {"epochs": 3}
    assert header["graph_text"] == small_graph.canonical_text
    assert header["written_by"] == software_versions() and header["written_by"]["torch"].startswith(
        torch.__version__.split("+")[0])


def test_the_file_is_plain_tensors_and_a_json_string(saved):
    path, _ = saved
    blob = torch.load(path, weights_only=True)  # the restricted unpickler accepts it
    assert set(blob) == {"header", "tensors"} and isinstance(blob["header"], str)
    assert all(isinstance(t, torch.Tensor) for t in blob["tensors"].values())
    json.loads(blob["header"])


def test_a_model_for_another_graph_is_refused(saved, card_graph):
    path, _ = saved
    with pytest.raises(ModelFileError, match=r"trained for task 'small'.*not for task 'card_making'.*aog train"):
        load_model(path, card_graph)


def test_a_truncated_file_is_refused(saved):
    path, _ = saved
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="may be truncated or corrupted"):
        load_model(path)


def test_flipped_weight_bytes_are_caught_by_the_digest(tmp_path, saved):
    path, _ = saved
    blob = torch.load(path, weights_only=True)
    blob["tensors"]["encoder.weight_hh"][0, 0] += 1.0
    torch.save(blob, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="do not match the digest"):
        load_model(tmp_path / "bad.pt")


def test_a_corrupt_header_is_refused(tmp_path, saved):
    path, _ = saved
    blob = torch.load(path, weights_only=True)
    torch.save({"header": blob["header"][:-5], "tensors": blob["tensors"]}, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="header is not valid JSON"):
        load_model(tmp_path / "bad.pt")


def test_other_files_are_refused(tmp_path):
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(ModelFileError, match="not a predictor model file"):
        load_model(tmp_path / "other.pt")
    (tmp_path / "text.pt").write_text("task card_making")
    with pytest.raises(ModelFileError, match=r"not a readable predictor model file: a model file is a zip archive "
                                             r"\(it starts with b'PK\\x03\\x04'\) and this one starts with b'task'"):
        load_model(tmp_path / "text.pt")


class _Payload:
    """Any object: a pickle of it could run code on load."""


def test_a_file_holding_python_objects_is_refused_without_running_them(tmp_path):
    torch.save({"header": "{}", "tensors": {}, "extra": _Payload()}, tmp_path / "objects.pt")
    with pytest.raises(ModelFileError, match=r"objects.pt: error: refused: the file holds Python objects"):
        load_model(tmp_path / "objects.pt")
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "missing.pt")


def test_a_newer_format_version_is_refused(tmp_path, saved):
    path, _ = saved
    blob = torch.load(path, weights_only=True)
    header = json.loads(blob["header"])
    header["format_version"] = 99
    header["header_digest"] = _header_digest(header)  # a consistent file of a later version
    torch.save({"header": json.dumps(header), "tensors": blob["tensors"]}, tmp_path / "new.pt")
    with pytest.raises(ModelFileError, match="format version 99 is not supported"):
        load_model(tmp_path / "new.pt")


def test_a_flipped_byte_in_the_header_is_refused_and_a_file_without_its_digest_loads(tmp_path, saved):
    path, _ = saved
    data = bytearray(path.read_bytes())
    at = data.find(b'"task": "')
    assert at > 0
    data[at + len(b'"task": "')] ^= 0x01  # one bit of the task's name: still valid JSON, still a zip
    (tmp_path / "flipped.pt").write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match=r"flipped\.pt: error: the header does not match its digest"):
        load_model(tmp_path / "flipped.pt")
    blob = torch.load(path, weights_only=True)
    header = json.loads(blob["header"])
    assert header["header_digest"] == _header_digest(header)
    del header["header_digest"]  # as files written before the digest are
    torch.save({"header": json.dumps(header), "tensors": blob["tensors"]}, tmp_path / "older.pt")
    assert load_model(tmp_path / "older.pt")[1]["task"] == header["task"]
    extra = tmp_path / "keys.pt"  # a header field with integer keys, which JSON turns into text ("10" < "9")
    save_model(extra, load_model(path)[0], {**read_header(path), "per_class": {9: 1, 10: 2}})
    assert load_model(extra)[1]["per_class"] == {"9": 1, "10": 2}


def test_save_refuses_an_incomplete_header(tmp_path, tiny_model):
    with pytest.raises(ModelFileError, match="missing graph_hash, actions, labels"):
        save_model(tmp_path / "m.pt", tiny_model, {"task": "x"})
    with pytest.raises(ModelFileError, match="names 2 actions but the model has 4 outputs"):
        save_model(tmp_path / "m.pt", tiny_model, {"task": "x", "graph_hash": "h", "actions": ["a", "b"], "labels": {}})


def test_save_model_refuses_what_it_could_not_load_back(tmp_path, small_graph, tiny_config):
    from predictor.model import MultiTaskPredictor

    model = MultiTaskPredictor(tiny_config, len(small_graph.actions))
    header = model_header(small_graph, model)
    with pytest.raises(ModelFileError, match="save_model writes float32 models; this one holds torch.float64"):
        save_model(tmp_path / "m.pt", model.double(), header)  # load_model would round it to float32
    with pytest.raises(ModelFileError, match="a model header is a dict"):
        save_model(tmp_path / "m.pt", model.float(), None)
    with pytest.raises(ModelFileError, match="save_model writes a MultiTaskPredictor; got Linear"):
        save_model(tmp_path / "m.pt", torch.nn.Linear(2, 2), header)
    assert not (tmp_path / "m.pt").exists()


def test_a_header_number_that_is_not_a_number_is_refused(tmp_path, saved):
    path, _ = saved
    blob = torch.load(path, weights_only=True)
    header = json.loads(blob["header"])
    header["num_actions"] = "four"
    header["header_digest"] = _header_digest(header)  # consistent, as a buggy writer would make it
    torch.save({"header": json.dumps(header), "tensors": blob["tensors"]}, tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match=r"bad\.pt: error: the header's config does not match its tensors"):
        load_model(tmp_path / "bad.pt")


def test_check_frame_rate():
    from predictor.errors import ModelFileError
    from predictor.io import check_frame_rate

    check_frame_rate({}, 30.0, "data", "m.pt")  # a model saved before headers recorded the rate: not checked
    check_frame_rate({"fps": 20.0}, 20.1, "data", "m.pt")  # within 1 %: a recording's own jitter
    with pytest.raises(ModelFileError, match=r"^data: error: recorded at 19.7 Hz, but m.pt was trained on 20 Hz"):
        check_frame_rate({"fps": 20}, 19.7, "data", "m.pt")
