"""The dataset format: round trip, manifest, validation rules, bad folders and files, appending."""

from __future__ import annotations

import hashlib
import os
import random
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

import taskgraph as tg
from envs.dataset import (
    ARRAYS,
    FORMAT_VERSION,
    HEADER_KEYS,
    MANIFEST_NAME,
    DatasetError,
    EpisodeRejected,
    GraphMismatchError,
    load_dataset,
    open_writer,
    read_manifest,
    validate_episode,
)
from envs.episode import Episode


def task_episode(graph, actions, frames_per=3, seed=0, **kw) -> Episode:
    """A 'task' episode whose label segments are ``actions``, ``frames_per`` frames each, at 20 Hz."""
    rng = np.random.default_rng(seed)
    labels = np.repeat([graph.labels[graph.resolve(a)] for a in actions], frames_per)
    frames = labels.size
    return Episode(
        positions=rng.normal(size=(frames, 1, 3)).astype(np.float32),
        labels=labels,
        valid=np.ones(frames, dtype=bool),
        timestamps=np.arange(frames) / 20.0,
        **{"kind": "task", "subject": "tester", "source": "test", **kw},
    )


def action_episode(label, frames=5, seed=0, **kw) -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(
        positions=rng.normal(size=(frames, 3)),
        labels=np.full(frames, label),
        valid=np.ones(frames, dtype=bool),
        timestamps=np.arange(frames) / 20.0,
        **{"kind": "action", "subject": "tester", "source": "test", **kw},
    )


def full_execution(graph, seed=0):
    return tg.sample_execution(graph, random.Random(seed))


# --- round trip -------------------------------------------------------------------------------
def test_round_trip_is_bit_exact(tmp_path, card_graph):
    first = task_episode(card_graph, full_execution(card_graph), subject="alice", session="s1",
                         source="synthetic:alice", meta={"execution": ["x", "y"], "seed": np.int64(3)})
    first.valid[4] = False
    first.positions[4] = np.nan  # an invalid frame may hold NaN
    first.timestamps[:] += 1e-9 * np.arange(first.frames)  # not exactly representable: must survive
    second = action_episode(11, frames=7, seed=1, subject="bob", session="2", source="kinect:f.pkl#train/0")
    with open_writer(tmp_path / "ds", card_graph) as writer:
        e1 = writer.append(first)
        e2 = writer.append(second)
    assert e1["file"] == "episodes/000000.npz" and e2["file"] == "episodes/000001.npz"
    ds = load_dataset(tmp_path / "ds", card_graph)
    assert len(ds) == 2 and list(ds) == ds.episodes
    for original, loaded in zip([first, second], ds.episodes):
        for name in ARRAYS:
            a, b = getattr(original, name), getattr(loaded, name)
            assert a.dtype == b.dtype and a.shape == b.shape
            assert a.tobytes() == b.tobytes()  # bit-exact, NaN payloads included
        for name in ("subject", "session", "kind", "source"):
            assert getattr(original, name) == getattr(loaded, name)
    assert ds[0].meta == {"execution": ["x", "y"], "seed": 3}
    assert ds[1].meta == {}


def test_several_joints_round_trip(tmp_path, card_graph):
    joints = ("right_wrist", "right_elbow")
    ep = action_episode(2, frames=4)
    ep = Episode(np.arange(24, dtype=np.float32).reshape(4, 2, 3), ep.labels, ep.valid, ep.timestamps, kind="action")
    with open_writer(tmp_path / "ds", card_graph, joints=joints) as writer:
        writer.append(ep)
        with pytest.raises(DatasetError, match=r"the episode has 1 joints but the dataset records 2 \(right_wrist, "):
            writer.append(action_episode(2))
    ds = load_dataset(tmp_path / "ds")
    assert ds.joints == list(joints)
    assert np.array_equal(ds[0].positions, ep.positions)


