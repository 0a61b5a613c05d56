"""TaskStreamEnv: the Gymnasium checker, seeding, reward, info, rendering, replay and vector envs."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # registers the ids
from envs.stream import StreamError, TaskStreamEnv
from envs.synthetic import DEFAULT_SUBJECT, synthesize_episodes

INFO_KEYS = {
    "label", "intention", "action_name", "progress", "action_progress", "frame", "frames", "history",
    "scored", "scored_frame", "error_cm2", "intention_correct", "source",
}


def _stay(env, obs, intention=0):
    """A prediction that the hand stays where it is."""
    return {"intention": intention, "trajectory": np.repeat(np.asarray(obs)[None, :3], env.horizon, axis=0)}


def _oracle(env, intention=None):
    """The true next H positions and the true intention (the env's own arrays)."""
    t = env._t
    return {
        "intention": int(env._classes[t]) if intention is None else intention,
        "trajectory": env._positions[t + 1 : t + 1 + env.horizon].astype(np.float32),
    }


@pytest.mark.parametrize("render_mode", [None, "ansi", "rgb_array"])
def test_check_env_passes_without_warnings(card_graph, render_mode):
    # Made through gymnasium.make so that the checker can also try the other render modes; the
    # graph object (not its path) keeps file handling out of the warning filter.
    env = gym.make("aog/TaskStream-v0", task=card_graph, render_mode=render_mode).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    env.close()


def test_registered_ids_make_the_documented_spaces():
    env = gym.make("aog/CardMaking-v0")
    assert env.observation_space.shape == (6,) and env.observation_space.dtype == np.float32
    assert env.action_space["intention"].n == 12
    assert env.action_space["trajectory"].shape == (10, 3)
    assert env.unwrapped.source_name == DEFAULT_SUBJECT
    env.close()
    other = gym.make("aog/TaskStream-v0", task=str(envs.CARD_TASK), source="brisk", n_history=5, horizon=3)
    obs, info = other.reset(seed=0)
    assert info["history"].shape == (5, 6) and other.action_space["trajectory"].shape == (3, 3)
    assert info["frame"] == 4 and info["source"] == "brisk"
    np.testing.assert_array_equal(info["history"][-1], obs)
    other.close()


def _rollout(env, seed, steps=60):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for _ in range(steps):
        obs, reward, _terminated, _truncated, info = env.step(_stay(env, obs, intention=3))
        out.append(obs)
        rewards.append(reward)
    return np.array(out), np.array(rewards), info


def test_same_seed_same_rollout(card_graph):
    a, b = TaskStreamEnv(card_graph), TaskStreamEnv(card_graph)
    obs_a, rew_a, info_a = _rollout(a, 11)
    obs_b, rew_b, info_b = _rollout(b, 11)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    assert info_a["frames"] == info_b["frames"] and info_a["action_name"] == info_b["action_name"]
    obs_c, _, _ = _rollout(a, 12)
    assert not np.array_equal(obs_a, obs_c)


def test_info_has_the_same_keys_at_reset_and_every_step(card_graph):
    env = TaskStreamEnv(card_graph, n_history=4, horizon=2)
    obs, info = env.reset(seed=0)
    assert set(info) == INFO_KEYS
    assert info["action_name"] == card_graph.actions[info["intention"]]
    assert card_graph.labels[info["action_name"]] == info["label"]
    for _ in range(5):
        obs, _, _, _, info = env.step(_stay(env, obs))
        assert set(info) == INFO_KEYS


def test_observation_is_position_and_per_frame_velocity(card_graph):
    env = TaskStreamEnv(card_graph)
    obs, _info = env.reset(seed=1)
    previous = obs
    obs, *_ = env.step(_stay(env, obs))
    np.testing.assert_allclose(obs[3:], obs[:3] - previous[:3], atol=1e-6)  # float32 rounding of ~0.5 m values
    np.testing.assert_allclose(obs[:3], env._positions[env._t], atol=1e-6)


def test_reward_scores_the_prediction_made_horizon_steps_ago(card_graph):
    env = TaskStreamEnv(card_graph, horizon=3, intention_bonus=10.0)
    env.reset(seed=2)
    rewards, infos = [], []
    offset = np.array([0.01, 0.0, 0.0])  # 1 cm off in x at every predicted step: error 1 cm^2
    for i in range(8):
        action = _oracle(env)
        if i == 1:
            action["trajectory"] = action["trajectory"] + offset
            action["intention"] = (action["intention"] + 1) % 12
        made = env._t
        _, reward, _, _, info = env.step(action)
        rewards.append(reward)
        infos.append((made, info))
    # Nothing is known for the first H - 1 steps.
    assert rewards[:2] == [0.0, 0.0] and not infos[0][1]["scored"] and infos[0][1]["error_cm2"] == 0.0
    # Step 3 scores prediction 0 (perfect), step 4 scores prediction 1 (1 cm off, wrong intention).
    assert infos[2][1]["scored_frame"] == infos[0][0]
    assert rewards[2] == pytest.approx(10.0, abs=1e-6)  # float32 trajectory rounding: < 1e-6 cm^2
    assert rewards[3] == pytest.approx(-1.0, abs=1e-4) and not infos[3][1]["intention_correct"]
    assert infos[3][1]["error_cm2"] == pytest.approx(1.0, abs=1e-4)
    assert rewards[4] == pytest.approx(10.0, abs=1e-6)


def test_episode_ends_when_the_task_is_complete(card_graph):
    env = TaskStreamEnv(card_graph, n_history=20, horizon=10)
    obs, info = env.reset(seed=3)
    frames = info["frames"]
    steps, progress = 0, [info["progress"]]
    terminated = False
    while not terminated:
        obs, _reward, terminated, truncated, info = env.step(_stay(env, obs))
        steps += 1
        assert not truncated and obs in env.observation_space
        progress.append(info["progress"])
    assert steps == frames - 20 and info["frame"] == frames - 1
    assert progress[-1] == 1.0 and np.all(np.diff(progress) >= 0)


def test_render_modes(card_graph):
    env = TaskStreamEnv(card_graph, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step(_stay(env, obs))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 10  # a picture, not a blank canvas
    env.close()
    line_env = TaskStreamEnv(card_graph, render_mode="ansi")
    obs, info = line_env.reset(seed=0)
    line = line_env.render()
    assert "\n" not in line and info["action_name"] in line and line.startswith("frame")


def test_render_without_mode_warns(card_graph):
    env = TaskStreamEnv(card_graph)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode=None"):
        assert env.render() is None


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_history": 1}, r"n_history must be an integer >= 2; got 1"),
        ({"horizon": 0}, r"horizon must be an integer >= 1; got 0"),
        ({"horizon": 2.5}, r"horizon must be an integer >= 1; got 2.5"),
        ({"render_mode": "human"}, r"render_mode must be None or one of \['rgb_array', 'ansi'\]; got 'human'"),
        ({"source": "bob"}, r"source must be a synthetic subject \(steady, brisk, .*\) or a dataset folder; got 'bob' \(no such folder\)"),
        ({"intention_bonus": -1.0}, r"intention_bonus must be a finite number >= 0"),
        ({"n_history": 2000}, r"an episode has \d+ frames but n_history=2000 needs at least 2001"),
    ],
)
def test_bad_arguments(card_graph, kwargs, message):
    with pytest.raises(StreamError, match=message) as info:
        TaskStreamEnv(card_graph, **kwargs).reset(seed=0)
    assert info.value.exit_code == 2


