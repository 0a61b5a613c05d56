"""Refusals and edge rules of the importers that test_importers.py leaves unchecked."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from envs.dataset import DatasetError
from envs.importers import MIN_MEDIAN_KINECT_CM, fill_gaps, import_csv, import_kinect


def _fake_kinect(tmp_path, data, name="fake.pkl"):
    import joblib

    path = tmp_path / name
    joblib.dump(data, path)
    return path


def _clip(cm):
    return np.array([[0.0, 0.0, cm], [0.0, 0.0, cm]])


def test_a_huge_position_beside_a_lost_frame_is_out_of_range(tmp_path):
    traj = np.array([[np.nan, np.nan, np.nan], [1e300, 0.0, 80.0]])
    path = _fake_kinect(tmp_path, {"train": {"traj": [traj], "action": [5]}})
    with pytest.raises(DatasetError, match=r"train/0: a position of 1e\+300 cm is out of range \(more than 100000 cm"):
        import_kinect(path, "train")


def test_a_position_just_inside_the_range_is_kept(tmp_path):
    traj = np.array([[np.nan, np.nan, np.nan], [1e5, 0.0, 80.0], [10.0, 20.0, 80.0]])
    path = _fake_kinect(tmp_path, {"train": {"traj": [traj], "action": [5]}})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (episode,) = import_kinect(path, "train")
    assert episode.valid.tolist() == [False, True, True]


@pytest.mark.parametrize("action, shown", [(True, "bool True"), (np.bool_(False), "bool False")])
def test_a_bool_action_label_is_refused(tmp_path, action, shown):
    path = _fake_kinect(tmp_path, {"train": {"traj": [_clip(80.0)], "action": [action]}})
    with pytest.raises(DatasetError, match=f"train/0: action must be one integer label per clip; got {shown}"):
        import_kinect(path, "train")


def test_a_zero_frame_trajectory_is_refused(tmp_path):
    path = _fake_kinect(tmp_path, {"train": {"traj": [_clip(80.0), np.zeros((0, 3))], "action": [5, 5]}})
    with pytest.raises(DatasetError, match=r"train/1: trajectory must be \(T, 3\) with T >= 1; got \(0, 3\)"):
        import_kinect(path, "train")


@pytest.mark.parametrize("reach_cm", [5.0, MIN_MEDIAN_KINECT_CM - 0.5])
def test_a_wrist_metres_away_read_as_cm_is_warned_about(tmp_path, reach_cm):
    # a file in metres whose wrist is 5 m from the camera reads 5 "cm": still far too near
    path = _fake_kinect(tmp_path, {"train": {"traj": [_clip(reach_cm)], "action": [5]}})
    with pytest.warns(UserWarning, match="is this one in metres"):
        import_kinect(path, "train")


def test_the_units_warning_goes_by_the_median_reach(tmp_path):
    assert MIN_MEDIAN_KINECT_CM == 10.0
    near = {"traj": [_clip(5.0), _clip(5.0), _clip(5000.0)], "action": [5, 5, 5]}  # median 5, mean 1670
    with pytest.warns(UserWarning, match=r"median distance from the camera is 5 cm"):
        import_kinect(_fake_kinect(tmp_path, {"train": near}), "train")
    far = {"traj": [_clip(10.5), _clip(80.0), _clip(0.1)], "action": [5, 5, 5]}  # median 80, min 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(import_kinect(_fake_kinect(tmp_path, {"train": far}, "far.pkl"), "train")) == 3
    just = {"traj": [_clip(10.5)], "action": [5]}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        import_kinect(_fake_kinect(tmp_path, {"train": just}, "just.pkl"), "train")


def test_csv_blank_rows_are_skipped(tmp_path, card_graph):
    path = tmp_path / "blank.csv"
    path.write_text("t,x,y,z,label\n0,0,0,0,0\n\n,,,,\n , ,  ,\t, \n  ,\n0.05,1,0,0,0\n")
    (episode,) = import_csv(path, card_graph)
    assert episode.frames == 2
    assert episode.timestamps.tolist() == [0.0, 0.05]


def test_csv_a_row_with_one_value_is_not_blank(tmp_path, card_graph):
    path = tmp_path / "short.csv"
    path.write_text("t,x,y,z,label\n0,0,0,0,0\n , ,1, , \n")
    with pytest.raises(DatasetError, match=":3: error: column 't'"):
        import_csv(path, card_graph)


def _two_readings(t1, labels=(1, 2)):
    from envs.episode import Episode

    return Episode(np.ones((2, 1, 3)), list(labels), [True, True], [0.0, t1])


def test_a_filled_frame_halfway_takes_the_label_of_the_reading_before():
    out, added, _ = fill_gaps(_two_readings(0.5), 4.0)  # one frame at 0.25 s, equidistant
    assert added == 1
    assert out.timestamps.tolist() == [0.0, 0.25, 0.5]
    assert out.labels.tolist() == [1, 1, 2]
    assert out.valid.tolist() == [True, False, True]


def test_filled_frames_take_the_label_of_the_nearer_reading():
    out, added, _ = fill_gaps(_two_readings(1.0), 4.0)  # frames at 0.25, 0.5 (a tie), 0.75
    assert added == 3
    assert out.timestamps.tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert out.labels.tolist() == [1, 1, 1, 2, 2]