def test_manifest_holds_every_key(tmp_path, card_graph):
    with open_writer(tmp_path / "ds", card_graph, fps=30.0, frame="table") as writer:
        writer.append(action_episode(0, frames=6, source="here"))
    manifest = yaml.safe_load((tmp_path / "ds" / MANIFEST_NAME).read_text())
    assert manifest == {
        "format_version": FORMAT_VERSION,
        "task": "card_making",
        "graph_hash": card_graph.canonical_hash,
        "labels": dict(card_graph.labels),
        "fps": 30.0,
        "units": "m",
        "frame": "table",
        "joints": ["right_wrist"],
        "episodes": [{"file": "episodes/000000.npz", "subject": "tester", "session": "0", "kind": "action",
                      "frames": 6, "source": "here", "sha256": hashlib.sha256(
                          (tmp_path / "ds" / "episodes" / "000000.npz").read_bytes()).hexdigest()}],
    }
    with np.load(tmp_path / "ds" / "episodes" / "000000.npz", allow_pickle=False) as archive:
        assert sorted(archive.files) == sorted(ARRAYS)
        assert archive["positions"].dtype == np.float32 and archive["positions"].shape == (6, 1, 3)
        assert archive["labels"].dtype == np.int64
        assert archive["valid"].dtype == bool
        assert archive["timestamps"].dtype == np.float64


def test_close_without_episodes_writes_an_empty_dataset(tmp_path, card_graph):
    writer = open_writer(tmp_path / "ds", card_graph)
    assert not (tmp_path / "ds").exists()  # opening writes nothing
    writer.close()
    ds = load_dataset(tmp_path / "ds", card_graph)
    assert len(ds) == 0 and ds.entries == []


# --- appending --------------------------------------------------------------------------------
def test_append_keeps_every_earlier_episode(tmp_path, card_graph):
    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(0, seed=1))
        writer.append(action_episode(1, seed=2))
    before = {p.name: p.read_bytes() for p in (path / "episodes").iterdir()}
    with open_writer(path, card_graph) as writer:
        entry = writer.append(action_episode(2, seed=3))
    assert entry["file"] == "episodes/000002.npz"
    ds = load_dataset(path, card_graph)
    assert [int(e.labels[0]) for e in ds] == [0, 1, 2]
    for name, data in before.items():
        assert (path / "episodes" / name).read_bytes() == data


def test_a_large_dataset_s_manifest_is_rewritten_every_half_second_not_every_episode(tmp_path, card_graph,
                                                                                       monkeypatch):
    """A rewrite per episode made recording quadratic (1.7 GB written for 4000 small episodes)."""
    from envs import dataset

    now = [0.0]
    monkeypatch.setattr(dataset.time, "monotonic", lambda: now[0])
    monkeypatch.setattr(dataset.DatasetWriter, "LIST_AT_ONCE", 3)
    writes = []
    plain = dataset.DatasetWriter._write_manifest
    monkeypatch.setattr(dataset.DatasetWriter, "_write_manifest", lambda self: writes.append(len(self._lines))
                        or plain(self))
    with open_writer(tmp_path / "ds", card_graph) as writer:
        for i in range(10):
            writer.append(action_episode(i % 12, seed=i))
            now[0] += 0.2  # an episode every 0.2 s
        assert writes == [0, 1, 2, 3, 6, 9]  # at once up to 3 entries, then every 0.5 s
        assert len(load_dataset(tmp_path / "ds", card_graph)) == 9
    assert writes[-1] == 10 and len(load_dataset(tmp_path / "ds", card_graph)) == 10  # the with block lists all
    with pytest.raises(KeyboardInterrupt), open_writer(tmp_path / "ds", card_graph) as writer:
        writer.append(action_episode(0, seed=20))
        writer.append(action_episode(1, seed=21))
        raise KeyboardInterrupt
    assert len(load_dataset(tmp_path / "ds", card_graph)) == 12  # interrupted: what was written is listed
    writer = open_writer(tmp_path / "ds", card_graph)
    writer.append(action_episode(2, seed=22))
    writer.append(action_episode(3, seed=23))
    assert len(load_dataset(tmp_path / "ds", card_graph)) == 13  # the first listed at once, the second not yet ...
    del writer
    assert len(load_dataset(tmp_path / "ds", card_graph)) == 14  # ... until the writer is dropped


def test_append_refuses_other_settings(tmp_path, card_graph):
    with open_writer(tmp_path / "ds", card_graph) as writer:
        writer.append(action_episode(0))
    with pytest.raises(DatasetError, match=r"the dataset records fps 20\.0, not 30\.0"):
        open_writer(tmp_path / "ds", card_graph, fps=30)
    with pytest.raises(DatasetError, match=r"the dataset records frame 'kinect_camera', not 'table'"):
        open_writer(tmp_path / "ds", card_graph, frame="table")


