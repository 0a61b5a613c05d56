"""TaskStreamEnv's input checks: actions outside the action space and steps outside an episode."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs.stream import StreamError, TaskStreamEnv

H = 10  # the default horizon
ZEROS = np.zeros((H, 3))


@pytest.fixture
def env(card_graph):
    env = TaskStreamEnv(card_graph)
    env.reset(seed=0)
    return env


def _run_to_the_end(env):
    terminated, steps = False, 0
    while not terminated:
        _obs, _reward, terminated, _truncated, _info = env.step(env.action_space.sample())
        steps += 1
    return steps


def test_step_after_the_episode_ended_is_refused():
    env = gym.make("aog/CardMaking-v0")  # with Gymnasium's wrappers, as a user makes it
    _obs, info = env.reset(seed=0)
    _run_to_the_end(env)
    last = info["frames"] - 1
    with pytest.raises(StreamError, match=rf"the episode has ended \(terminated at frame {last}\); call reset\(\)"):
        env.step(env.action_space.sample())
    with pytest.raises(StreamError, match=r"the episode has ended"):  # still refused: nothing moved
        env.step(env.action_space.sample())
    _obs, info = env.reset(seed=1)  # a reset starts a new episode that steps again
    _obs, _reward, terminated, _truncated, info = env.step(env.action_space.sample())
    assert not terminated and info["frame"] == env.unwrapped.n_history
    env.close()


def test_step_before_any_reset_is_refused(card_graph):
    with pytest.raises(StreamError, match=r"call reset\(\) before step\(\)"):
        TaskStreamEnv(card_graph).step({"intention": 0, "trajectory": ZEROS})


@pytest.mark.parametrize(
    "intention, shown",
    [
        ("3", r"'3' \(str\)"),
        (True, r"True \(bool\)"),
        (np.True_, r"(np\.)?True_? \(bool_?\)"),
        (None, r"None \(NoneType\)"),
        (1j, r"1j \(complex\)"),
        (3.0, r"3\.0 \(float\)"),
        (np.float64(3.0), r"(np\.float64\()?3\.0\)? \(float64\)"),
        (np.array([3]), r"array\(\[3\]\) \(ndarray\)"),
        (np.array(3.0), r"array\(3\.\) \(ndarray\)"),
        ([3], r"\[3\] \(list\)"),
        (-1, r"-1$"),
        (12, r"12$"),
        (np.int64(12), r"(np\.int64\()?12\)?$"),
    ],
)
def test_intention_must_be_an_integer_class_index(env, intention, shown):
    with pytest.raises(StreamError, match=r"^intention must be an integer class index in \[0, 12\); got " + shown):
        env.step({"intention": intention, "trajectory": ZEROS})


@pytest.mark.parametrize(
    "trajectory, message",
    [
        ("abc", r"trajectory must be a \(10, 3\) array of real numbers \(metres\); got dtype <U3 from 'abc'"),
        (None, r"trajectory must be a \(10, 3\) array of real numbers \(metres\); got dtype object from None"),
        (np.full((H, 3), "1.0"), r"trajectory must be a \(10, 3\) array of real numbers .* got dtype <U3"),
        (np.zeros((H, 3), dtype=complex), r"trajectory must be a \(10, 3\) array of real numbers .* got dtype complex128"),
        (np.zeros((H, 3), dtype=bool), r"trajectory must be a \(10, 3\) array of real numbers .* got dtype bool"),
        ([[0.0, 0.0, 0.0]] * (H - 1) + [[0.0, 0.0]], r"trajectory must be a \(10, 3\) array of positions in metres; "),
        (np.full((H, 3), 1e6), r"trajectory must lie within the action space's bounds \[-10, 10\] m; got values in \[1e\+06, 1e\+06\]"),
        (np.full((H, 3), -10.5), r"trajectory must lie within .* bounds \[-10, 10\] m; got values in \[-10.5, -10.5\]"),
        (np.full((H, 3), np.inf), r"trajectory must be finite"),
        (np.zeros((3, H)), r"trajectory must be \(10, 3\) positions in metres; got shape \(3, 10\)"),
    ],
)
def test_trajectory_must_be_a_finite_array_within_the_bounds(env, trajectory, message):
    with pytest.raises(StreamError, match="^" + message):
        env.step({"intention": 0, "trajectory": trajectory})


def test_a_refused_action_changes_nothing(env):
    frame = env._t
    with pytest.raises(StreamError, match=r"^trajectory must lie within"):
        env.step({"intention": 0, "trajectory": np.full((H, 3), 100.0)})
    _obs, _reward, _terminated, _truncated, info = env.step({"intention": 0, "trajectory": ZEROS})
    assert info["frame"] == frame + 1 and env._last_prediction[0] == 0


@pytest.mark.parametrize(
    "intention",
    [0, 11, np.int64(3), np.int32(3), np.uint8(3), np.array(3), np.array(11, dtype=np.int16)],
)
def test_integer_intentions_of_any_integer_type_are_accepted(env, intention):
    env.step({"intention": intention, "trajectory": ZEROS})
    assert env._last_prediction[0] == int(intention) and type(env._last_prediction[0]) is int


@pytest.mark.parametrize(
    "trajectory",
    [
        ZEROS.tolist(),  # nested lists
        np.zeros((H, 3), dtype=np.float32),
        np.zeros((H, 3), dtype=np.int64),
        np.full((H, 3), 10.0),  # the bounds themselves are in the space
        np.full((H, 3), -10.0, dtype=np.float32),
    ],
)
def test_trajectories_in_the_space_are_accepted(env, trajectory):
    env.step({"intention": 0, "trajectory": trajectory})
    np.testing.assert_array_equal(env._last_prediction[1], np.asarray(trajectory, dtype=np.float64))


def test_every_sample_of_the_action_space_is_accepted(env):
    env.action_space.seed(0)
    for _ in range(200):
        action = env.action_space.sample()
        assert action in env.action_space
        env.step(action)
        if env._ended:
            env.reset(seed=1)
