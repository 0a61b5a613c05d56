"""Windows over hand-made episodes: counts, labels, padding, invalid frames, splits, augmentation."""

from __future__ import annotations

import numpy as np
import pytest

from predictor.config import AugmentConfig
from predictor.data import augment_episode, history_window, make_windows, sensor_noise, split_episodes
from predictor.errors import DataError

from .conftest import make_episode

NO_AUG = {"rotate_deg": 0, "translate_m": 0, "scale": 0, "time_warp": 0, "arc_mirror": 0, "arc_rotate_deg": 0,
          "arc_scale": 0, "place_jitter_m": 0, "noise_m": 0}


def _aug(**kw):
    return AugmentConfig(enabled=True, **{**NO_AUG, **kw})


def test_window_counts_without_padding(small_graph):
    # small graph labels: a=0, b=1, c=2, back=3; T=12, n=4, m=3 -> last observed frame 3..8: 6 windows
    ep = make_episode([0] * 6 + [1] * 6)
    w = make_windows([ep], small_graph, n=4, m=3)
    assert len(w) == 12 - 4 - 3 + 1 == 6
    assert w.history.shape == (6, 4, 6) and w.future.shape == (6, 3, 3) and w.mask.all()
    assert w.frame.tolist() == [3, 4, 5, 6, 7, 8]
    # the label is the action at the last observed frame
    assert w.labels.tolist() == [small_graph.index["a"]] * 3 + [small_graph.index["b"]] * 3


def test_window_contents_are_positions_velocities_and_future(small_graph):
    ep = make_episode([0] * 10)
    p = ep.positions[:, 0, :]
    w = make_windows([ep], small_graph, n=4, m=2)
    i = 2  # last observed frame 5
    assert w.frame[i] == 5
    np.testing.assert_allclose(w.history[i, :, :3], p[2:6])
    np.testing.assert_allclose(w.history[i, :, 3:], p[2:6] - p[1:5], atol=1e-7)
    np.testing.assert_allclose(w.future[i], p[6:8])


def test_short_histories_are_padded_and_masked(small_graph):
    ep = make_episode([2] * 8)
    w = make_windows([ep], small_graph, n=5, m=2, min_history=2)
    # last observed frame 1..5: 5 windows; the first has 2 real frames and 3 padded
    assert w.frame.tolist() == [1, 2, 3, 4, 5]
    assert w.mask[0].tolist() == [False, False, False, True, True]
    assert w.mask[-1].all()
    p = ep.positions[:, 0, :]
    np.testing.assert_allclose(w.history[0, :3, :3], np.repeat(p[:1], 3, 0))  # the first frame repeated
    assert (w.history[0, :4, 3:] == 0).all()  # padding and frame 0 have no velocity
    np.testing.assert_allclose(w.history[0, 4, 3:], p[1] - p[0], atol=1e-7)


def test_episodes_shorter_than_min_history_plus_horizon_give_no_windows(small_graph):
    short = make_episode([0] * 4)
    w = make_windows([short, make_episode([1] * 7)], small_graph, n=5, m=3, min_history=3)
    assert len(w) == 7 - 3 - 3 + 1 and set(w.episode.tolist()) == {1}


def test_after_an_invalid_frame_windows_start_again_like_a_new_stream(small_graph):
    valid = np.ones(14, bool)
    valid[5] = False
    ep = make_episode([0] * 14, valid=valid)
    w = make_windows([ep], small_graph, n=3, m=2)
    # the last observed frame t needs 3 real frames of its run (0-4 or 6-13) and its future t+1, t+2 valid
    assert w.frame.tolist() == [2, 8, 9, 10, 11]
    pos = ep.positions[:, 0, :]
    after = w.history[w.frame.tolist().index(8)]  # frames 6, 7, 8: frame 6's velocity may not read frame 5
    np.testing.assert_allclose(after[:, :3], pos[6:9], atol=1e-7)
    np.testing.assert_allclose(after[0, 3:], 0.0)
    np.testing.assert_allclose(after[1:, 3:], pos[7:9] - pos[6:8], atol=1e-7)
    w = make_windows([ep], small_graph, n=3, m=2, min_history=2)  # padded: the run's first frame repeated
    i = w.frame.tolist().index(7)
    assert w.mask[i].tolist() == [False, True, True]
    np.testing.assert_allclose(w.history[i][0], w.history[i][1] * [1, 1, 1, 0, 0, 0], atol=1e-7)