def test_append_refuses_a_dataset_whose_listed_file_is_gone(tmp_path, card_graph):
    with open_writer(tmp_path / "ds", card_graph) as writer:
        writer.append(action_episode(0))
        writer.append(action_episode(1))
    manifest = (tmp_path / "ds" / MANIFEST_NAME).read_bytes()
    (tmp_path / "ds" / "episodes" / "000001.npz").unlink()
    with pytest.raises(DatasetError, match=r"000001\.npz: error: episode file listed in dataset.yaml is missing "
                       r"\(or not a file\): restore it or remove its entry before appending"):
        open_writer(tmp_path / "ds", card_graph)
    assert (tmp_path / "ds" / MANIFEST_NAME).read_bytes() == manifest


def test_append_with_validation(tmp_path, card_graph):
    writer = open_writer(tmp_path / "ds", card_graph)
    with pytest.raises(EpisodeRejected, match="label 12 is not an action"):
        writer.append(action_episode(12), validate=True, graph=card_graph)
    with pytest.raises(DatasetError, match="needs the task graph"):
        writer.append(action_episode(1), validate=True)
    with pytest.raises(DatasetError, match="append expects an Episode; got dict"):
        writer.append({})
    assert not (tmp_path / "ds").exists()  # nothing was written


def test_orphan_episode_file_is_ignored_and_reused(tmp_path, card_graph):
    """A kill between the episode file and the manifest leaves an unlisted file: harmless."""
    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(0))
    (path / "episodes" / "000001.npz").write_bytes(b"half-written garbage")
    (path / "episodes" / ".000002.npz.abc.tmp.npz").write_bytes(b"temp")
    assert len(load_dataset(path)) == 1
    with open_writer(path, card_graph) as writer:
        assert writer.append(action_episode(3))["file"] == "episodes/000001.npz"
    assert [int(e.labels[0]) for e in load_dataset(path)] == [0, 3]


def test_failed_manifest_write_keeps_the_previous_dataset(tmp_path, card_graph, monkeypatch):
    import envs.dataset as dataset_module

    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(0))
        writer.append(action_episode(1))

    def broken(target, text):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(dataset_module, "write_text", broken)
    writer = open_writer(path, card_graph)
    with pytest.raises(OSError, match="No space left"):
        writer.append(action_episode(2))
    assert [int(e.labels[0]) for e in load_dataset(path, card_graph)] == [0, 1]


def test_failed_episode_write_lists_nothing(tmp_path, card_graph, monkeypatch):
    """The episode file is written before the manifest: if it fails, the manifest does not list it."""
    import envs.dataset as dataset_module

    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(0))

    def broken(target, data):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(dataset_module, "write_bytes", broken)
    with pytest.raises(OSError, match="Input/output error"):
        open_writer(path, card_graph).append(action_episode(1))
    assert [e["file"] for e in load_dataset(path).entries] == ["episodes/000000.npz"]


# --- bad folders and files --------------------------------------------------------------------
def test_recording_into_a_file_is_refused(tmp_path, card_graph):
    target = tmp_path / "notes.txt"
    target.write_text("hello")
    with pytest.raises(DatasetError, match=r"notes\.txt: error: is a file, not a dataset folder"):
        open_writer(target, card_graph)
    with pytest.raises(DatasetError, match=r"cannot be created: .*notes\.txt is a file"):
        open_writer(target / "ds", card_graph)
    with pytest.raises(DatasetError, match="is a file, not a dataset folder"):
        load_dataset(target)
    assert target.read_text() == "hello"


def test_non_empty_folder_that_is_not_a_dataset_is_refused(tmp_path, card_graph):
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "thesis.tex").write_text("x")
    with pytest.raises(DatasetError, match=r"the folder is not empty and is not a dataset \(no dataset\.yaml; "
                                           r"it holds thesis\.tex\); choose a new folder"):
        open_writer(tmp_path / "ds", card_graph)


def test_missing_folder_or_manifest(tmp_path):
    with pytest.raises(DatasetError, match=r"nowhere: error: no such folder"):
        load_dataset(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match=r"not a dataset: dataset\.yaml not found"):
        load_dataset(tmp_path)


def test_graph_hash_mismatch(tmp_path, card_graph, small_graph):
    with open_writer(tmp_path / "ds", small_graph) as writer:
        writer.append(action_episode(0))
    message = (
        rf"recorded for task 'small' with graph hash {re.escape(small_graph.canonical_hash)}, but task "
        rf"'card_making' from .*card_making\.aog has graph hash {re.escape(card_graph.canonical_hash)}"
    )
    with pytest.raises(GraphMismatchError, match=message):
        load_dataset(tmp_path / "ds", card_graph)
    with pytest.raises(GraphMismatchError, match=message):
        open_writer(tmp_path / "ds", card_graph)
    assert len(load_dataset(tmp_path / "ds", small_graph)) == 1


