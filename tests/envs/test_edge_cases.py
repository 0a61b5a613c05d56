"""Edge cases of the stream env, the spaces, the synthetic human, episodes and the recording checks."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re

import numpy as np
import pytest

import taskgraph as tg
from envs.episode import Episode, EpisodeError
from envs.errors import EpisodeRejected
from envs.spaces import TRAJECTORY_BOUND, prediction_space, trajectory_space
from envs.stream import StreamError, TaskStreamEnv
from envs.synthetic import (
    SUBJECTS,
    ActionSpec,
    LayoutError,
    Subject,
    action_statistics,
    load_layout,
    resolve_layout,
    rest_position,
    subject_places,
    synthesize_action,
    synthesize_episode,
    synthesize_episodes,
)
from envs.validate import check_recording

from ..conftest import CARD_TASK

CARD_LAYOUT = CARD_TASK.with_suffix("").with_suffix(".layout.yaml")

SMALL_LAYOUT = """\
units: {units}
rest: [0, 0, {z}]
actions:
  a: {{motion: reach_and_take, to: [{x}, 0, {z}], duration: 1.0}}
  b: {{motion: reach_and_take, to: [-{x}, 0, {z}], duration: 1.0}}
  c: {{motion: writing, from: [0, 0, {z}], to: [{dx}, 0, {z}], duration: {c_duration}}}
  back: {{motion: bring_back, to: [0, 0, {z}], duration: 1.0}}
"""


def _small_layout(tmp_path, small_graph, units="cm", c_duration=2.0, up=None):
    scale = {"cm": 1.0, "m": 0.01}[units]
    text = SMALL_LAYOUT.format(units=units, z=50 * scale, x=10 * scale, dx=2 * scale, c_duration=c_duration)
    if up is not None:
        text = text.replace("rest:", f"up: {up}\nrest:")
    path = tmp_path / f"small-{units}.layout.yaml"
    path.write_text(text)
    return load_layout(path, small_graph)


def _still(env):
    """A prediction that the hand stays at the origin."""
    return {"intention": 0, "trajectory": np.zeros((env.horizon, 3), dtype=np.float32)}


def _oracle(env):
    """The true intention and next H positions, the last one repeated past the episode's end."""
    t = env._t
    ahead = env._positions[t + 1 : t + 1 + env.horizon]
    ahead = np.pad(ahead, ((0, env.horizon - len(ahead)), (0, 0)), mode="edge")
    return {"intention": int(env._classes[t]), "trajectory": ahead.astype(np.float32)}


# --- TaskStreamEnv -------------------------------------------------------------------------------
def test_n_history_needs_one_frame_more_than_it_holds(card_graph):
    frames = TaskStreamEnv(card_graph, horizon=1).reset(seed=0)[1]["frames"]
    with pytest.raises(StreamError, match=rf"an episode has {frames} frames but n_history={frames} needs at least"):
        TaskStreamEnv(card_graph, n_history=frames, horizon=1).reset(seed=0)
    # One frame fewer fits: the episode is the first observation and one step.
    env = TaskStreamEnv(card_graph, n_history=frames - 1, horizon=1)
    _, info = env.reset(seed=0)
    assert info["frame"] == frames - 2
    _, _, terminated, _, info = env.step(_still(env))
    assert terminated and info["frame"] == frames - 1


def test_action_progress_runs_from_one_over_its_length_to_one(card_graph):
    env = TaskStreamEnv(card_graph, n_history=2, horizon=1)
    _, info = env.reset(seed=0)
    names, fractions = [info["action_name"]], [info["action_progress"]]
    terminated = False
    while not terminated:
        _, _, terminated, _, info = env.step(_still(env))
        names.append(info["action_name"])
        fractions.append(info["action_progress"])
    assert fractions[-1] == 1.0
    starts = [0] + [i for i in range(1, len(names)) if names[i] != names[i - 1]] + [len(names)]
    assert len(starts) > 10
    for a, b in itertools.pairwise(starts[1:]):  # every action seen whole (the first starts before frame 1)
        np.testing.assert_allclose(fractions[a:b], np.arange(1, b - a + 1) / (b - a))


def test_the_oracle_is_scored_right_on_every_intention(card_graph):
    env = TaskStreamEnv(card_graph, n_history=2, horizon=3)
    env.reset(seed=0)
    scored, terminated = 0, False
    while not terminated:
        _, reward, terminated, _, info = env.step(_oracle(env))
        if info["scored"]:
            scored += 1
            assert info["intention_correct"], info["scored_frame"]
            assert info["error_cm2"] < 1e-6 and reward == pytest.approx(env.intention_bonus)
    assert scored > 100


def test_writing_into_the_observation_from_reset_leaves_the_history_alone(card_graph):
    env = TaskStreamEnv(card_graph, n_history=3, horizon=1)
    obs, _ = env.reset(seed=0)
    kept = obs.copy()
    obs[:] = 42.0
    _, _, _, _, info = env.step(_still(env))
    np.testing.assert_array_equal(info["history"][-2], kept)