def test_a_frame_at_exactly_the_origin_is_a_lost_frame_as_online(small_graph):
    """Trackers send (0, 0, 0) for a joint they do not see: offline windows skip it as the pipeline does
    (a helper's 30 Hz recording with a few such rows scored 714 cm^2 offline, 44 online)."""
    from predictor.data import history_window

    valid = np.ones(14, bool)
    valid[5] = False
    lost = make_windows([make_episode([0] * 14, valid=valid)], small_graph, n=3, m=2)
    ep = make_episode([0] * 14)
    ep.positions[5] = 0.0
    origin = make_windows([ep], small_graph, n=3, m=2)
    assert origin.frame.tolist() == lost.frame.tolist() == [2, 8, 9, 10, 11]
    assert history_window(ep.positions[:, 0], 5, 3)[1].sum() == 0  # lost: no real frame
    assert history_window(ep.positions[:, 0], 7, 3)[1].tolist() == [False, True, True]


def test_unknown_labels_name_the_episode_and_the_task(small_graph):
    with pytest.raises(DataError, match=r"episode 0 \(test:0\): label\(s\) \[7\] are not actions of task 'small'"):
        make_windows([make_episode([7] * 20)], small_graph)


@pytest.mark.parametrize("kw", [{"n": 0}, {"m": 0}, {"n": 4, "min_history": 5}])
def test_bad_window_sizes(small_graph, kw):
    with pytest.raises(DataError, match="need n >= 1, m >= 1 and 1 <= min_history <= n"):
        make_windows([make_episode([0] * 20)], small_graph, **kw)


def test_no_episodes_is_an_error(small_graph):
    with pytest.raises(DataError, match="no episodes"):
        make_windows([], small_graph)


@pytest.mark.parametrize("lost", [(), (4,), (3, 7, 8)])
def test_history_window_matches_make_windows(small_graph, lost):
    valid = np.ones(12, bool)
    valid[list(lost)] = False
    ep = make_episode([0] * 12, valid=valid)
    w = make_windows([ep], small_graph, n=5, m=1, min_history=1)
    assert w.frame.tolist() == [t for t in range(11) if valid[t] and valid[t + 1]]  # a real frame, a valid future
    for i, t in enumerate(w.frame):
        hist, mask = history_window(ep.positions[:, 0, :], int(t), 5, valid=valid)
        np.testing.assert_allclose(hist, w.history[i], atol=1e-7)
        assert mask.tolist() == w.mask[i].tolist()
    with pytest.raises(DataError, match=r"positions must be \(T, 3\) and 0 <= t < T"):
        history_window(ep.positions[:, 0, :], 12, 5)


def test_split_is_stratified_seeded_and_keeps_a_training_episode_per_label():
    eps = [make_episode([k % 3] * 5, seed=k) for k in range(15)] + [make_episode([5] * 5)]
    train, held = split_episodes(eps, 0.2, seed=1)
    assert sorted(train + held) == list(range(16))
    assert split_episodes(eps, 0.2, seed=1) == (train, held)
    for label in (0, 1, 2):
        assert sum(1 for i in held if eps[i].labels[0] == label) == 1
    assert 15 in train  # a label with a single episode is never held out
    with pytest.raises(DataError, match="need at least 2 episodes"):
        split_episodes(eps[:1], 0.2, 0)


def test_augmentation_off_is_the_identity():
    ep = make_episode([0] * 10 + [1] * 10)
    out = augment_episode(ep, np.random.default_rng(0), _aug())
    np.testing.assert_allclose(out.positions, ep.positions, atol=1e-6)
    assert (out.labels == ep.labels).all()


def test_augmentation_is_a_rigid_motion_and_scaling_within_bounds():
    ep = make_episode([0] * 30, step=0.02)
    aug = _aug(rotate_deg=20, translate_m=0.05, scale=0.1)
    out = augment_episode(ep, np.random.default_rng(3), aug)
    d_in = np.linalg.norm(ep.positions[:, 0] - ep.positions[0, 0], axis=-1)
    d_out = np.linalg.norm(out.positions[:, 0] - out.positions[0, 0], axis=-1)
    ratio = d_out[1:] / d_in[1:]
    assert np.allclose(ratio, ratio[0], rtol=1e-4) and 0.9 <= ratio[0] <= 1.1  # distances scale uniformly
    assert np.linalg.norm(out.positions[0, 0] - ep.positions[0, 0]) <= 0.05 + 1e-6