def test_comments_do_not_change_the_hash(tmp_path, card_graph):
    text = Path(card_graph.source).read_text()
    other = tg.parse("# another comment\n\n" + text, "copy.aog")
    with open_writer(tmp_path / "ds", card_graph) as writer:
        writer.append(action_episode(0))
    assert len(load_dataset(tmp_path / "ds", other)) == 1


@pytest.fixture
def recorded(tmp_path, card_graph):
    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        for label in range(3):
            writer.append(action_episode(label, frames=40, seed=label))
    return path


def test_truncated_episode_file(recorded):
    victim = recorded / "episodes" / "000001.npz"
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    with pytest.raises(DatasetError, match=r"episodes/000001\.npz: error: corrupt or truncated episode file"):
        load_dataset(recorded)


def test_garbage_episode_file(recorded):
    (recorded / "episodes" / "000002.npz").write_bytes(b"\x80\x04not a zip at all")
    with pytest.raises(DatasetError, match=r"000002\.npz: error: corrupt or truncated episode file"):
        load_dataset(recorded)


@pytest.mark.parametrize("data", [b"root:x:0:0:root:/root:/bin/bash\n", b"\x93NUMPY", b""])
def test_an_episode_file_that_is_not_an_npz_is_named_without_numpys_pickle_advice(recorded, data):
    (recorded / "episodes" / "000002.npz").write_bytes(data)
    with pytest.raises(DatasetError, match=r"000002\.npz: error: corrupt or truncated episode file: it does not "
                       r"start as an npz archive") as info:
        load_dataset(recorded)
    assert "pickle" not in str(info.value) and ("(it is empty)" in str(info.value)) == (data == b"")


def test_an_episode_path_that_is_a_pipe_is_not_read_nor_called_missing(recorded):
    victim = recorded / "episodes" / "000001.npz"
    victim.unlink()
    os.mkfifo(victim)  # reading it would wait for a writer for ever
    with pytest.raises(DatasetError, match=r"000001\.npz: error: episode file listed in dataset.yaml is not a "
                       "regular file"):
        load_dataset(recorded)


def test_pickled_array_is_refused(recorded):
    victim = recorded / "episodes" / "000000.npz"
    np.savez(victim, positions=np.zeros((40, 1, 3), np.float32), labels=np.array([object()] * 40),
             valid=np.ones(40, bool), timestamps=np.arange(40.0))
    with pytest.raises(DatasetError, match=r"000000\.npz: error: corrupt or truncated .*allow_pickle"):
        load_dataset(recorded)


def test_episode_file_lacking_an_array(recorded):
    np.savez(recorded / "episodes" / "000000.npz", positions=np.zeros((40, 1, 3), np.float32))
    with pytest.raises(DatasetError, match=r"lacks array\(s\): labels, valid, timestamps"):
        load_dataset(recorded)


def test_episode_file_with_other_frame_count(recorded):
    ep = action_episode(0, frames=39)
    np.savez(recorded / "episodes" / "000000.npz", positions=ep.positions, labels=ep.labels, valid=ep.valid,
             timestamps=ep.timestamps)
    with pytest.raises(DatasetError, match=r"holds 39 frames but dataset\.yaml says 40"):
        load_dataset(recorded)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a["positions"].__setitem__((1, 0, 2), np.nan),
         r"frame 1: joint 0 position \(.*nan\) is not finite although the frame is marked valid"),
        (lambda a: a["timestamps"].__setitem__(2, a["timestamps"][0]), r"frame 2: timestamp .* is not after frame 1"),
        (lambda a: a["positions"].__setitem__((2, 0, 0), 1e30),
         r"frame 2: joint 0 position \(1e\+30, .*\) is more than 10000 m from the origin"),
    ],
)
def test_an_episode_file_breaking_a_recording_rule_is_refused_by_name(recorded, change, message):
    path = recorded / "episodes" / "000001.npz"
    with np.load(path) as archive:
        arrays = {k: archive[k].copy() for k in archive.files}
    change(arrays)
    np.savez(path, **arrays)
    with pytest.raises(DatasetError, match=re.escape(str(path)) + ": error: " + message):
        load_dataset(recorded)