@pytest.mark.parametrize(
    "action, message",
    [
        ({"intention": 0}, r"must be a dict with keys 'intention' \(class index\) and 'trajectory'"),
        ([0, 1], r"must be a dict with keys .* got list"),
        ({"intention": 12, "trajectory": np.zeros((10, 3))}, r"intention must be an integer class index in \[0, 12\); got 12"),
        ({"intention": 1.5, "trajectory": np.zeros((10, 3))}, r"intention must be an integer class index in \[0, 12\); got 1.5 \(float\)"),
        ({"intention": 0, "trajectory": np.zeros((9, 3))}, r"trajectory must be \(10, 3\) positions in metres; got shape \(9, 3\)"),
        ({"intention": 0, "trajectory": np.full((10, 3), np.nan)}, r"trajectory must be finite"),
    ],
)
def test_bad_actions(card_graph, action, message):
    env = TaskStreamEnv(card_graph)
    env.reset(seed=0)
    with pytest.raises(StreamError, match=message):
        env.step(action)


def test_step_before_reset(card_graph):
    with pytest.raises(StreamError, match=r"call reset\(\) before step\(\)"):
        TaskStreamEnv(card_graph).step({"intention": 0, "trajectory": np.zeros((10, 3))})


def _dataset(tmp_path, graph, episodes):
    from envs.dataset import open_writer

    path = tmp_path / "demos"
    with open_writer(path, graph) as writer:
        for ep in episodes:
            writer.append(ep)
    return path