def test_a_task_whose_labels_are_not_class_indices_streams(tmp_path):
    text = re.sub(r"^(action \w+ += )(\d+)", lambda m: f"{m.group(1)}{int(m.group(2)) + 100}",
                  CARD_TASK.read_text(), flags=re.MULTILINE)
    graph = tg.parse(text, str(tmp_path / "shifted.aog"))
    assert sorted(graph.labels.values()) == list(range(100, 112))
    env = TaskStreamEnv(graph, layout=CARD_LAYOUT, n_history=2, horizon=1)
    _, info = env.reset(seed=0)
    for _ in range(60):
        assert info["label"] == graph.labels[info["action_name"]] >= 100
        assert info["intention"] == graph.index[info["action_name"]]
        _, _, _, _, info = env.step(_still(env))


@pytest.mark.parametrize("bonus", [math.nan, math.inf])
def test_a_non_finite_intention_bonus_is_refused(card_graph, bonus):
    with pytest.raises(StreamError, match=r"intention_bonus must be a finite number >= 0"):
        TaskStreamEnv(card_graph, intention_bonus=bonus)


# --- spaces --------------------------------------------------------------------------------------
def test_trajectory_space_uses_its_bound(card_graph):
    box = trajectory_space(2, bound=1.5)
    assert box.shape == (2, 3) and box.low.min() == -1.5 and box.high.max() == 1.5
    assert trajectory_space(2).high.max() == TRAJECTORY_BOUND
    traj = prediction_space(card_graph, 4, bound=2.0)["trajectory"]
    assert traj.shape == (4, 3) and np.all(traj.low == -2.0) and np.all(traj.high == 2.0)


# --- synthetic: layouts and placement --------------------------------------------------------------
def test_the_placement_scatter_lies_in_the_table_plane(card_graph):
    layout = load_layout(CARD_LAYOUT, card_graph)
    subject = SUBJECTS["brisk"]
    body = np.asarray(subject.body_offset_cm) * 0.01
    placed = subject_places(layout, subject)
    placed["<rest>"] = rest_position(layout, subject)
    originals = {**layout.places, "<rest>": layout.rest}
    for name, point in placed.items():
        shift = point - originals[name] - body
        assert np.linalg.norm(shift) > 1e-4, name  # brisk has 2 cm of scatter
        assert abs(float(np.dot(shift, layout.up))) < 1e-12, name


def test_up_is_normalised(tmp_path, small_graph):
    layout = _small_layout(tmp_path, small_graph, up="[0, 5, 0]")
    np.testing.assert_allclose(layout.up, [0, 1, 0])
    assert np.linalg.norm(layout.up) == pytest.approx(1.0)


def test_default_amplitudes_do_not_depend_on_the_layout_units(tmp_path, small_graph):
    in_cm = _small_layout(tmp_path, small_graph, units="cm")
    in_m = _small_layout(tmp_path, small_graph, units="m")
    np.testing.assert_allclose(in_m.actions["c"].target, in_cm.actions["c"].target)
    np.testing.assert_allclose(in_m.actions["c"].amplitude, in_cm.actions["c"].amplitude)
    np.testing.assert_allclose(in_m.actions["c"].amplitude, [0.004, 0.0005, 0.003])  # the writing default, metres


def test_a_layout_object_of_another_task_with_the_same_actions_is_refused(tmp_path, small_graph):
    layout = _small_layout(tmp_path, small_graph)
    other = tg.parse("task other\naction a\naction b\naction c\naction back\ngoal <- a & b & c\n")
    assert set(other.actions) == set(layout.actions)
    with pytest.raises(LayoutError, match=r"this layout is for task 'small'.*load the layout of task 'other'"):
        resolve_layout(layout, other)
    assert resolve_layout(layout, small_graph) is layout


@pytest.mark.parametrize("pull, end", [(0.0, [1.0, 0, 0]), (0.25, [0.75, 0, 0]), (1.0, [0.0, 0, 0])])
def test_end_point_moves_the_start_back_by_pull(pull, end):
    spec = ActionSpec("a", "gluing", np.zeros(3), 1.0, origin=np.zeros(3), pull=pull)
    start, target = np.array([1.0, 0, 0]), np.array([0.0, 0, 0])
    np.testing.assert_allclose(spec.end_point(start, target, np.zeros(3)), end)
    np.testing.assert_allclose(spec.end_point(start, target + 0.5, np.zeros(3)), np.asarray(end) + 0.5)
    assert spec.end_point(start, target, None) is target  # without an origin: always the target


# --- synthetic: actions and episodes ----------------------------------------------------------------
def test_a_very_short_action_still_has_two_frames(tmp_path, small_graph):
    layout = _small_layout(tmp_path, small_graph, c_duration=0.01)
    path = synthesize_action(small_graph, layout, "steady", "c", layout.rest, np.random.default_rng(0))
    assert path.shape == (2, 3)