def test_with_the_graph_labels_it_lacks_and_contradicted_labels_are_refused(recorded, card_graph):
    path = recorded / "episodes" / "000001.npz"
    with np.load(path) as archive:
        arrays = {k: archive[k].copy() for k in archive.files}
    arrays["labels"][:] = 42
    np.savez(path, **arrays)
    assert len(load_dataset(recorded)) == 3  # without the task nothing says 42 is wrong
    with pytest.raises(DatasetError, match=re.escape(str(path)) + r": error: label\(s\) \[42\] are not actions"):
        load_dataset(recorded, card_graph)
    _edit_manifest(recorded, lambda m: m["labels"].update(take_card=99))
    with pytest.raises(DatasetError, match=r"labels .* contradict task 'card_making'"):
        load_dataset(recorded, card_graph)


def test_a_task_name_edited_in_the_manifest_is_refused_though_the_hash_matches(recorded, card_graph):
    _edit_manifest(recorded, lambda m: m.update(task="make_tea"))
    assert len(load_dataset(recorded)) == 3  # without the task nothing says the name is wrong
    with pytest.raises(DatasetError, match=r"dataset.yaml: error: task 'make_tea' contradicts the task file's name "
                       r"'card_making' although the graph hash matches"):
        load_dataset(recorded, card_graph)


def test_missing_episode_file(recorded):
    (recorded / "episodes" / "000001.npz").unlink()
    with pytest.raises(DatasetError, match=r"000001\.npz: error: episode file listed in dataset\.yaml is missing"):
        load_dataset(recorded)


def test_episodes_without_a_manifest_are_not_overwritten(tmp_path, card_graph):
    """A folder whose dataset.yaml was deleted still holds recordings: it is refused, not reused."""
    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(0))
    (path / MANIFEST_NAME).unlink()
    before = (path / "episodes" / "000000.npz").read_bytes()
    with pytest.raises(DatasetError, match="the folder is not empty and is not a dataset .* episodes"):
        open_writer(path, card_graph)
    assert (path / "episodes" / "000000.npz").read_bytes() == before
    (path / "episodes" / "000000.npz").unlink()
    (path / "episodes" / ".000000.npz.abc.tmp.npz").write_bytes(b"temp")  # an interrupted first write
    with open_writer(path, card_graph) as writer:
        assert writer.append(action_episode(1))["file"] == "episodes/000000.npz"


def test_keys_a_user_added_to_the_manifest_survive_an_append(tmp_path, card_graph):
    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(0))
    _edit_manifest(path, lambda m: m.update(notes="lab 2, morning session"))
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(1))
    manifest = read_manifest(path)
    assert manifest["notes"] == "lab 2, morning session" and len(manifest["episodes"]) == 2
    assert list(manifest)[: len(HEADER_KEYS)] == list(HEADER_KEYS)


def _edit_manifest(path, change):
    manifest = yaml.safe_load((path / MANIFEST_NAME).read_text())
    change(manifest)
    (path / MANIFEST_NAME).write_text(yaml.safe_dump(manifest))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda m: m.update(format_version=2),
         r"format version 2 is not supported \(this aog-hrc reads version 1\)"),
        (lambda m: m.pop("format_version"), r"missing key format_version"),
        (lambda m: m.pop("fps"), r"missing key\(s\): fps"),
        (lambda m: m.pop("episodes"), r"missing key\(s\): episodes \(an empty dataset has 'episodes: \[\]'\)"),
        (lambda m: m.update(units="cm"), r"units must be 'm'; got 'cm'"),
        (lambda m: m.update(fps=0), r"fps must be a positive number; got 0"),
        (lambda m: m.update(fps=float("inf")), r"fps must be a positive number; got inf"),
        (lambda m: m.update(fps=True), r"fps must be a positive number; got True"),
        (lambda m: m.update(joints=[5]), r"joints must be a non-empty list of joint names"),
        (lambda m: m.update(labels={"take_card": True}), r"labels must map action names to integer labels"),
        (lambda m: m.update(joints=[]), r"joints must be a non-empty list"),
        (lambda m: m.update(labels=["a"]), r"labels must map action names to integer labels"),
        (lambda m: m["episodes"][1].pop("kind"), r"episode entry 1 lacks key\(s\): kind"),
        (lambda m: m["episodes"][0].update(file="../../etc/passwd"),
         r"episode entry 0: file must be a relative path inside the dataset"),
        (lambda m: m["episodes"][0].update(kind="movie"), r"episode entry 0: kind must be one of"),
        (lambda m: m["episodes"][2].update(frames=-1), r"episode entry 2: frames must be a non-negative integer"),
        (lambda m: m["episodes"][2].update(file=m["episodes"][0]["file"]),
         r"episode entry 2 lists 'episodes/000000.npz' again \(entry 0 lists it first\)"),
        (lambda m: m["episodes"][2].update(file="episodes/./000000.npz"),  # the same file, spelt otherwise
         r"episode entry 2 lists 'episodes/\./000000.npz' again \(entry 0 lists it first\)"),
        (lambda m: m["episodes"][1].update(file="episodes//000000.npz"),
         r"episode entry 1 lists 'episodes//000000.npz' again \(entry 0 lists it first\)"),
        (lambda m: m.update(format_version=True), r"format version True is not supported"),
        (lambda m: m.update(format_version=1.0), r"format version 1\.0 is not supported"),
        (lambda m: m["episodes"][1].update(meta=5), r"episode entry 1: meta must be a mapping \(or absent\); got 5"),
        (lambda m: m["episodes"][1].update(meta="abc"), r"episode entry 1: meta must be a mapping .*; got 'abc'"),
        (lambda m: m["episodes"][1].update(meta=["ab", "cd"]),
         r"episode entry 1: meta must be a mapping .*; got \['ab', 'cd'\]"),
    ],
)
def test_bad_manifest(recorded, change, message):
    _edit_manifest(recorded, change)
    with pytest.raises(DatasetError, match=message):
        read_manifest(recorded)


