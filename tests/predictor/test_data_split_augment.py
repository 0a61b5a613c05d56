"""The episode split and augmentation: stratification, held-out counts, lost frames, warping, moves (each test fails
under a mutant that survived before)."""
import numpy as np

from predictor.config import AugmentConfig
from predictor.data import augment_episode, split_episodes


def make_episode(labels, *, seed=0, valid=None, step=0.01, joints=1):
    from envs.episode import Episode
    labels = np.asarray(labels, dtype=np.int64)
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, step, size=(len(labels), joints, 3)), axis=0) + np.array([0.0, 0.0, 0.8])
    valid = np.ones(len(labels), bool) if valid is None else np.asarray(valid, bool)
    return Episode(positions=pos.astype(np.float32), labels=labels, valid=valid,
                   timestamps=np.arange(len(labels)) / 20.0, subject="test", kind="task", source=f"test:{seed}")


OFF = {"rotate_deg": 0, "translate_m": 0, "scale": 0, "time_warp": 0, "noise_m": 0, "arc_mirror": 0,
       "arc_rotate_deg": 0, "arc_scale": 0, "place_jitter_m": 0}


def test_a_label_keeps_a_training_episode_whatever_the_fraction():
    eps = [make_episode([k % 2] * 5, seed=k) for k in range(4)]  # two episodes per label
    train, held = split_episodes(eps, 0.9, seed=0)
    assert {int(eps[i].labels[0]) for i in train} == {0, 1} and len(held) == 2


def test_single_episode_labels_still_hold_one_out():
    eps = [make_episode([k] * 5, seed=k) for k in range(2)]  # 0.2 * 2 rounds to 0
    train, held = split_episodes(eps, 0.2, seed=0)
    assert len(held) == 1 and len(train) == 1


def test_single_episode_labels_keep_one_to_train_on_whatever_the_fraction():
    eps = [make_episode([k] * 5, seed=k) for k in range(3)]  # 0.999 * 3 rounds to 3: all of them, once
    train, held = split_episodes(eps, 0.999, seed=0)
    assert len(train) == 1 and len(held) == 2 and sorted(train + held) == [0, 1, 2]


def test_the_split_depends_on_the_seed():
    eps = [make_episode([0] * 5, seed=k) for k in range(10)]
    assert len({tuple(split_episodes(eps, 0.3, seed=s)[1]) for s in range(6)}) > 1


def test_the_split_is_stratified_by_the_first_label():
    # first labels 0 and 2, every episode ending in 1: one of each first label is held out, whatever the seed
    eps = [make_episode([0] * 3 + [1] * 3, seed=k) for k in range(3)] + [make_episode([2] * 3 + [1] * 3, seed=k)
                                                                         for k in range(3, 6)]
    for seed in range(10):
        _, held = split_episodes(eps, 0.34, seed=seed)
        assert sorted(int(eps[i].labels[0]) for i in held) == [0, 2], (seed, held)


def test_a_frame_with_any_joint_lost_is_lost_after_augmentation():
    ep = make_episode([0] * 20, joints=2)
    ep.positions[5, 1] = 0.0  # the second joint unseen at frame 5
    out = augment_episode(ep, np.random.default_rng(0), AugmentConfig(**OFF))
    assert not out.valid[5] and out.valid[4] and out.valid[6]


def test_a_warped_frame_between_a_valid_and_a_lost_one_is_lost():
    valid = np.ones(40, bool)
    valid[20] = False
    ep = make_episode([0] * 40, valid=valid)
    for seed in range(10):
        rng = np.random.default_rng(seed)
        out = augment_episode(ep, rng, AugmentConfig(**dict(OFF, time_warp=0.5)))
        speed = np.random.default_rng(seed).uniform(0.5, 1.5)
        src = np.arange(0.0, 39 + 1e-9, speed)
        touches = (np.floor(src) == 20) | (np.minimum(np.floor(src) + 1, 39) == 20)
        np.testing.assert_array_equal(out.valid, ~touches)


def test_rotation_and_scaling_are_about_the_first_valid_position_after_the_moved_places(monkeypatch):
    from predictor import data as D
    valid = np.ones(30, bool)
    valid[:3] = False
    ep = make_episode([0] * 15 + [1] * 15, valid=valid, step=0.02)
    ramp = np.zeros((30, 1, 3))
    ramp[:, 0, 0] = 0.01 * np.arange(30)
    monkeypatch.setattr(D, "_move_places", lambda pos, labels, rng, sigma: pos + ramp)
    out = augment_episode(ep, np.random.default_rng(1), AugmentConfig(**dict(OFF, rotate_deg=30, scale=0.2,
                                                                           place_jitter_m=0.01)))
    np.testing.assert_allclose(out.positions[3], ep.positions[3] + ramp[3], atol=1e-6)  # the fixed point


def test_the_translation_is_uniform_in_the_ball():
    """P(|shift| < r/2) = 1/8 for a ball, 1/2 for a radius uniform in [0, r]."""
    ep = make_episode([0] * 10)
    aug = AugmentConfig(**dict(OFF, translate_m=0.1))
    rng = np.random.default_rng(0)
    d = np.array([np.linalg.norm(augment_episode(ep, rng, aug).positions[0, 0] - ep.positions[0, 0]) for _ in range(2000)])
    assert d.max() <= 0.1 + 1e-6 and abs((d < 0.05).mean() - 0.125) < 0.03


def test_the_noise_level_is_drawn_per_episode_up_to_noise_m():
    ep = make_episode([0] * 200)
    aug = AugmentConfig(**dict(OFF, noise_m=0.01, noise_correlation=0.0))
    rng = np.random.default_rng(0)
    levels = np.array([np.std(augment_episode(ep, rng, aug).positions - ep.positions) for _ in range(300)])
    assert (levels < 0.005).mean() > 0.35  # uniform in [0, 0.01]: half below 0.005 (a fixed level: none)


def test_warped_labels_are_the_nearest_source_frame_s():
    ep = make_episode([0] * 10 + [1] * 10)
    for seed in range(5):
        speed = np.random.default_rng(seed).uniform(0.5, 1.5)
        out = augment_episode(ep, np.random.default_rng(seed), AugmentConfig(**dict(OFF, time_warp=0.5)))
        src = np.arange(0.0, 19 + 1e-9, speed)
        np.testing.assert_array_equal(out.labels, ep.labels[np.rint(src).astype(int)])


def test_a_lost_frame_s_stale_value_never_moves_the_valid_frames():
    aug = AugmentConfig(**dict(OFF, arc_rotate_deg=30, arc_scale=0.5, arc_min_m=0.0, rotate_deg=5))
    valid = np.ones(30, bool)
    valid[14] = False  # the last frame of action 0: a chord's end
    outs = []
    for stale in (0.3, -0.7):
        ep = make_episode([0] * 15 + [1] * 15, valid=valid, step=0.02)
        ep.positions[14] = stale  # finite, but marked lost
        outs.append(augment_episode(ep, np.random.default_rng(2), aug))
    np.testing.assert_allclose(outs[0].positions[valid], outs[1].positions[valid], atol=1e-6)


def test_moved_places_bend_only_at_each_action_s_last_frame():
    from predictor import data as D
    labels = np.array([0] * 10 + [1] * 10 + [2] * 10)
    pos = np.zeros((30, 1, 3))
    out = D._move_places(pos, labels, np.random.default_rng(0), 0.05)
    kinks = set((np.flatnonzero(np.abs(np.diff(out[:, 0, 0], 2)) > 1e-9) + 1).tolist())
    assert kinks <= {9, 19} and kinks
