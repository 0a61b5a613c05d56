"""`aog record` and `aog demos`: exit codes, refusals, bad input, and a recording killed mid-way."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
import types

import numpy as np
import pytest

import taskgraph as tg
from aog.cli import main
from envs.dataset import MANIFEST_NAME, load_dataset
from envs.episode import Episode

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
TASK = str(ROOT / "tasks" / "card_making.aog")


def csv_text(graph, episodes: dict[str, list[str]], frames_per=3) -> str:
    """CSV rows for episodes given as action sequences; positions (m) encode (episode number, frame / 100)."""
    rows = ["t,x,y,z,label,episode"]
    for number, (key, actions) in enumerate(episodes.items()):
        frame = 0
        for action in actions:
            for _ in range(frames_per):
                rows.append(f"{frame * 0.05:.2f},{number},{frame / 100:.2f},0.5,{action},{key}")
                frame += 1
    return "\n".join(rows) + "\n"


def execution(graph, seed=0):
    return tg.sample_execution(graph, random.Random(seed))


@pytest.fixture
def good_and_bad_csv(tmp_path, card_graph):
    path = tmp_path / "demo.csv"
    path.write_text(csv_text(card_graph, {
        "good": execution(card_graph, 0),
        "bad": ["take_card", "bring_back", "draw_lines"],
        "good2": execution(card_graph, 1),
    }))
    return path


def test_record_csv_all_accepted(tmp_path, card_graph, capsys):
    path = tmp_path / "one.csv"
    path.write_text(csv_text(card_graph, {"e1": execution(card_graph, 3)}))
    code = main(["record", TASK, "--from-csv", str(path), "--out", str(tmp_path / "ds")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert err == ""  # no progress bar when stderr is not a terminal
    assert out.startswith("recorded 1 of 1 episodes (") and out.count("\n") == 1
    ds = load_dataset(tmp_path / "ds", card_graph)
    assert len(ds) == 1 and ds[0].kind == "task" and ds[0].subject == "one"
    assert ds.manifest["frame"] == "unspecified"


def test_demos_shows_the_control_bytes_of_a_subject_as_visible_characters(tmp_path, card_graph, capsys):
    path = tmp_path / "one.csv"
    path.write_text(csv_text(card_graph, {"e1": execution(card_graph, 3)}))
    assert main(["record", TASK, "--from-csv", str(path), "--subject", "sub\x1b[31m", "--out", str(tmp_path / "ds")]) == 0
    capsys.readouterr()
    assert main(["demos", str(tmp_path / "ds")]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "sub\u241b[31m" in out


def test_record_warns_when_a_csv_in_cm_is_read_as_metres(tmp_path, card_graph, capsys):
    path = tmp_path / "cm.csv"
    path.write_text("t,x,y,z,label\n" + "".join(f"{i / 20},{40 + i},{-20},{150},take_card\n" for i in range(6)))
    assert main(["record", TASK, "--from-csv", str(path), "--kind", "action", "--out", str(tmp_path / "m")]) == 0
    assert "median distance from the origin is 15" in capsys.readouterr().err
    assert main(["record", TASK, "--from-csv", str(path), "--kind", "action", "--units", "cm",
                 "--out", str(tmp_path / "cm")]) == 0
    assert capsys.readouterr().err == ""


def test_record_refuses_one_and_records_the_rest(tmp_path, card_graph, good_and_bad_csv, capsys):
    code = main(["record", TASK, "--from-csv", str(good_and_bad_csv), "--out", str(tmp_path / "ds")])
    out, err = capsys.readouterr()
    assert code == 1
    assert err == (
        "refused episode 1 (csv:demo.csv#bad): frame 6: action 'draw_lines' (label 2) is not allowed here: the "
        "precondition of 'draw_lines' is not satisfied: missing take_red_sharpie\n"
    )
    assert "recorded 2 of 3 episodes" in out and "refused 1 (reasons above)" in out
    ds = load_dataset(tmp_path / "ds", card_graph)
    assert [e.source for e in ds] == ["csv:demo.csv#good", "csv:demo.csv#good2"]


def test_record_strict_records_nothing(tmp_path, good_and_bad_csv, capsys):
    code = main(["record", TASK, "--from-csv", str(good_and_bad_csv), "--strict", "--out", str(tmp_path / "ds")])
    out, _ = capsys.readouterr()
    assert code == 1 and "--strict: nothing recorded" in out
    assert not (tmp_path / "ds").exists()


def test_record_allow_partial(tmp_path, card_graph, capsys):
    path = tmp_path / "partial.csv"
    path.write_text(csv_text(card_graph, {"p": execution(card_graph)[:5]}))
    out_dir = str(tmp_path / "ds")
    assert main(["record", TASK, "--from-csv", str(path), "--out", out_dir]) == 1
    assert "the execution ends incomplete" in capsys.readouterr().err
    assert main(["record", TASK, "--from-csv", str(path), "--allow-partial", "--out", out_dir]) == 0
    assert len(load_dataset(out_dir)) == 1


def test_record_refuses_a_rate_the_synthetic_and_kinect_sources_do_not_have(tmp_path, capsys):
    # --fps 30 used to label 20 Hz synthetic episodes as 30 Hz, and every model trained on them
    out = tmp_path / "fast"
    assert main(["record", TASK, "--synthetic", "--episodes", "1", "--fps", "30", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "aog record: error: --fps says 30 Hz, but synthetic episodes are made at 20 Hz" in err and not out.exists()
    assert main(["record", TASK, "--from-kinect", str(tmp_path / "none.pkl"), "--fps", "15", "--out", str(out)]) == 2
    assert "but the public Kinect recordings were made at 20 Hz" in capsys.readouterr().err and not out.exists()


def test_record_appends_with_a_second_run(tmp_path, card_graph, capsys):
    path = tmp_path / "one.csv"
    path.write_text(csv_text(card_graph, {"e1": execution(card_graph, 3)}))
    out_dir = str(tmp_path / "ds")
    assert main(["record", TASK, "--from-csv", str(path), "--out", out_dir, "--frame", "table", "--fps", "20"]) == 0
    assert main(["record", TASK, "--from-csv", str(path), "--out", out_dir]) == 0  # adopts fps and frame
    assert "now holds 2 episodes" in capsys.readouterr().out
    assert main(["record", TASK, "--from-csv", str(path), "--out", out_dir, "--frame", "camera"]) == 2
    assert "the dataset records frame 'table', not 'camera'" in capsys.readouterr().err
    assert len(load_dataset(out_dir)) == 2


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--split", "train"], "--split applies to --from-kinect only"),
        (["--episodes", "3"], "--episodes applies to --synthetic only"),
        (["--units", "cm", "--synthetic"], None),  # argparse: only one source
    ],
)
def test_record_option_misuse(tmp_path, good_and_bad_csv, capsys, extra, message):
    argv = ["record", TASK, "--from-csv", str(good_and_bad_csv), "--out", str(tmp_path / "ds"), *extra]
    if message is None:
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        assert "not allowed with argument" in capsys.readouterr().err
    else:
        assert main(argv) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()


def test_record_invalid_input_exits_2(tmp_path, card_graph, small_graph, good_and_bad_csv, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("keep me")
    assert main(["record", TASK, "--from-csv", str(good_and_bad_csv), "--out", str(a_file)]) == 2
    assert "file.txt: error: is a file, not a dataset folder" in capsys.readouterr().err
    assert a_file.read_text() == "keep me"

    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z,label\n0,0,0,0,0\n0.1,nan,0,0,0\n")
    assert main(["record", TASK, "--from-csv", str(bad), "--out", str(tmp_path / "ds")]) == 2
    assert "bad.csv:3: error: column 'x': 'nan' is not finite" in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()

    small = tmp_path / "small.aog"
    small.write_text(tg.to_aog(small_graph))
    assert main(["record", TASK, "--from-csv", str(good_and_bad_csv), "--out", str(tmp_path / "ds")]) == 1
    capsys.readouterr()
    assert main(["record", str(small), "--from-csv", str(good_and_bad_csv), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err
    assert card_graph.canonical_hash in err and small_graph.canonical_hash in err
    assert len(load_dataset(tmp_path / "ds", card_graph)) == 2  # nothing lost

    assert main(["record", str(tmp_path / "nope.aog"), "--from-csv", str(bad), "--out", str(tmp_path / "x")]) == 2


def test_record_help_warns_about_pickles_and_exit_codes(capsys):
    with pytest.raises(SystemExit) as info:
        main(["record", "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "loading a pickle can run arbitrary code: only load files you trust" in text
    assert "exit status: 0 every episode recorded; 1 some episode was refused" in text
    assert "2 invalid input" in text
    assert "aog record tasks/card_making.aog --synthetic" in text


@pytest.mark.data
def test_record_kinect(tmp_path, kinect_path, card_graph, capsys):
    out_dir = str(tmp_path / "kinect")
    assert main(["record", TASK, "--from-kinect", str(kinect_path), "--split", "valid", "--out", out_dir]) == 0
    assert "recorded 60 of 60 episodes" in capsys.readouterr().out
    assert main(["record", TASK, "--from-kinect", str(kinect_path), "--split", "test", "--out", out_dir]) == 2
    assert "no split 'test'" in capsys.readouterr().err
    ds = load_dataset(out_dir, card_graph)
    assert len(ds) == 60 and ds.manifest["frame"] == "kinect_camera" and ds.fps == 20.0


def _fake_synthetic(graph):
    """Stands in for envs.synthetic: whole-task episodes built here, each following a sampled execution."""

    def synthesize_episodes(graph, *, subject, episodes, seed, layout=None):
        out = []
        for i in range(episodes):
            actions = tg.sample_execution(graph, random.Random(seed + i))
            labels = np.repeat([graph.labels[a] for a in actions], 4)
            t = np.arange(labels.size) / 20.0
            out.append(Episode(np.random.default_rng(seed + i).normal(size=(labels.size, 3)), labels,
                               np.ones(labels.size, bool), t, subject=subject, kind="task",
                               source=f"synthetic:{subject}#{seed}/{i}"))
        if episodes > 2:  # one broken episode to exercise the refusal path
            out[2].labels[:] = out[2].labels[::-1].copy()
        return out

    return types.SimpleNamespace(DEFAULT_SUBJECT="fake", SUBJECTS={"fake": None, "other": None}, FPS=20.0,
                                 synthesize_episodes=synthesize_episodes)


def test_record_synthetic_path(tmp_path, card_graph, monkeypatch, capsys):
    import envs

    fake = _fake_synthetic(card_graph)
    monkeypatch.setitem(sys.modules, "envs.synthetic", fake)
    monkeypatch.setattr(envs, "synthetic", fake, raising=False)
    out_dir = str(tmp_path / "syn")
    assert main(["record", TASK, "--synthetic", "--episodes", "2", "--seed", "5", "--out", out_dir]) == 0
    assert main(["record", TASK, "--synthetic", "--subject", "other", "--episodes", "4", "--out", out_dir]) == 1
    err = capsys.readouterr().err
    assert err.startswith("refused episode 2 (synthetic:other#0/2): frame 0: action ")
    assert main(["record", TASK, "--synthetic", "--subject", "nobody", "--out", out_dir]) == 2
    assert "unknown subject 'nobody'; known subjects: fake, other" in capsys.readouterr().err
    ds = load_dataset(out_dir, card_graph)
    assert [e.subject for e in ds] == ["fake", "fake", "other", "other", "other"]
    assert ds[0].source == "synthetic:fake#5/0"


def test_record_synthetic_real(tmp_path, card_graph, capsys):
    synthetic = pytest.importorskip("envs.synthetic")
    if not hasattr(synthetic, "synthesize_episodes"):
        pytest.skip("envs.synthetic.synthesize_episodes is not written yet")
    out_dir = str(tmp_path / "syn")
    assert main(["record", TASK, "--synthetic", "--episodes", "2", "--seed", "0", "--out", out_dir]) == 0, \
        capsys.readouterr().err
    ds = load_dataset(out_dir, card_graph)
    assert len(ds) == 2 and all(e.kind == "task" for e in ds)
    assert ds[0].subject == synthetic.DEFAULT_SUBJECT


# --- aog demos --------------------------------------------------------------------------------
@pytest.fixture
def small_dataset(tmp_path, card_graph, good_and_bad_csv):
    out_dir = tmp_path / "ds"
    assert main(["record", TASK, "--from-csv", str(good_and_bad_csv), "--out", str(out_dir), "-q"]) == 1
    return out_dir


def test_demos_summary(small_dataset, card_graph, capsys):
    capsys.readouterr()
    assert main(["demos", str(small_dataset), "--task", TASK]) == 0
    out = capsys.readouterr().out
    assert "task 'card_making', 2 episodes" in out
    assert "demo" in out and "task 2" in out  # subject 'demo' (the CSV's stem) with 2 task episodes
    assert "checked against the task: 2 of 2 episodes valid" in out
    assert main(["demos", str(small_dataset), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 2 and info["subjects"]["demo"]["episodes"] == 2
    take_card = next(a for a in info["actions"] if a["action"] == "take_card")
    assert take_card == {"label": 0, "action": "take_card", "episodes": 2, "segments": 2,
                         "frames": {"mean": 3.0, "min": 3.0, "max": 3.0},
                         "seconds": pytest.approx({"mean": 0.15, "min": 0.15, "max": 0.15})}


def test_demos_exits_1_when_an_episode_fails_the_task_check(tmp_path, capsys):
    from envs.dataset import open_writer

    graph = tg.load(TASK)
    blocked = next(a for a in graph.actions if a not in tg.allowed_next(graph, set()))  # needs a precondition
    ep = Episode(np.zeros((4, 3)), np.full(4, graph.labels[blocked]), np.ones(4, bool), np.arange(4) / 20)
    with open_writer(tmp_path / "ds", graph) as writer:
        writer.append(ep)  # not validated: a dataset edited or written by other tools
    capsys.readouterr()
    assert main(["demos", str(tmp_path / "ds"), "--task", TASK]) == 1
    assert "checked against the task: 0 of 1 episodes valid" in capsys.readouterr().out
    assert main(["demos", str(tmp_path / "ds")]) == 0  # without --task nothing is checked


def test_demos_plot(small_dataset, tmp_path, capsys):
    picture = tmp_path / "demos.png"
    assert main(["demos", str(small_dataset), "--plot", str(picture)]) == 0
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and picture.stat().st_size > 10_000
    from envs.dataset import open_writer

    ep = Episode(np.random.default_rng(0).normal(size=(8, 3)), np.full(8, 4), np.ones(8, bool), np.arange(8) / 20,
                 kind="action")
    ep.valid[3] = False
    ep.positions[3] = np.nan
    with open_writer(tmp_path / "gaps", tg.load(TASK)) as writer:
        writer.append(ep)
    assert main(["demos", str(tmp_path / "gaps"), "--plot", str(tmp_path / "gaps.svg")]) == 0
    assert b"<svg" in (tmp_path / "gaps.svg").read_bytes()[:1000]
    assert main(["demos", str(small_dataset), "--plot", str(tmp_path / "demos.gif")]) == 2
    assert "the plot must end in .png, .svg or .pdf" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # an empty name drew nothing and said nothing
        main(["demos", str(small_dataset), "--plot", ""])
    assert stop.value.code == 2 and "argument --plot: expected a file name; got an empty one" in capsys.readouterr().err


def test_demos_bad_input(small_dataset, small_graph, tmp_path, capsys):
    small = tmp_path / "small.aog"
    small.write_text(tg.to_aog(small_graph))
    assert main(["demos", str(small_dataset), "--task", str(small)]) == 2
    assert "graph hash" in capsys.readouterr().err
    assert main(["demos", str(tmp_path / "nothing")]) == 2
    assert "nothing: error: no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["demos", str(tmp_path / "empty")]) == 2
    assert "not a dataset: dataset.yaml not found" in capsys.readouterr().err
    victim = small_dataset / "episodes" / "000000.npz"
    victim.write_bytes(victim.read_bytes()[:100])
    assert main(["demos", str(small_dataset)]) == 2
    assert "000000.npz: error: corrupt or truncated episode file" in capsys.readouterr().err


# --- a recording killed mid-way ---------------------------------------------------------------
def _listed(out_dir) -> int:
    try:
        return (out_dir / MANIFEST_NAME).read_text().count("\n  - ")
    except FileNotFoundError:
        return 0


def _record_and_kill(csv_path, out_dir, at_least: int) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "aog", "record", TASK, "--from-csv", str(csv_path), "--kind", "action", "-q",
         "--out", str(out_dir)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while _listed(out_dir) < at_least:
            if proc.poll() is not None:
                pytest.fail(f"the recording ended before it could be killed: {proc.stderr.read().decode()}")
            if time.monotonic() > deadline:
                pytest.fail("the recording made no progress in 60 s")
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL


def test_killed_recording_leaves_a_loadable_dataset(tmp_path, card_graph):
    clips = 3000
    rows = ["t,x,y,z,label,episode"]
    for clip in range(clips):
        rows += [f"{f * 0.05:.2f},{clip},{f},0.5,{clip % 12},{clip}" for f in range(3)]
    csv_path = tmp_path / "many.csv"
    csv_path.write_text("\n".join(rows) + "\n")
    out_dir = tmp_path / "ds"

    _record_and_kill(csv_path, out_dir, at_least=25)
    first = load_dataset(out_dir, card_graph)  # loads although killed mid-way
    assert 25 <= len(first) < clips
    for number, episode in enumerate(first):
        assert episode.labels.tolist() == [number % 12] * 3 and episode.positions[0, 0, 0] == number

    _record_and_kill(csv_path, out_dir, at_least=len(first) + 25)  # appending, killed again
    second = load_dataset(out_dir, card_graph)
    assert len(second) >= len(first) + 25
    assert second.entries[: len(first)] == first.entries  # every earlier episode kept, unchanged
    for old, new in zip(first.episodes, second.episodes):
        assert old.positions.tobytes() == new.positions.tobytes() and np.array_equal(old.labels, new.labels)
    for number, episode in enumerate(second.episodes[len(first):]):
        assert episode.positions[0, 0, 0] == number  # the second run starts again from clip 0


def test_record_kinect_notes_the_frames_it_marks_invalid(tmp_path, capsys):
    import joblib

    traj = np.tile([10.0, 20.0, 150.0], (12, 1))
    traj[[3, 4]] = np.nan
    path = tmp_path / "gaps.pkl"
    joblib.dump({"train": {"traj": [traj, traj[:6].copy(), np.tile([1.0, 2.0, 3.0], (5, 1))],
                           "action": [0, 0, 0], "id": ["a", "b", "c"]}}, path)
    assert main(["record", TASK, "--from-kinect", str(path), "--out", str(tmp_path / "ds"), "-q"]) == 0
    assert "note: 4 of 23 frames, in 2 episodes, hold no finite position and are marked invalid" in capsys.readouterr().err


def test_recording_the_same_episodes_twice_warns(tmp_path, capsys):
    out_dir = str(tmp_path / "ds")
    argv = ["record", TASK, "--synthetic", "--subject", "steady", "--episodes", "2", "--seed", "3", "--out", out_dir]
    assert main(argv) == 0
    assert "byte for byte" not in capsys.readouterr().err
    assert main(argv) == 0
    assert "warning: 2 of the 2 episodes are byte for byte ones that" in capsys.readouterr().err
    assert main([*argv[:-3], "4", "--out", out_dir]) == 0  # another seed: new episodes
    assert "byte for byte" not in capsys.readouterr().err
    assert len(load_dataset(out_dir)) == 6


# --- text a manifest must hold, bad input that crashed, and what record and demos report --------
TWO_FRAMES = "t,x,y,z,label\n0,0.5,0,0,0\n0.05,0.5,0,0,11\n"


def test_record_subjects_yaml_cannot_hold_as_they_are_round_trip(tmp_path, capsys):
    csv_path = tmp_path / "demo.csv"
    csv_path.write_text(TWO_FRAMES)
    out_dir = tmp_path / "ds"
    subjects = ["bob\x7f", "a\x85b", "x\u2028y\u2029z\x9f"]
    for subject in subjects:
        assert main(["record", TASK, "--from-csv", str(csv_path), "--allow-partial", "--subject", subject,
                     "--session", subject, "--out", str(out_dir), "-q"]) == 0
    capsys.readouterr()
    assert main(["demos", str(out_dir), "--json"]) == 0
    assert list(json.loads(capsys.readouterr().out)["subjects"]) == sorted(subjects)
    assert [(e.subject, e.session) for e in load_dataset(out_dir)] == [(s, s) for s in subjects]


@pytest.mark.parametrize("option", ["--out", "--subject", "--session", "--frame"])
def test_record_refuses_an_option_that_is_not_unicode_before_writing(tmp_path, capsys, option):
    csv_path = tmp_path / "demo.csv"
    csv_path.write_text(TWO_FRAMES)
    text = os.fsdecode(b"a\xffb")  # how Python hands a command-line argument that is not UTF-8 to the program
    out = {"--out": str(tmp_path / text)}.get(option, str(tmp_path / "ds"))
    argv = ["record", TASK, "--from-csv", str(csv_path), "--allow-partial", "--out", out, "-q"]
    assert main(argv + ([option, text] if option != "--out" else [])) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"aog record: error: {option} '") and "a\\udcffb' is not valid Unicode text" in err
    assert list(tmp_path.iterdir()) == [csv_path]


def test_record_csv_stems_and_kinect_clip_ids_round_trip_or_are_refused(tmp_path, capsys):
    import joblib

    odd = tmp_path / "st\x7fem.csv"
    odd.write_text(TWO_FRAMES)
    assert main(["record", TASK, "--from-csv", str(odd), "--allow-partial", "--out", str(tmp_path / "ds"), "-q"]) == 0
    assert load_dataset(tmp_path / "ds")[0].subject == "st\x7fem"
    bad = tmp_path / os.fsdecode(b"st\xffem.csv")
    bad.write_text(TWO_FRAMES)
    assert main(["record", TASK, "--from-csv", str(bad), "--allow-partial", "--out", str(tmp_path / "x"), "-q"]) == 2
    assert "the file name is not valid UTF-8 text" in capsys.readouterr().err
    pkl = tmp_path / "clips.pkl"
    joblib.dump({"train": {"traj": [np.zeros((3, 3))] * 2, "action": [0, 0], "id": ["id\x7f", "id\x85"]}}, pkl)
    assert main(["record", TASK, "--from-kinect", str(pkl), "--out", str(tmp_path / "k"), "-q"]) == 0
    assert [e.meta for e in load_dataset(tmp_path / "k")] == [{"id": "id\x7f"}, {"id": "id\x85"}]
    joblib.dump({"train": {"traj": [np.zeros((3, 3))], "action": [0], "id": ["id\udcff"]}}, pkl)
    assert main(["record", TASK, "--from-kinect", str(pkl), "--out", str(tmp_path / "k2"), "-q"]) == 2
    assert "train/0: clip id 'id\\udcff' is not valid Unicode text" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "k2").exists()


@pytest.mark.parametrize("action", [2**70, np.uint64(2**63 + 5)])
def test_record_refuses_a_kinect_label_past_int64(tmp_path, capsys, action):
    import joblib

    joblib.dump({"train": {"traj": [np.zeros((3, 3))], "action": [action]}}, tmp_path / "big.pkl")
    assert main(["record", TASK, "--from-kinect", str(tmp_path / "big.pkl"), "--out", str(tmp_path / "o"), "-q"]) == 2
    assert f"train/0: action {int(action)} is out of range" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "old, new, message",
    [
        ('"meta": {"id": "clip0"}', '"meta": 5', r"episode entry 0: meta must be a mapping \(or absent\); got 5"),
        ('"meta": {"id": "clip0"}', '"meta": "abc"', r"episode entry 0: meta must be a mapping .*; got 'abc'"),
        ('"meta": {"id": "clip0"}', '"meta": ["ab", "cd"]', r"episode entry 0: meta must be a mapping"),
        ("format_version: 1\n", "format_version: true\n", r"format version True is not supported"),
    ],
)
def test_demos_refuses_a_hand_edited_manifest(tmp_path, capsys, old, new, message):
    import joblib

    joblib.dump({"train": {"traj": [np.zeros((3, 3))], "action": [0], "id": ["clip0"]}}, tmp_path / "one.pkl")
    assert main(["record", TASK, "--from-kinect", str(tmp_path / "one.pkl"), "--out", str(tmp_path / "ds"), "-q"]) == 0
    manifest = tmp_path / "ds" / MANIFEST_NAME
    assert old in manifest.read_text()
    manifest.write_text(manifest.read_text().replace(old, new))
    capsys.readouterr()
    assert main(["demos", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{manifest}: error: ") and re.search(message, err), err


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("units: cm", "units: [cm]", r"card_making\.layout\.yaml: units must be one of m, cm, mm; got \['cm'\]"),
        ("motion: drawing", "motion: [drawing]", r"action 'draw_lines': unknown motion \['drawing'\]"),
        ("duration: 2.41", "duration: 1e300", r"'duration' must be a number; got '1e300' \(.*write 1\.0e\+300\)"),
        ("duration: 2.41", "duration: 1.0e+300", r"action 'draw_lines' would last .* s, more than 600 s"),
    ],
)
def test_record_synthetic_with_a_malformed_layout_exits_2(tmp_path, capsys, old, new, message):
    layout = (ROOT / "tasks" / "card_making.layout.yaml").read_text()
    assert old in layout
    (tmp_path / "card_making.layout.yaml").write_text(layout.replace(old, new))
    (tmp_path / "card_making.aog").write_text((ROOT / "tasks" / "card_making.aog").read_text())
    assert main(["record", str(tmp_path / "card_making.aog"), "--synthetic", "--episodes", "1",
                 "--out", str(tmp_path / "ds"), "-q"]) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "ds").exists()


@pytest.mark.filterwarnings("error")  # numpy's overflow warnings too
def test_record_csv_times_far_apart_or_absurd(tmp_path, capsys):
    path = tmp_path / "slow.csv"
    path.write_text("t,x,y,z,label\n0,0.5,0,0,0\n1e9,0.5,0,0,11\n")
    assert main(["record", TASK, "--from-csv", str(path), "--allow-partial", "--fps", "1e300",
                 "--out", str(tmp_path / "ds"), "-q"]) == 2  # no wrist tracker samples once in 30 years
    assert "slow.csv: error: the CSV's frames come a median 1e+09 s apart (1e-09 Hz)" in capsys.readouterr().err
    for t in ("1e308", "1.7e308"):
        path.write_text(f"t,x,y,z,label\n0,0.5,0,0,0\n{t},0.5,0,0,11\n")
        assert main(["record", TASK, "--from-csv", str(path), "--allow-partial", "--out", str(tmp_path / "x")]) == 2
        assert f"slow.csv:3: error: column 't': '{t}' is out of range: t is in seconds" in capsys.readouterr().err
    path.write_text("t,x,y,z,label\n0,1e300,0,0,0\n")
    assert main(["record", TASK, "--from-csv", str(path), "--allow-partial", "--out", str(tmp_path / "x")]) == 2
    assert "slow.csv:2: error: column 'x': '1e300' is out of range" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_record_and_demos_report_the_same_duration(tmp_path, capsys):
    path = tmp_path / "clips.csv"
    rows = [f"{i / 20:.2f},0.5,0,{i / 100},take_card,{e}" for e in "ab" for i in range(10)]
    path.write_text("t,x,y,z,label,episode\n" + "\n".join(rows) + "\n")
    assert main(["record", TASK, "--from-csv", str(path), "--kind", "action", "--out", str(tmp_path / "ds")]) == 0
    assert "(20 frames, 1.0 s)" in capsys.readouterr().out  # 2 clips of 10 frames at 20 Hz
    assert main(["demos", str(tmp_path / "ds")]) == 0
    assert "2 episodes, 20 frames, 1.0 s at 20 Hz" in capsys.readouterr().out


def test_a_csv_s_rate_comes_from_its_times_and_skipped_rows_become_lost_frames(tmp_path, capsys):
    """A 30 Hz CSV was recorded as 20 Hz after one warning; rows a tracker left out joined the
    frames on each side of the gap; times in ms were recorded as 77301 s of data."""
    rows = [0, 1, 2, 3, 6, 7, 8, 9]  # frames 4 and 5 left out
    jitter = [0.0, 0.0002, -0.0003, 0.0001, 0.0, -0.0002, 0.0003, 0.0]
    path = tmp_path / "k30.csv"
    path.write_text("t,x,y,z,label\n" + "".join(f"{f / 30 + j:.4f},0.5,0.1,{0.8 + 0.01 * f},0\n"
                                                 for f, j in zip(rows, jitter)))
    assert main(["record", TASK, "--from-csv", str(path), "--kind", "action", "--out", str(tmp_path / "ds")]) == 0
    err = capsys.readouterr().err
    assert "note: the CSV's times give 30 Hz" in err and "note: 2 frames missing from the CSV's times" in err
    assert "marked invalid by the CSV's 'valid' column" not in err  # the CSV marked none
    ds = load_dataset(tmp_path / "ds")
    assert ds.manifest["fps"] == 30.0
    (ep,) = ds
    assert ep.frames == 10 and ep.valid.tolist() == [True] * 4 + [False] * 2 + [True] * 4
    np.testing.assert_allclose(ep.timestamps[4:6], [rows[3] / 30 + jitter[3] + k / 30 for k in (1, 2)])
    ms = tmp_path / "ms.csv"
    ms.write_text("t,x,y,z,label\n" + "".join(f"{1000 * f / 30:.3f},0.5,0.1,0.8,0\n" for f in range(6)))
    for extra in ([], ["--fps", "30"]):
        assert main(["record", TASK, "--from-csv", str(ms), "--kind", "action", "--out", str(tmp_path / "m"),
                     *extra]) == 2
        assert "milliseconds, give seconds" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()
    assert main(["record", TASK, "--from-csv", str(path), "--kind", "action", "--fps", "20",
                 "--out", str(tmp_path / "d20")]) == 0  # asked for: a warning, and the times left as they are
    assert "does not match 20 Hz (--fps)" in capsys.readouterr().err and load_dataset(tmp_path / "d20")[0].frames == 8
    ms20 = tmp_path / "ms20.csv"  # 20 Hz in ms, into that 20 Hz dataset: refused too, not 450 s of data
    ms20.write_text("t,x,y,z,label\n" + "".join(f"{50 * f},0.5,0.1,0.8,0\n" for f in range(8)))
    assert main(["record", TASK, "--from-csv", str(ms20), "--kind", "action", "--out", str(tmp_path / "d20")]) == 2
    assert "milliseconds, give seconds" in capsys.readouterr().err and len(load_dataset(tmp_path / "d20")) == 1
    path.write_text("t,x,y,z,label\n" + "".join(f"{f / 30:.4f},0.5,0.1,0.8,0\n" for f in (0, 1, 2, 3, 5000, 5001)))
    assert main(["record", TASK, "--from-csv", str(path), "--kind", "action", "--out", str(tmp_path / "d30")]) == 0
    assert "warning: 1 gap of more than 60 s in the CSV's times is left as recorded" in capsys.readouterr().err


def test_a_csv_slower_than_one_hz_is_refused_and_one_frame_per_episode_is_recorded_at_20_hz(tmp_path, capsys):
    slow = tmp_path / "slow.csv"
    slow.write_text("t,x,y,z,label\n" + "".join(f"{1.5 * f},0.5,0.1,0.8,0\n" for f in range(6)))  # 0.67 Hz
    assert main(["record", TASK, "--from-csv", str(slow), "--kind", "action", "--out", str(tmp_path / "s")]) == 2
    assert "come a median 1.5 s apart (0.6667 Hz): if its t column is in milliseconds" in capsys.readouterr().err
    single = tmp_path / "single.csv"  # one row per episode: no interval to read a rate from
    single.write_text("t,x,y,z,label,episode\n0,0.5,0.1,0.8,0,a\n3,0.5,0.1,0.8,0,b\n")
    assert main(["record", TASK, "--from-csv", str(single), "--kind", "action", "--out", str(tmp_path / "o")]) == 0
    assert load_dataset(tmp_path / "o").manifest["fps"] == 20.0


def test_a_fast_trackers_milliseconds_written_as_seconds_are_refused_by_the_motion(tmp_path, capsys):
    """A 1 kHz tracker logged in ms reads as 1 Hz (t = 0, 1, 2, ...): it was recorded as 1 Hz data."""
    ms = tmp_path / "khz.csv"  # a wrist at 0.5 m/s, sampled every millisecond, times in ms
    ms.write_text("t,x,y,z,label\n" + "".join(f"{f},{0.5 + 0.0005 * f:.4f},0.1,0.8,0\n" for f in range(200)))
    assert main(["record", TASK, "--from-csv", str(ms), "--kind", "action", "--out", str(tmp_path / "k")]) == 2
    err = capsys.readouterr().err
    assert "the CSV's times give 1 Hz, and at that rate the wrist would move slower than 0.05 cm/s 95 % of" in err
    assert "confirm it with --fps 1" in err and not (tmp_path / "k").exists()
    slow = tmp_path / "slow.csv"  # a true 2 Hz sensor: the wrist moves 20 cm a frame, 0.4 m/s
    slow.write_text("t,x,y,z,label\n" + "".join(f"{f / 2},{0.5 + 0.2 * (f % 2)},0.1,0.8,0\n" for f in range(20)))
    assert main(["record", TASK, "--from-csv", str(slow), "--kind", "action", "--out", str(tmp_path / "s")]) == 0
    assert load_dataset(tmp_path / "s").manifest["fps"] == 2.0
    capsys.readouterr()
    assert main(["record", TASK, "--from-csv", str(ms), "--kind", "action", "--fps", "1",
                 "--out", str(tmp_path / "k")]) == 0  # confirmed: recorded as it says
    assert load_dataset(tmp_path / "k").manifest["fps"] == 1.0
    assert main(["record", TASK, "--from-csv", str(ms), "--kind", "action", "--out", str(tmp_path / "k")]) == 0
    assert len(load_dataset(tmp_path / "k")) == 2  # added to a 1 Hz dataset: its rate confirms the times


def test_fill_gaps_against_a_loop_over_the_readings():
    from envs.episode import Episode
    from envs.importers import MAX_FILL_SECONDS, fill_gaps

    rng = np.random.default_rng(3)
    for _ in range(30):
        fps = float(rng.choice([20.0, 30.0, 90.0]))
        steps = rng.choice([1, 1, 1, 2, 3, 7], size=rng.integers(2, 30)) + rng.uniform(-0.2, 0.2, size=1)
        t = np.concatenate([[5.0], 5.0 + np.cumsum(steps) / fps])
        labels = np.sort(rng.integers(0, 3, size=len(t)))
        ep = Episode(np.ones((len(t), 1, 3)), labels, np.ones(len(t), bool), t)
        stamps, marks, valid = [t[0]], [labels[0]], [True]
        for i in range(1, len(t)):
            gap = (t[i] - t[i - 1]) * fps
            if gap > 1.5 and t[i] - t[i - 1] <= MAX_FILL_SECONDS:
                for k in range(1, max(int(np.rint(gap)) - 1, 1) + 1):
                    stamps.append(t[i - 1] + k / fps)
                    marks.append(labels[i] if k / fps > t[i] - stamps[-1] else labels[i - 1])
                    valid.append(False)
            stamps.append(t[i])
            marks.append(labels[i])
            valid.append(True)
        out, added, too_long = fill_gaps(ep, fps)
        np.testing.assert_allclose(out.timestamps, stamps)
        assert out.labels.tolist() == marks and out.valid.tolist() == valid and too_long == 0
        assert added == len(stamps) - len(t)
        assert np.isnan(out.positions[~out.valid]).all() and (np.diff(out.timestamps) > 0).all()
    long = Episode(np.ones((2, 1, 3)), [0, 0], [True, True], [0.0, 2 * MAX_FILL_SECONDS])
    assert fill_gaps(long, 20.0)[1:] == (0, 1)


def test_record_notes_csv_frames_marked_invalid_in_the_words_of_the_csv(tmp_path, capsys):
    path = tmp_path / "gaps.csv"
    path.write_text("t,x,y,z,label,valid\n0,0.5,0,0,0,1\n0.05,0.5,0,0,0,0\n0.1,,,,0,0\n0.15,0.5,0,0,0,1\n")
    assert main(["record", TASK, "--from-csv", str(path), "--kind", "action", "--out", str(tmp_path / "ds")]) == 0
    err = capsys.readouterr().err
    assert "note: 2 of 4 frames, in 1 episode, are marked invalid by the CSV's 'valid' column" in err
    assert "finite" not in err and "(0, 0, 0)" not in err
    path.write_text("t,x,y,z,label,valid\n0,0.5,0,0,0,1\n0.05,0,0,0,0,1\n0.1,0,0,0,0,1\n0.15,0.5,0,0,0,1\n")
    assert main(["record", TASK, "--from-csv", str(path), "--kind", "action", "--out", str(tmp_path / "d2")]) == 0
    err = capsys.readouterr().err
    assert "note: 2 frames marked valid are at exactly (0, 0, 0); training, evaluation and the online pipeline" in err


def test_demos_plot_legend_of_many_actions_stays_on_the_figure(tmp_path, monkeypatch):
    from aog.commands import demos
    from envs.dataset import load_dataset, open_writer
    from taskgraph import atomic

    task = tmp_path / "wide.aog"
    task.write_text("task wide\n" + "".join(f"action step_number_{i}\n" for i in range(40)) + "goal <- "
                    + " & ".join(f"step_number_{i}" for i in range(40)) + "\n")
    graph = tg.load(task)
    rng = np.random.default_rng(0)
    with open_writer(tmp_path / "ds", graph) as writer:
        for label in range(40):
            writer.append(Episode(rng.normal(size=(6, 3)), np.full(6, label), np.ones(6, bool), np.arange(6) / 20,
                                  kind="action"))
    figures = []
    monkeypatch.setattr(atomic, "save_figure", lambda fig, path, dpi: figures.append(fig))
    demos.plot_dataset(load_dataset(tmp_path / "ds"), tmp_path / "wide.png")
    (fig,) = figures
    fig.canvas.draw()
    (legend,) = fig.legends
    box, page = legend.get_window_extent(), fig.bbox
    assert len(legend.get_texts()) == 40
    assert page.y0 <= box.y0 and box.y1 <= page.y1 and page.x0 <= box.x0 and box.x1 <= page.x1


@pytest.mark.parametrize("seed, message", [(str(2**64), "expected an integer in 0..9223372036854775807 (2**63 - 1)"),
                                           ("-1", "expected an integer >= 0")])
def test_record_refuses_a_seed_the_other_commands_refuse(tmp_path, capsys, seed, message):
    with pytest.raises(SystemExit) as info:
        main(["record", TASK, "--synthetic", "--episodes", "1", "--seed", seed, "--out", str(tmp_path / "d")])
    assert info.value.code == 2 and f"argument --seed: {message}" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_record_refuses_an_out_folder_holding_a_control_character(tmp_path, capsys):
    out = str(tmp_path) + "/\x1b[2Jd"
    assert main(["record", TASK, "--synthetic", "--episodes", "1", "--out", out]) == 2
    assert "--out" in (err := capsys.readouterr().err) and "holds a control character" in err
    assert not any(tmp_path.iterdir())