@pytest.mark.parametrize("meta", ["5", '"abc"', '["ab", "cd"]'])
def test_an_episode_meta_that_is_not_a_mapping_is_refused_naming_the_file_and_entry(tmp_path, card_graph, meta):
    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(0, meta={"id": "clip0"}))
    manifest = path / MANIFEST_NAME
    manifest.write_text(manifest.read_text().replace('"meta": {"id": "clip0"}', f'"meta": {meta}'))
    with pytest.raises(DatasetError, match=re.escape(str(manifest)) + r": error: episode entry 0: meta must be a "
                       r"mapping \(or absent\); got "):
        load_dataset(path)


# Characters YAML refuses (DEL, C1 controls, U+FFFE/U+FFFF) or reads as a line break (NEL, LS, PS),
# with some it holds as they are (a tab, a NUL, which JSON escapes; non-ASCII letters; an emoji).
ODD_TEXT = ["bob\x7f", "a\x85b", "x\u2028y\u2029z", "c1\x80\x9f", "\ufffe\uffff", "tab\tnul\x00", "Zoë 😀"]


def test_text_yaml_cannot_hold_as_it_is_round_trips_exactly(tmp_path, card_graph):
    path = tmp_path / "ds"
    with open_writer(path, card_graph) as writer:
        writer.append(action_episode(0, subject=ODD_TEXT[0], meta={"id": ODD_TEXT[0]}))
    with open_writer(path, card_graph) as writer:  # an append rewrites the earlier entries too
        for text in ODD_TEXT[1:]:
            writer.append(action_episode(0, subject=text, session=text, source=text, meta={"id": text, text: 1}))
    text = (path / MANIFEST_NAME).read_text(encoding="utf-8")
    assert not re.search("[\x7f-\x9f\u2028\u2029\ufffe\uffff]", text)  # written as \uXXXX escapes
    ds = load_dataset(path)
    assert [e.subject for e in ds] == ODD_TEXT
    assert [e.session for e in ds][1:] == [e.source for e in ds][1:] == ODD_TEXT[1:]
    assert [e.meta for e in ds] == [{"id": ODD_TEXT[0]}] + [{"id": t, t: 1} for t in ODD_TEXT[1:]]


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"subject": "a\udcffb"}, r"subject 'a\\udcffb' is not valid Unicode text"),
        ({"source": "csv:\udcff.csv"}, r"source 'csv:\\udcff\.csv' is not valid Unicode text"),
        ({"meta": {"id": "id\udcff"}}, r"meta \{'id': 'id\\udcff'\} is not valid Unicode text"),
    ],
)
def test_text_that_is_not_unicode_is_refused_before_anything_is_written(tmp_path, card_graph, fields, message):
    new, old = tmp_path / "new", tmp_path / "old"
    with pytest.raises(DatasetError, match=re.escape(str(new)) + r": error: the episode \(.*\): " + message):
        open_writer(new, card_graph).append(action_episode(0, **fields))
    assert not new.exists()
    with open_writer(old, card_graph) as writer:
        writer.append(action_episode(0))
        with pytest.raises(DatasetError, match=message):
            writer.append(action_episode(1, **fields))
    assert sorted(p.name for p in (old / "episodes").iterdir()) == ["000000.npz"]  # no unlisted file
    assert len(load_dataset(old)) == 1