def test_sensor_noise_is_the_ar1_recurrence_written_out():
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    got = sensor_noise((37, 2, 3), rng_a, 0.3, 0.7)
    w = rng_b.normal(size=(37, 2, 3))  # the same draws, then the recurrence one frame at a time
    want = np.empty_like(w)
    want[0] = w[0]
    for t in range(1, 37):
        want[t] = 0.7 * want[t - 1] + np.sqrt(1 - 0.7**2) * w[t]
    np.testing.assert_allclose(got, 0.3 * want, rtol=1e-12, atol=1e-15)
    many = sensor_noise((12, 40_000), np.random.default_rng(5), 2.0, 0.7)  # 40 000 draws of 12 frames
    assert np.all(np.abs(many.std(axis=1) - 2.0) < 0.03)  # stationary: the first frames are not quieter
    lag1 = [np.corrcoef(many[t], many[t + 1])[0, 1] for t in range(11)]
    assert np.all(np.abs(np.array(lag1) - 0.7) < 0.015)
    np.testing.assert_allclose(sensor_noise((5, 3), np.random.default_rng(6), 1.0, 0.0),
                               np.random.default_rng(6).normal(size=(5, 3)))  # rho 0: white


def test_noise_augmentation_adds_at_most_its_level_and_keeps_the_labels():
    ep = make_episode([0] * 200 + [1] * 200)
    stds = []
    for seed in range(20):
        out = augment_episode(ep, np.random.default_rng(seed), _aug(noise_m=0.004, noise_correlation=0.5))
        assert (out.labels == ep.labels).all() and out.frames == ep.frames
        stds.append(float((out.positions - ep.positions).std()))
    assert max(stds) < 0.004 * 1.15 and min(stds) < 0.001 < max(stds) - 0.002  # a level drawn in [0, noise_m]


def test_time_warping_changes_the_length_and_keeps_the_labels_in_order():
    ep = make_episode([0] * 20 + [1] * 20)
    aug = _aug(time_warp=0.5)
    out = augment_episode(ep, np.random.default_rng(0), aug)
    assert out.frames != ep.frames
    assert [s[0] for s in out.segments()] == [0, 1]
    assert np.all(np.diff(out.timestamps) > 0)


def test_bent_arcs_keep_each_action_s_start_and_end():
    ep = make_episode([0] * 15 + [1] * 15, step=0.02)
    aug = _aug(arc_rotate_deg=180, arc_scale=0.5, arc_min_m=0.0)
    out = augment_episode(ep, np.random.default_rng(1), aug)
    for a in (0, 14, 15, 29):
        np.testing.assert_allclose(out.positions[a], ep.positions[a], atol=1e-6)
    assert not np.allclose(out.positions, ep.positions, atol=1e-3)
    # the distance along the chord is kept
    start, end = ep.positions[0, 0], ep.positions[14, 0]
    u = (end - start) / np.linalg.norm(end - start)
    np.testing.assert_allclose((out.positions[:15, 0] - start) @ u, (ep.positions[:15, 0] - start) @ u, atol=1e-5)


def _reaches(actions: int, frames: int = 15):
    """Reaches of 20 cm along x, one per action, each bending sideways (+z, 3 cm) and lifting (+y, 2 cm)."""
    from envs.episode import Episode

    tau = np.linspace(0.0, 1.0, frames)
    bulge = np.sin(np.pi * tau)
    legs = [np.stack([0.1 + 0.2 * (i + tau), 0.02 * bulge, 0.03 * bulge], axis=1)  # off (0, 0, 0): a lost frame
            for i in range(actions)]
    labels = np.repeat(np.arange(actions) % 4, frames)
    total = actions * frames
    return Episode(positions=np.concatenate(legs)[:, None, :].astype(np.float32), labels=labels,
                   valid=np.ones(total, bool), timestamps=np.arange(total) / 20.0, kind="task")