def test_replay_a_recorded_dataset(tmp_path, card_graph):
    recorded = synthesize_episodes(card_graph, subject="careful", episodes=2, seed=0)
    path = _dataset(tmp_path, card_graph, recorded)
    env = TaskStreamEnv(card_graph, source=path, n_history=5, horizon=4)
    assert env.source_name == "dataset:demos"
    obs, info = env.reset(seed=0)
    biggest = max(np.linalg.norm(np.diff(e.positions[:, 0], axis=0), axis=1).max() for e in recorded)
    terminated, labels = False, [info["label"]]
    while not terminated:
        obs, _, terminated, _, info = env.step(_stay(env, obs))
        # Clips are moved to start where the hand is: no step is bigger than a recorded one.
        assert np.linalg.norm(obs[3:]) <= biggest + 1e-6
        labels.append(info["label"])
    assert info["progress"] == 1.0
    # Each replayed action moves exactly as one recorded clip of that action did, shifted to
    # start where the hand was (the step into its first frame is the clip's first step).
    positions, names = env._positions, {v: k for k, v in card_graph.labels.items()}
    change = np.flatnonzero(np.diff(env._labels)) + 1
    for a, b in zip(np.concatenate([[0], change]), np.concatenate([change, [len(positions)]])):
        moves = np.diff(positions[max(a - 1, 0) : b], axis=0)
        clips = env.clips.clips[names[int(env._labels[a])]]
        assert any(len(c) - 1 == len(moves) and np.allclose(np.diff(c, axis=0), moves, atol=1e-9) for c in clips)
    env2 = TaskStreamEnv(card_graph, source=path, n_history=5, horizon=4)
    np.testing.assert_array_equal(env2.reset(seed=0)[0], env.reset(seed=0)[0])


def test_replay_refuses_a_dataset_lacking_an_action(tmp_path, card_graph):
    from envs.episode import Episode

    clip = Episode(positions=np.zeros((5, 3)), labels=np.zeros(5), valid=np.ones(5, bool),
                   timestamps=np.arange(5) / 20.0, kind="action")
    path = _dataset(tmp_path, card_graph, [clip])
    with pytest.raises(StreamError, match=r"demos: error: the dataset has no usable clip .* of action\(s\) take_red_sharpie, "):
        TaskStreamEnv(card_graph, source=path)


def test_replay_refuses_a_dataset_of_another_task(tmp_path, card_graph, small_graph):
    from envs.dataset import DatasetError
    from envs.episode import Episode

    clip = Episode(positions=np.zeros((5, 3)), labels=np.zeros(5), valid=np.ones(5, bool),
                   timestamps=np.arange(5) / 20.0, kind="action")
    path = _dataset(tmp_path, small_graph, [clip])
    with pytest.raises(DatasetError, match=card_graph.canonical_hash[:8]):
        TaskStreamEnv(card_graph, source=path)


@pytest.mark.data
def test_replay_actor_a_clips(tmp_path, card_graph, kinect_path):
    from envs.importers import import_kinect

    clips = import_kinect(kinect_path, "valid")
    env = gym.make("aog/TaskStream-v0", task=card_graph, source=_dataset(tmp_path, card_graph, clips)).unwrapped
    _obs, info = env.reset(seed=0)
    assert info["frames"] > 500  # a whole task: some 18 clips of 25-150 frames
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)