def test_a_frame_name_the_header_cannot_hold_is_refused(tmp_path, card_graph):
    with pytest.raises(DatasetError, match=r"the coordinate frame's name must be printable characters; got 'a\\x85b'"):
        open_writer(tmp_path / "ds", card_graph, frame="a\x85b")
    assert not (tmp_path / "ds").exists()


def test_unreadable_manifest(recorded):
    (recorded / MANIFEST_NAME).write_text("format_version: [1\n")
    with pytest.raises(DatasetError, match=r"dataset\.yaml: error: unreadable manifest"):
        load_dataset(recorded)
    (recorded / MANIFEST_NAME).write_text("- 1\n- 2\n")
    with pytest.raises(DatasetError, match=r"the manifest must be a YAML mapping"):
        load_dataset(recorded)


def test_dataset_error_exit_code():
    assert DatasetError.exit_code == 2 and issubclass(EpisodeRejected, DatasetError)


# --- validation rules -------------------------------------------------------------------------
def test_a_complete_execution_is_accepted(card_graph):
    for seed in range(20):
        validate_episode(card_graph, task_episode(card_graph, full_execution(card_graph, seed)))


def test_every_kinect_style_clip_is_accepted(card_graph):
    for label in range(12):
        validate_episode(card_graph, action_episode(label))


def _with(episode, **arrays):
    for name, value in arrays.items():
        getattr(episode, name)[...] = value
    return episode


def _cases(graph):
    execution = full_execution(graph)
    base = lambda: task_episode(graph, execution)
    nan_at = base()
    nan_at.positions[1, 0] = [np.nan, 0.25, -1.5]
    inf_time = base()
    inf_time.timestamps[2] = np.inf
    back = base()
    back.timestamps[3] = back.timestamps[2]
    huge_time = base()
    huge_time.timestamps[:] = 1e301 + np.arange(huge_time.frames) * 1e290  # increasing, finite, not seconds
    unknown = base()
    unknown.labels[4] = 12
    empty = Episode(np.zeros((0, 1, 3)), np.zeros(0), np.zeros(0, bool), np.zeros(0))
    return [
        ("no frames", empty, False, "the episode has no frames", None, None),
        ("infinite time", inf_time, False, "frame 2: timestamp inf is not a finite number of seconds", 2, None),
        ("time past 300 years", huge_time, False,
         "frame 0: timestamp 1e+301 is not seconds: a timestamp is at most 1e+10 (about 300 years)", 0, None),
        ("time goes back", back, False,
         "frame 3: timestamp 0.1 s is not after frame 2's 0.1 s; timestamps must strictly increase", 3, None),
        ("unknown label", unknown, False,
         "frame 4: label 12 is not an action of task 'card_making' (its labels are 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, "
         "10, 11)", 4, 12),
        ("nan where valid", nan_at, False,
         "frame 1: joint 0 position (nan, 0.25, -1.5) is not finite although the frame is marked valid; "
         "mark the frame invalid or drop it", 1, graph.labels[execution[0]]),
        ("two actions in a clip", _with(action_episode(0, frames=6), labels=[0, 0, 0, 11, 11, 11]), False,
         "frame 3: an 'action' episode holds one action, but the label changes from 'take_card' (0) to "
         "'bring_back' (11); record it as kind 'task' or split it", 3, 11),
        ("missing precondition", task_episode(graph, ["take_card", "bring_back", "draw_lines"]), False,
         "frame 6: action 'draw_lines' (label 2) is not allowed here: the precondition of 'draw_lines' is not "
         "satisfied: missing take_red_sharpie", 6, 2),
        ("recurring action skipped", task_episode(graph, ["take_card", "take_red_sharpie"]), True,
         "frame 3: action 'take_red_sharpie' (label 1) is not allowed here: 'bring_back' must come right after "
         "'take_card'", 3, 1),
        ("recurring action out of place", task_episode(graph, ["bring_back"]), True,
         "frame 0: action 'bring_back' (label 11) is not allowed here: recurring action 'bring_back' may only "
         "follow one of its triggers (take_card, take_red_sharpie, take_baymax, take_scissors, take_glue, "
         "take_black_sharpie)", 0, 11),
        ("repeated action", task_episode(graph, ["take_card", "bring_back", "take_card"]), True,
         "frame 6: action 'take_card' (label 0) is not allowed here: 'take_card' was already done", 6, 0),
        ("incomplete", task_episode(graph, ["take_card", "bring_back"]), False,
         "frame 5: the execution ends incomplete (progress 0.09) after 'bring_back'; next allowed: "
         "take_red_sharpie, take_baymax, take_scissors, take_glue, take_black_sharpie "
         "(record partial executions with --allow-partial)", 5, 11),
    ]