def test_a_nan_duration_is_a_layout_error(tmp_path, small_graph):
    layout = _small_layout(tmp_path, small_graph)
    broken = dataclasses.replace(layout.actions["c"], duration=math.nan)
    layout = dataclasses.replace(layout, actions={**layout.actions, "c": broken})
    with pytest.raises(LayoutError, match=r"action 'c' would last nan s, more than 600 s"):
        synthesize_action(small_graph, layout, "steady", "c", layout.rest, np.random.default_rng(0))


def test_episode_i_draws_from_the_seed_its_index_and_the_subject_seed(card_graph):
    layout = load_layout(CARD_LAYOUT, card_graph)
    subject = SUBJECTS["brisk"]
    episodes = synthesize_episodes(card_graph, subject=subject, episodes=2, seed=3, layout=layout)
    for i, ep in enumerate(episodes):
        alone = synthesize_episode(card_graph, layout, subject, np.random.default_rng([3, i, subject.seed]), session=str(i))
        assert ep.meta["execution"] == alone.meta["execution"]
        np.testing.assert_array_equal(ep.positions, alone.positions)


def test_episodes_draw_different_executions(card_graph):
    episodes = synthesize_episodes(card_graph, subject="steady", episodes=10, seed=0)
    assert len({tuple(ep.meta["execution"]) for ep in episodes}) > 1


def test_a_faster_subject_gives_shorter_episodes(card_graph):
    slow = synthesize_episodes(card_graph, subject=Subject("slow", speed=0.5), episodes=2, seed=0)
    fast = synthesize_episodes(card_graph, subject=Subject("fast", speed=2.0), episodes=2, seed=0)
    for s, f in zip(slow, fast):
        assert s.meta["execution"] == f.meta["execution"]  # the same seeds: only the pace differs
        assert f.frames < 0.5 * s.frames


# --- action_statistics -----------------------------------------------------------------------------
def test_a_segment_s_speed_counts_the_step_into_its_first_frame(small_graph):
    pos = np.zeros((6, 3))
    pos[3:, 0] = 1.0  # the hand jumps 1 m into b's first frame, then stays
    ep = Episode(pos, [0, 0, 0, 1, 1, 1], np.ones(6, bool), np.arange(6) / 20.0)
    stats = action_statistics([ep], small_graph)
    assert stats["a"]["speed_cm_s"] == 0.0
    assert stats["b"]["speed_cm_s"] == pytest.approx(100.0 * 20 / 3)  # 1 m over its 3 steps, at 20 Hz


def test_a_step_from_or_to_an_invalid_frame_is_not_counted(small_graph):
    valid = np.ones(6, bool)
    valid[2] = False
    clean = np.zeros((6, 3))
    garbage = clean.copy()
    garbage[2] = 50.0  # what a lost frame may hold
    stats = action_statistics([Episode(garbage, [0, 0, 0, 1, 1, 1], valid, np.arange(6) / 20.0)], small_graph)
    assert stats == action_statistics([Episode(clean, [0, 0, 0, 1, 1, 1], valid, np.arange(6) / 20.0)], small_graph)
    assert stats["a"]["speed_cm_s"] == 0.0 and stats["b"]["speed_cm_s"] == 0.0


# --- Episode -----------------------------------------------------------------------------------------
def test_an_unknown_episode_kind_is_refused():
    with pytest.raises(EpisodeError, match=r"kind must be one of \('task', 'action'\); got 'bogus'"):
        Episode(np.zeros((2, 3)), [0, 0], [True, True], [0.0, 1.0], kind="bogus")


def test_a_clip_s_start_is_its_first_frame_in_the_episode():
    pos = np.arange(15, dtype=float).reshape(5, 3)
    ep = Episode(pos, [0, 0, 1, 1, 1], np.ones(5, bool), np.arange(5.0), source="x")
    clips, segments = ep.clips(), ep.segments()
    assert [c.meta["start"] for c in clips] == [a for _, a, _ in segments] == [0, 2]
    for clip, (label, a, b) in zip(clips, segments):
        assert clip.kind == "action" and clip.source == f"x#{a}:{b}" and set(clip.labels) == {label}
        np.testing.assert_array_equal(clip.positions, ep.positions[a:b])


# --- recording checks ----------------------------------------------------------------------------------
def test_a_bad_position_names_the_joint_that_holds_it():
    pos = np.zeros((3, 2, 3))
    pos[1, 1, 0] = np.nan
    with pytest.raises(EpisodeRejected, match=r"^frame 1: joint 1 position \(nan, 0, 0\) is not finite"):
        check_recording(Episode(pos, [0, 0, 0], np.ones(3, bool), np.arange(3.0)))
    pos[1, 1, 0] = 2e4
    with pytest.raises(EpisodeRejected, match=r"^frame 1: joint 1 position \(2e\+04, 0, 0\) is more than 10000 m"):
        check_recording(Episode(pos, [0, 0, 0], np.ones(3, bool), np.arange(3.0)))