def test_mirrored_arcs_bend_the_other_way_and_keep_their_lift():
    ep = _reaches(2)
    out = augment_episode(ep, np.random.default_rng(0), _aug(arc_mirror=1.0, arc_min_m=0.0))
    want = ep.positions.copy()
    want[..., 2] *= -1  # chord along x, up y: the sideways direction is z
    np.testing.assert_allclose(out.positions, want, atol=1e-6)
    kept = augment_episode(ep, np.random.default_rng(0), _aug(arc_mirror=0.0, arc_min_m=0.0))
    np.testing.assert_allclose(kept.positions, ep.positions, atol=1e-7)
    # another vertical: with z up (any length), the lift is along z and the sideways bend along y
    out = augment_episode(ep, np.random.default_rng(0), _aug(arc_mirror=1.0, arc_min_m=0.0, up=[0, 0, 2]))
    want = ep.positions.copy()
    want[..., 1] *= -1
    np.testing.assert_allclose(out.positions, want, atol=1e-6)


def test_each_action_is_mirrored_with_the_configured_probability():
    ep = _reaches(4, frames=12)
    flips = []
    for seed in range(50):
        out = augment_episode(ep, np.random.default_rng(seed), _aug(arc_mirror=0.3, arc_min_m=0.0))
        flips += [bool(out.positions[12 * i + 6, 0, 2] < 0) for i in range(4)]  # mid-reach: bent to -z
    assert 0.2 < np.mean(flips) < 0.4  # 200 draws of p = 0.3: 3 standard deviations either side


@pytest.mark.data
def test_windows_of_the_public_file_pad_its_short_clips(kinect_path, card_graph):
    from envs.importers import import_kinect

    train = import_kinect(kinect_path, "train")
    lengths = np.array([ep.frames for ep in train])
    assert len(train) == 544 and (lengths < 30).sum() == 167  # 31 % of the clips are shorter than n + m
    full = make_windows(train, card_graph, 20, 10)
    padded = make_windows(train, card_graph, 20, 10, min_history=10)
    assert len(full) == int(np.clip(lengths - 29, 0, None).sum())
    assert len(padded) == int(np.clip(lengths - 19, 0, None).sum())
    assert len(np.unique(full.episode)) == int((lengths >= 30).sum()) < len(np.unique(padded.episode))
    assert np.isfinite(padded.history).all() and padded.mask[:, -10:].all()


def test_moved_places_shift_each_action_s_end_and_keep_the_start():
    ep = make_episode([0] * 10 + [1] * 10)
    out = augment_episode(ep, np.random.default_rng(2), _aug(place_jitter_m=0.03))
    shift = out.positions[:, 0] - ep.positions[:, 0]  # (T, 3)
    np.testing.assert_allclose(shift[0], 0, atol=1e-7)
    assert np.linalg.norm(shift[9]) > 1e-3 and np.linalg.norm(shift[19]) > 1e-3
    # linear in time within an action: frame 5 has 5/9 of the displacement of the action's last frame, 9
    np.testing.assert_allclose(shift[5], shift[9] * 5 / 9, atol=1e-6)


@pytest.mark.parametrize("lost", [19, 20, 0, 39])  # the last / first frame of an action, the episode's ends
def test_a_lost_frame_never_spreads_nan_into_valid_frames(lost):
    valid = np.ones(40, bool)
    valid[lost] = False
    ep = make_episode([0] * 20 + [1] * 20, seed=4, valid=valid)
    ep.positions[lost] = np.nan  # a tracker's lost frame, as the Kinect importer keeps it
    for seed in range(20):  # default augmentation: bent arcs, rotation about the first valid frame, warps
        out = augment_episode(ep, np.random.default_rng(seed), AugmentConfig())
        assert np.isfinite(out.positions[out.valid]).all()
        assert out.valid.sum() >= out.frames - 4  # a warp at half speed spreads the lost frame over 4
    flat = augment_episode(ep, np.random.default_rng(0), AugmentConfig(**NO_AUG))  # no perturbation
    np.testing.assert_array_equal(flat.positions[valid], ep.positions[valid])
    assert flat.valid.tolist() == valid.tolist()


def test_augmentation_keeps_a_frame_at_the_origin_lost():
    """Noise and rigid motion would move a tracker's (0, 0, 0) off the origin, into the training data."""
    ep = make_episode([0] * 20 + [1] * 20, seed=4)
    ep.positions[12] = 0.0
    out = augment_episode(ep, np.random.default_rng(0), AugmentConfig(**{**NO_AUG, "noise_m": 0.01}))
    assert out.frames == ep.frames and not out.valid[12] and out.valid.sum() == 39
