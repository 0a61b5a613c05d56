"""Importers: the public Kinect dataset (actor A) and the CSV format, with every bad-CSV case."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from envs.dataset import DatasetError, validate_episode
from envs.importers import KINECT_FPS, import_csv, import_kinect


# --- Kinect -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def kinect_raw(kinect_path):
    import joblib

    return joblib.load(kinect_path)


@pytest.mark.data
@pytest.mark.parametrize("split, count", [("train", 544), ("valid", 60)])
def test_kinect_actor_a(kinect_path, kinect_raw, card_graph, split, count):
    start = time.perf_counter()
    episodes = import_kinect(kinect_path, split)
    elapsed = time.perf_counter() - start
    assert len(episodes) == count
    raw = kinect_raw[split]
    for i, (episode, traj, action, clip_id) in enumerate(zip(episodes, raw["traj"], raw["action"], raw["id"])):
        frames = len(traj)
        assert episode.positions.shape == (frames, 1, 3) and episode.positions.dtype == np.float32
        # cm -> m: the float32 result of a float64 division, so within one float32 rounding of traj / 100
        np.testing.assert_allclose(episode.positions[:, 0, :], np.asarray(traj, np.float64) / 100.0, rtol=6e-8)
        assert np.array_equal(episode.timestamps, np.arange(frames) / 20.0)
        assert np.all(episode.labels == action) and episode.valid.all()
        assert (episode.subject, episode.session, episode.kind) == ("actorA", split, "action")
        assert episode.source == f"kinect:{kinect_path.name}#{split}/{i}"
        assert episode.meta == {"id": clip_id}
        validate_episode(card_graph, episode)
    # metres now: a table-top workspace within about 1 m of the camera
    everything = np.concatenate([e.positions[:, 0] for e in episodes])
    assert np.abs(everything).max() < 1.5 and everything[:, 2].min() > 0.3
    assert KINECT_FPS == 20.0
    print(f"import_kinect({split}): {len(episodes)} episodes in {elapsed:.3f} s")


@pytest.mark.data
def test_kinect_file_has_no_test_split(kinect_path):
    with pytest.raises(DatasetError, match=r"no split 'test' in this file \(it has: train, valid\)"):
        import_kinect(kinect_path, "test")


def _fake_kinect(tmp_path, data):
    import joblib

    path = tmp_path / "fake.pkl"
    joblib.dump(data, path)
    return path


def test_kinect_test_split_is_actor_b(tmp_path):
    traj = np.array([[1.0, 2.0, 80.0], [1.5, 2.0, 79.0]], np.float32)
    path = _fake_kinect(tmp_path, {"test": {"traj": [traj], "action": [np.int64(5)], "id": ["5_1.p"]}})
    (episode,) = import_kinect(path, "test")
    assert episode.subject == "actorB" and episode.session == "test"
    assert np.allclose(episode.positions[:, 0], traj / 100.0)
    assert episode.source == "kinect:fake.pkl#test/0"


@pytest.mark.parametrize(
    "data, message",
    [
        ([1, 2], r"expected a dict of splits; got list"),
        ({"train": {"traj": []}}, r"split 'train' must be a dict with lists 'traj' and 'action'"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": [1, 2]}},
         r"split 'train' has 1 trajectories, 2 actions and 1 ids; they must match"),
        ({"train": {"traj": [np.zeros((3, 2))], "action": [1]}},
         r"train/0: trajectory must be \(T, 3\) with T >= 1; got \(3, 2\)"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": ["cut"]}},
         r"train/0: action must be one integer label per clip; got str 'cut'"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": [3.5]}},
         r"train/0: action must be one integer label per clip; got float 3.5"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": [np.float64("nan")]}},
         r"train/0: action must be one integer label per clip; got float64 nan"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": [np.full(3, 9)]}},  # a label per frame
         r"train/0: action must be one integer label per clip; got an array of shape \(3,\)$"),
        ({"train": {"traj": [], "action": []}}, r"fake.pkl: error: the 'train' split holds no clips"),
        ({"train": {"traj": 5, "action": [1]}}, r"split 'train': 'traj' must be a list; got int"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": None}}, r"split 'train': 'action' must be a list; got NoneType"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": [1], "id": 7}}, r"split 'train': 'id' must be a list; got int"),
        ({"train": {"traj": [np.zeros((3, 3), complex)], "action": [1]}},
         r"train/0: trajectory must hold real numbers; got dtype complex128"),
        ({"train": {"traj": [np.full((3, 3), np.nan)], "action": [1]}},
         r"train/0: no frame of the trajectory holds a finite position"),
        ({"train": {"traj": [np.full((3, 3), 1e300)], "action": [1]}}, r"train/0: a position of 1e\+300 cm is out of range"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": [2**70]}},
         r"train/0: action 1180591620717411303424 is out of range: labels are 64-bit integers"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": [np.uint64(2**63 + 5)]}},
         r"train/0: action 9223372036854775813 is out of range"),
        ({"train": {"traj": [np.zeros((3, 3))], "action": [1], "id": ["id\udcff"]}},
         r"train/0: clip id 'id\\udcff' is not valid Unicode text"),
    ],
)
def test_kinect_bad_structure(tmp_path, data, message):
    with pytest.raises(DatasetError, match=message):
        import_kinect(_fake_kinect(tmp_path, data), "train")


def test_kinect_ids_as_bytes_are_text_and_a_file_in_metres_is_warned_about(tmp_path):
    traj = np.array([[10.0, 20.0, 80.0], [11.0, 20.0, 79.0]])
    path = _fake_kinect(tmp_path, {"train": {"traj": [traj], "action": [5], "id": [b"5_1.p.detect3"]}})
    (episode,) = import_kinect(path, "train")
    assert episode.meta["id"] == "5_1.p.detect3"
    path = _fake_kinect(tmp_path, {"train": {"traj": [traj / 100], "action": [5]}})
    with pytest.warns(UserWarning, match=r"split 'train': the wrist's median distance from the camera is 0.826 cm "
                                         r"\(about 80 cm in the public recordings\).*is this one in metres\?"):
        import_kinect(path, "train")


def test_kinect_labels_at_the_ends_of_int64_are_kept_for_the_validator(tmp_path):
    ends = [int(np.iinfo(np.int64).min), int(np.iinfo(np.int64).max)]
    path = _fake_kinect(tmp_path, {"train": {"traj": [np.full((3, 3), 50.0)] * 2, "action": ends}})  # 87 cm away
    assert [int(e.labels[0]) for e in import_kinect(path, "train")] == ends


def test_kinect_bad_file(tmp_path):
    with pytest.raises(DatasetError, match=r"missing\.pkl: error: no such file"):
        import_kinect(tmp_path / "missing.pkl", "train")
    (tmp_path / "junk.pkl").write_bytes(b"this is not a pickle")
    with pytest.raises(DatasetError, match=r"junk\.pkl: error: cannot read it as a joblib pickle"):
        import_kinect(tmp_path / "junk.pkl", "train")
    with pytest.raises(DatasetError, match=r"unknown split 'dev'; expected one of: train, valid, test"):
        import_kinect(tmp_path / "junk.pkl", "dev")


# --- CSV --------------------------------------------------------------------------------------
def write_csv(tmp_path, text, name="demo.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("units, scale", [("m", 1.0), ("cm", 0.01), ("mm", 0.001)])
def test_csv_units(tmp_path, card_graph, units, scale):
    path = write_csv(tmp_path, "t,x,y,z,label\n0.0,10,20,30,take_card\n0.05,11,21,31,0\n")
    (episode,) = import_csv(path, card_graph, units=units, kind="action")
    expected = np.array([[10, 20, 30], [11, 21, 31]], np.float64) * scale
    np.testing.assert_allclose(episode.positions[:, 0], expected, rtol=1e-7)  # float32 storage
    assert episode.positions.dtype == np.float32
    assert np.array_equal(episode.timestamps, [0.0, 0.05])


def test_csv_names_ints_and_episode_column(tmp_path, card_graph):
    text = (
        "episode,label,t,x,y,z,comment\n"  # any column order; extra columns are ignored
        "b,take_card,0.0,0,0,0,first\n"
        "b,11,0.1,0,0,1,\n"
        "a, 4 ,5.0,1,1,1,\n"
        "b,bring_back,0.2,0,0,2,\n"
        "a,take_scissors,5.1,1,1,2,\n"
    )
    episodes = import_csv(write_csv(tmp_path, text), card_graph, subject="me", session="s", kind="action")
    assert [e.source for e in episodes] == ["csv:demo.csv#b", "csv:demo.csv#a"]  # order of first appearance
    b, a = episodes
    assert b.labels.tolist() == [0, 11, 11] and a.labels.tolist() == [4, 4]
    assert b.positions[:, 0, 2].tolist() == [0, 1, 2]
    assert a.timestamps.tolist() == [5.0, 5.1]
    assert (b.subject, b.session, b.kind) == ("me", "s", "action")


def test_csv_defaults_and_valid_column(tmp_path, card_graph):
    text = "t,x,y,z,label,valid\n0,1,1,1,0,1\n0.05,,,,0,0\n0.1,nan,nan,nan,0,false\n0.15,1,1,2,0,true\n"
    (episode,) = import_csv(write_csv(tmp_path, text, "alice.csv"), card_graph)
    assert episode.subject == "alice" and episode.kind == "task" and episode.source == "csv:alice.csv"
    assert episode.valid.tolist() == [True, False, False, True]
    assert np.isnan(episode.positions[1:3]).all()


def test_csv_valid_flags_in_any_case(tmp_path, card_graph):
    text = "t,x,y,z,label,valid\n0,1,1,1,0,TRUE\n0.05,,,,0,FALSE\n0.1,1,1,2,0,True\n0.15,,,,0,False\n"
    (episode,) = import_csv(write_csv(tmp_path, text), card_graph)  # as spreadsheets write them
    assert episode.valid.tolist() == [True, False, True, False]


@pytest.mark.parametrize("units, near, far", [("cm", "9e5", "2e6"), ("mm", "9e6", "2e7"), ("m", "9e3", "2e4")])
def test_csv_range_is_checked_in_metres_whatever_the_units(tmp_path, card_graph, units, near, far):
    (episode,) = import_csv(write_csv(tmp_path, f"t,x,y,z,label\n0,{near},0,0,0\n"), card_graph, units=units)
    assert episode.positions[0, 0, 0] == pytest.approx(9e3, rel=1e-6)  # 9 km: within the 10 km limit
    with pytest.raises(DatasetError, match=rf"column 'x': '{far}' is out of range: 2e\+04 m is more than 10000 m "
                                           rf"from the origin \(x,y,z are in {units}\)"):
        import_csv(write_csv(tmp_path, f"t,x,y,z,label\n0,{far},0,0,0\n"), card_graph, units=units)


def test_csv_frame_rate_snaps_to_whole_hz_only_within_one_percent():
    from types import SimpleNamespace

    from envs.importers import csv_frame_rate

    def rate(step):
        return csv_frame_rate([SimpleNamespace(timestamps=np.arange(10) * step)])

    assert rate(1 / 29.8) == 30.0 and rate(0.0503) == 20.0  # jitter within 1 %
    assert rate(0.0515) == 19.42 and rate(0.07) == 14.29  # further off: the rate itself, to 4 digits
    assert rate(1 / 29.6) == 29.6 and csv_frame_rate([SimpleNamespace(timestamps=np.zeros(1))]) is None


def test_fill_gaps_fills_up_to_sixty_seconds_and_leaves_the_episode_alone():
    from envs.episode import Episode
    from envs.importers import MAX_FILL_SECONDS, fill_gaps

    def gap(seconds):
        return Episode(np.ones((2, 1, 3)), [0, 0], [True, True], [0.0, seconds], meta={"note": "x"})

    ep = gap(MAX_FILL_SECONDS)  # exactly 60 s: filled, and not reported as left
    out, added, too_long = fill_gaps(ep, 20.0)
    assert (added, too_long) == (1199, 0) and out.frames == 1201
    out.meta["changed"] = True  # the filled episode's meta is its own
    assert ep.meta == {"note": "x"} and ep.frames == 2
    assert fill_gaps(gap(MAX_FILL_SECONDS + 0.1), 20.0)[1:] == (0, 1)
    assert fill_gaps(gap(0.075), 20.0)[1] == 0  # exactly 1.5 periods: not a gap
    assert fill_gaps(gap(0.076), 20.0)[1] == 1


def test_csv_with_bom_and_blank_lines(tmp_path, card_graph):
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufeffT, X ,y,z,Label\n\n0,0,0,0,0\n\n".encode("utf-8"))
    (episode,) = import_csv(path, card_graph)
    assert episode.frames == 1


@pytest.mark.parametrize("sep", [";", "\t"])
def test_csv_separated_by_semicolons_or_tabs(tmp_path, card_graph, sep):
    # the separator is read from the header: spreadsheets in some locales save ';', others a tab
    rows = ["t,x,y,z,label,episode", "0,0.5,1,2,take_card,a", "0.05,0.5,1,3,take_card,a"]
    path = tmp_path / "sheet.csv"
    path.write_bytes(("\ufeff" + "\n".join(r.replace(",", sep) for r in rows) + "\n").encode("utf-8"))
    (episode,) = import_csv(path, card_graph, kind="action")
    assert episode.positions[:, 0].tolist() == [[0.5, 1, 2], [0.5, 1, 3]] and episode.source == "csv:sheet.csv#a"
    path.write_text("t;x;y;z;label\n0;0,5;1;2;take_card\n")  # a decimal comma
    with pytest.raises(DatasetError, match=r"sheet\.csv:2: error: column 'x': '0,5' is not a number; write the "
                                           r"decimal mark as '\.'"):
        import_csv(path, card_graph)


@pytest.mark.parametrize(
    "text, message",
    [
        ("t,x,y,z,label\n0,0,0,0,0\n0.05,nan,0,0,0\n",
         r"demo\.csv:3: error: column 'x': 'nan' is not finite; drop the row or add a 'valid' column with 0"),
        ("t,x,y,z,label\n0,0,0,inf,0\n", r"demo\.csv:2: error: column 'z': 'inf' is not finite"),
        ("t,x,z,lbl\n0,0,0,0\n",
         r"demo\.csv:1: error: missing column\(s\) y, label; the header must name t,x,y,z,label \(optionally also "
         r"episode and valid\); found t,x,z,lbl"),
        ("t,x,y,z,label\n0,0,0,0,take_cake\n",
         r"demo\.csv:2: error: label 'take_cake': 'take_cake' is not an action of task 'card_making'; expected one "
         r"of: take_card \(=0\)"),
        ("t,x,y,z,label\n0,0,0,0,12\n", r"demo\.csv:2: error: label '12': '12' is not an action of task"),
        ("t,x,y,z,label\n0,0,0,0,0\n0.1,0,0,0,0\n0.1,0,0,0,0\n",
         r"demo\.csv:4: error: t=0\.1 is not after the previous row's t=0\.1 \(line 3\); times must strictly "
         r"increase"),
        ("t,x,y,z,label,episode\n0,0,0,0,0,a\n5,0,0,0,0,b\n1,0,0,0,0,a\n0.5,0,0,0,0,a\n",
         r"demo\.csv:5: error: t=0\.5 is not after the previous row's t=1 \(line 4\) in episode 'a'"),
        ("t,x,y,z,label\nnan,0,0,0,0\n", r"demo\.csv:2: error: column 't': 'nan' is not a finite time"),
        ("t,x,y,z,label\n0,zero,0,0,0\n", r"demo\.csv:2: error: column 'x': 'zero' is not a number"),
        ("t,x,y,z,label\n0,0,0,0\n", r"demo\.csv:2: error: expected 5 fields as in the header; found 4"),
        ("t,x,y,z,label,valid\n0,0,0,0,0,maybe\n", r"demo\.csv:2: error: column 'valid': 'maybe' is not 1/0"),
        ("t,x,y,z,label,t\n0,0,0,0,0,1\n", r"demo\.csv:1: error: duplicate column\(s\): t"),
        ("", r"demo\.csv: error: the file is empty; expected a header row t,x,y,z,label"),
        ("t,x,y,z,label\n", r"demo\.csv: error: no data rows after the header"),
        ("t,x,y,z,label\n0,1e300,0,0,0\n",
         r"demo\.csv:2: error: column 'x': '1e300' is out of range: 1e\+300 m is more than 10000 m from the origin"),
        ("t,x,y,z,label\n0,0,-2e4,0,0\n", r"demo\.csv:2: error: column 'y': '-2e4' is out of range: 2e\+04 m"),
        ("t,x,y,z,label\n0,0,0,0,0\n1e308,0,0,0,0\n",
         r"demo\.csv:3: error: column 't': '1e308' is out of range: t is in seconds, at most 1e\+10"),
        ("t,x,y,z,label\n-1.7e308,0,0,0,0\n", r"demo\.csv:2: error: column 't': '-1.7e308' is out of range"),
        ("t,x,y,z,label\n1_0,0,0,0,0\n", r"demo\.csv:2: error: column 't': '1_0' is not a number"),
        ("t,x,y,z,label\n0,0,1_000.5,0,0\n", r"demo\.csv:2: error: column 'y': '1_000.5' is not a number"),
        ("t,x,y,z,label\n0,\u0663,0,0,0\n", r"demo\.csv:2: error: column 'x': '\u0663' is not a number"),
        ("t,x,y,z,label\n0,0,0,0,\u00b2\n",
         r"demo\.csv:2: error: label '\u00b2': '\u00b2' is not an action of task 'card_making'"),
        ("t,x,y,z,label\n0,0,0,0,\u0661\n",
         r"demo\.csv:2: error: label '\u0661': '\u0661' is not an action of task 'card_making'"),
        ("t,x,y,z,label\n0,0,0,0,-1\n", r"demo\.csv:2: error: label '-1': '-1' is not an action of task"),
        ("t,x,y,z,label\n0,0,0,0,3.5\n", r"demo\.csv:2: error: label '3.5': '3.5' is not an action of task"),
        ("t,x,y,z,label\n0,0,0,0,3e0\n", r"demo\.csv:2: error: label '3e0': '3e0' is not an action of task"),
        ("t,x,y,z,label\n0,.1,.2,.3,0\n0.05,,.2,.3,0\n", r"demo\.csv:3: error: column 'x': '' is not a number"),
        ("t,x,y,z,label,valid\n0,.1,.2,.3,0,1\n0.05,.1,,.3,0,TRUE\n", r"demo\.csv:3: error: column 'y': ''"),
    ],
)
def test_bad_csv(tmp_path, card_graph, text, message):
    with pytest.raises(DatasetError, match=message):
        import_csv(write_csv(tmp_path, text), card_graph)


def test_integral_float_labels_are_the_integer_labels(tmp_path, card_graph):
    """numpy and pandas save integer labels as floats once a column has a gap: 3.0 is label 3."""
    (episode,) = import_csv(write_csv(tmp_path, "t,x,y,z,label,valid\n0,0,0,0,3.0,1.0\n0.05,0,0,0,3.,0.0\n"),
                            card_graph)
    assert episode.labels.tolist() == [3, 3] and episode.labels.dtype == np.int64
    assert episode.valid.tolist() == [True, False]  # a valid column of floats too
    traj = np.array([[1.0, 2.0, 80.0], [1.5, 2.0, 79.0]])
    path = _fake_kinect(tmp_path, {"train": {"traj": [traj, traj, traj],
                                             "action": [np.float64(5.0), 7.0, np.float32(2.0)]}})
    assert [e.labels.tolist() for e in import_kinect(path, "train")] == [[5, 5], [7, 7], [2, 2]]


@pytest.mark.filterwarnings("error")  # no numpy overflow warning either
def test_csv_in_range_values_and_a_huge_one_in_an_invalid_row_are_kept(tmp_path, card_graph):
    text = "t,x,y,z,label,valid\n0,1e4,0,-1e4,0,1\n0.05,1e300,0,0,0,0\n1e10,0,0,0,0,1\n"
    (episode,) = import_csv(write_csv(tmp_path, text), card_graph)
    assert episode.positions[0, 0].tolist() == [1e4, 0, -1e4] and np.isinf(episode.positions[1, 0, 0])
    assert episode.timestamps.tolist() == [0, 0.05, 1e10] and episode.valid.tolist() == [True, False, True]


def test_csv_and_kinect_file_names_that_are_not_utf8_are_refused(tmp_path, card_graph):
    path = write_csv(tmp_path, "t,x,y,z,label\n0,0,0,0,0\n", name="st\udcffem.csv")  # the bytes st\xffem.csv
    with pytest.raises(DatasetError, match=r"st\\xffem\.csv: error: the file name is not valid UTF-8 text; rename"):
        import_csv(path, card_graph)
    path = _fake_kinect(tmp_path, {"train": {"traj": [np.zeros((3, 3))], "action": [1]}}).rename(tmp_path / "k\udcff.pkl")
    with pytest.raises(DatasetError, match=r"k\\xff\.pkl: error: the file name is not valid UTF-8 text"):
        import_kinect(path, "train")


def test_csv_bad_arguments(tmp_path, card_graph):
    path = write_csv(tmp_path, "t,x,y,z,label\n0,0,0,0,0\n")
    with pytest.raises(DatasetError, match=re.escape("unknown units 'inch'; expected one of: m, cm, mm")):
        import_csv(path, card_graph, units="inch")
    with pytest.raises(DatasetError, match=r"kind must be one of \('task', 'action'\); got 'clip'"):
        import_csv(path, card_graph, kind="clip")
    with pytest.raises(DatasetError, match=r"nope\.csv: error: cannot read it"):
        import_csv(tmp_path / "nope.csv", card_graph)
    (tmp_path / "latin.csv").write_bytes(b"t,x,y,z,label\n0,0,0,0,caf\xe9\n")
    with pytest.raises(DatasetError, match=r"latin\.csv: error: not UTF-8 text"):
        import_csv(tmp_path / "latin.csv", card_graph)


def test_a_test_split_spelled_otherwise_is_named_when_valid_stands_in(tmp_path):
    from predictor.reproduce import _import_splits

    clip = {"traj": [np.array([[10.0, 20.0, 80.0], [11.0, 20.0, 79.0]])], "action": [5]}
    path = _fake_kinect(tmp_path, {"train": clip, "valid": clip, "TEST": clip})
    with pytest.warns(UserWarning, match=r"no split 'test' \(the file has TEST besides train and valid\): "
                                         "evaluating on valid"):
        assert _import_splits(path)[2] is None


def test_the_cli_shows_an_importers_warning_as_one_line(tmp_path, capsys):
    from aog.cli import main

    from ..conftest import CARD_TASK

    traj = np.array([[10.0, 20.0, 80.0], [11.0, 20.0, 79.0], [12.0, 20.0, 78.0]]) / 100  # metres
    path = _fake_kinect(tmp_path, {"train": {"traj": [traj], "action": [0]}})
    assert main(["record", str(CARD_TASK), "--from-kinect", str(path), "--out", str(tmp_path / "ds"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "aog: warning: " in err and "is this one in metres?" in err and "UserWarning" not in err