def _vector_rollout(mode):
    vec = gym.make_vec("aog/CardMaking-v0", num_envs=2, vectorization_mode=mode, n_history=4, horizon=2)
    obs, info = vec.reset(seed=5)
    assert obs.shape == (2, 6) and info["history"].shape == (2, 4, 6)
    out = [obs]
    for _ in range(4):
        action = {"intention": np.array([0, 1]), "trajectory": np.repeat(obs[:, None, :3], 2, axis=1)}
        obs, reward, _terminated, _truncated, info = vec.step(action)
        assert reward.shape == (2,) and set(INFO_KEYS) <= set(info)
        out.append(obs)
    vec.close()
    return np.array(out)


def test_sync_vector_env():
    rollout = _vector_rollout("sync")
    assert not np.array_equal(rollout[:, 0], rollout[:, 1])  # the two copies get different seeds (5, 6)
    np.testing.assert_array_equal(rollout, _vector_rollout("sync"))


def test_async_vector_env_matches_sync():
    np.testing.assert_array_equal(_vector_rollout("async"), _vector_rollout("sync"))


SMALL_LAYOUT = """\
units: cm
rest: [0, 0, 50]
places: {a_spot: [20, 0, 50], b_spot: [-20, 0, 60]}
actions:
  a: {motion: reach_and_take, to: a_spot, duration: 1.0}
  b: {motion: reach_and_take, to: b_spot, duration: 1.2}
  c: {motion: gluing, from: [0, 0, 50], to: [2, 0, 52], duration: 2.0}
  back: {motion: bring_back, to: [0, 0, 50], duration: 1.0}
"""


def test_any_task_with_a_layout_streams(tmp_path, small_graph):
    from envs.synthetic import LayoutError

    with pytest.raises(LayoutError, match=r"small\.layout\.yaml: layout file not found"):
        TaskStreamEnv(small_graph)
    layout = tmp_path / "small.layout.yaml"
    layout.write_text(SMALL_LAYOUT)
    env = gym.make("aog/TaskStream-v0", task=small_graph, source="shaky", layout=str(layout), n_history=5, horizon=3).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    _, info = env.reset(seed=0)
    assert info["action_name"] in {"a", "b"} and env.action_space["intention"].n == 4


def test_replay_refuses_a_dataset_outside_the_observation_space(tmp_path, card_graph):
    """Millimetres stored as metres pass the dataset's 10 km rule but not the observation space's bound."""
    from envs.spaces import OBSERVATION_BOUND

    recorded = synthesize_episodes(card_graph, subject="steady", episodes=2, seed=0)
    recorded[1].positions = recorded[1].positions * 1000.0  # mm read as m
    path = _dataset(tmp_path, card_graph, recorded)
    with pytest.raises(StreamError, match=r"demos: error: episode episodes/000001\.npz \(synthetic:steady\) holds a "
                       rf"position .* m from the origin, outside the observation space's bound of {OBSERVATION_BOUND:g}; "
                       r"positions are metres") as info:
        gym.make("aog/TaskStream-v0", task=card_graph, source=path)
    assert info.value.exit_code == 2
    recorded[1].positions = recorded[1].positions / 1000.0
    env = gym.make("aog/TaskStream-v0", task=card_graph, source=_dataset(tmp_path / "ok", card_graph, recorded))
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_an_episode_leaving_the_observation_space_is_refused_at_reset(card_graph, monkeypatch):
    """Whatever the episode came from (chained clips can drift), no observation leaves the space."""
    from envs import synthetic

    synthesize = synthetic.synthesize_episode

    def far_away(*args, **kwargs):
        episode = synthesize(*args, **kwargs)
        episode.positions = episode.positions + np.float32(150.0)  # (T, 1, 3) metres
        return episode

    monkeypatch.setattr(synthetic, "synthesize_episode", far_away)
    with pytest.raises(StreamError, match=r"an episode from steady reaches 150\.\d* \(m, or m per frame\), outside "
                       r"the observation space's bound of 100; positions are metres"):
        TaskStreamEnv(card_graph).reset(seed=0)


@pytest.mark.parametrize("task", [3, None, ["tasks/card_making.aog"]])
def test_a_task_that_is_neither_a_graph_nor_a_path_is_a_stream_error(task):
    with pytest.raises(StreamError, match=r"task must be a taskgraph\.AndOrGraph or the path of a \.aog file; got "):
        gym.make("aog/TaskStream-v0", task=task)