RULES = [
    "no frames", "infinite time", "time past 300 years", "time goes back", "unknown label", "nan where valid", "two actions in a clip",
    "missing precondition", "recurring action skipped", "recurring action out of place", "repeated action",
    "incomplete",
]


def test_every_rule_has_a_case(card_graph):
    assert [case[0] for case in _cases(card_graph)] == RULES


@pytest.mark.parametrize("rule", RULES)
def test_validation_rule(card_graph, rule):
    cases = {case[0]: case[1:] for case in _cases(card_graph)}
    episode, allow_partial, message, frame, label = cases[rule]
    with pytest.raises(EpisodeRejected, match=f"^{re.escape(message)}$") as info:
        validate_episode(card_graph, episode, allow_partial=allow_partial)
    assert info.value.reason == message and "\n" not in message
    assert info.value.frame == frame
    assert info.value.label == label


def test_partial_execution_needs_allow_partial(card_graph):
    partial = task_episode(card_graph, full_execution(card_graph)[:7])
    with pytest.raises(EpisodeRejected, match="the execution ends incomplete"):
        validate_episode(card_graph, partial)
    validate_episode(card_graph, partial, allow_partial=True)


def test_nan_in_an_invalid_frame_is_accepted(card_graph):
    ep = task_episode(card_graph, full_execution(card_graph))
    ep.positions[5] = np.nan
    ep.valid[5] = False
    validate_episode(card_graph, ep)


def test_execution_ending_before_its_recurring_action():
    graph = tg.parse('task tail "t"\naction a "A"\naction back "Back"\ngoal <- a\nrecur back after a\n', "tail.aog")
    validate_episode(graph, task_episode(graph, ["a", "back"]))
    with pytest.raises(EpisodeRejected, match=r"^frame 2: the execution ends right after 'a' but 'back' must "
                                              r"follow it$"):
        validate_episode(graph, task_episode(graph, ["a"]))
    validate_episode(graph, task_episode(graph, ["a"]), allow_partial=True)


def test_a_dataset_stamped_before_recur_triggers_were_sorted_still_loads(tmp_path, card_graph):
    text = Path(card_graph.source).read_text()
    line = next(x for x in text.splitlines() if x.startswith("recur bring_back after"))
    triggers = line.split(" after ")[1].split(", ")
    graph = tg.parse(text.replace(line, "recur bring_back after " + ", ".join(reversed(triggers))))
    (old_hash,) = graph.accepted_hashes - {graph.canonical_hash}  # what to_aog gave before the sort
    with open_writer(tmp_path / "ds", graph) as writer:
        writer.append(action_episode(0))
    manifest = tmp_path / "ds" / "dataset.yaml"
    manifest.write_text(manifest.read_text().replace(graph.canonical_hash, old_hash))
    assert len(load_dataset(tmp_path / "ds", graph)) == 1
    with open_writer(tmp_path / "ds", graph) as writer:  # and takes new episodes, keeping its stamp
        writer.append(action_episode(1))
    assert load_dataset(tmp_path / "ds", graph).graph_hash == old_hash


@pytest.mark.parametrize("labels, message", [
    ([0.9, 0.2], r"labels must be whole numbers; got 0.9 at frame 0"),  # were stored as [0, 0]
    ([1.0, float("nan")], r"labels must be whole numbers; got nan at frame 1"),
    ([True, False], r"labels must be integers; got an array of bool"),
    (["a", "b"], r"labels must be integers; got an array of <U1"),
    (np.array([3, 2**63 + 4], dtype=np.uint64), r"labels must be integers below 2\*\*63; got 9223372036854775812 at "
                                                 r"frame 1"),  # not -9223372036854775804, as the cast wraps it
])
def test_labels_that_are_not_whole_numbers_are_refused(labels, message):
    from envs.episode import Episode, EpisodeError

    with pytest.raises(EpisodeError, match=message):
        Episode(np.zeros((2, 3)), labels, np.ones(2, bool), np.arange(2) / 20.0)
    assert Episode(np.zeros((2, 3)), [3.0, 4.0], np.ones(2, bool), np.arange(2) / 20.0).labels.tolist() == [3, 4]
