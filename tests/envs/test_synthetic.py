"""The synthetic human: motion kernels against naive references, layouts, subjects, episodes, the fit."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from envs import motion
from envs.synthetic import (
    DEFAULT_SUBJECT,
    FPS,
    SUBJECTS,
    LayoutError,
    Subject,
    SyntheticError,
    UnknownSubjectError,
    action_statistics,
    default_layout_path,
    get_subject,
    load_layout,
    synthesize_action,
    synthesize_episodes,
)

ROOT = Path(__file__).resolve().parents[2]
CARD_LAYOUT = ROOT / "tasks" / "card_making.layout.yaml"


# --- motion kernels ------------------------------------------------------------------------------
def test_minimum_jerk_is_the_quintic_with_rest_to_rest_boundary_conditions():
    # Reference: solve for the quintic with s, s', s'' = 0 at 0 and s = 1, s' = s'' = 0 at 1.
    rows = []
    for t, derivative in [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]:
        row = []
        for k in range(6):
            coef = math.prod(range(k - derivative + 1, k + 1)) if k >= derivative else 0
            row.append(coef * (t ** (k - derivative) if k >= derivative else 0))
        rows.append(row)
    coefs = np.linalg.solve(np.array(rows, float), np.array([0, 0, 0, 1, 0, 0], float))
    tau = np.linspace(0, 1, 101)
    reference = sum(c * tau**k for k, c in enumerate(coefs))
    np.testing.assert_allclose(motion.minimum_jerk(tau), reference, atol=1e-12)  # float64 rounding only
    assert motion.minimum_jerk(np.array([-1.0, 2.0])).tolist() == [0.0, 1.0]  # clipped outside [0, 1]


def test_via_point_bends_sideways_and_lifts():
    start, target, up = np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 2.0, 0])
    via = motion.via_point(start, target, up, curvature=0.2, side=1.0, lift=0.05)
    lateral = np.cross([0, 1, 0], [1, 0, 0])  # (0, 0, -1)
    np.testing.assert_allclose(via, [0.5, 0.05, 0] + 0.2 * lateral, atol=1e-12)
    mirrored = motion.via_point(start, target, up, curvature=0.2, side=-1.0, lift=0.05)
    np.testing.assert_allclose(mirrored, [0.5, 0.05, 0] - 0.2 * lateral, atol=1e-12)
    # A vertical chord has no sideways direction: only the lift applies.
    straight_up = motion.via_point(start, np.array([0, 1.0, 0]), up, 0.2, 1.0, 0.0)
    np.testing.assert_allclose(straight_up, [0, 0.5, 0], atol=1e-12)


def test_curved_reach_ends_on_target_and_passes_the_via_point_half_way():
    start, target = np.array([0.0, 0, 0]), np.array([0.3, 0, 0.1])
    via = np.array([0.15, 0.04, 0.0])
    path = motion.curved_reach(start, target, via, frames=40)
    assert path.shape == (40, 3)
    np.testing.assert_allclose(path[-1], target, atol=1e-12)
    np.testing.assert_allclose(path[19], via, atol=1e-12)  # frame 19 is tau = 20/40 = 1/2, where s = 1/2
    # Bell-shaped speed: slow at both ends, fastest in the middle.
    speed = np.linalg.norm(np.diff(np.vstack([start, path]), axis=0), axis=1)
    assert speed.argmax() in range(15, 25) and speed[0] < 0.1 * speed.max() and speed[-1] < 0.1 * speed.max()


def test_curved_reach_overshoot_goes_past_the_target_and_settles_on_it():
    start, target = np.zeros(3), np.array([0.2, 0, 0])
    plain = motion.curved_reach(start, target, target / 2, frames=40)
    over = motion.curved_reach(start, target, target / 2, frames=40, overshoot=0.1)
    assert plain[:, 0].max() <= 0.2 + 1e-12
    assert over[:, 0].max() > 0.2 + 0.005  # peak 2 cm bump at tau = 3/4, where the path is still ~1 cm short
    np.testing.assert_allclose(over[-1], target, atol=1e-12)


def test_strokes_vanish_at_both_ends_and_stay_within_the_amplitude():
    rng = np.random.default_rng(0)
    amp = np.array([0.01, 0.002, 0.005])
    out = motion.strokes(60, FPS, 1.5, amp, np.array([1, 2, 1]), np.array([0, 0, math.pi / 2]), rng)
    assert out.shape == (60, 3)
    np.testing.assert_allclose(out[-1], 0.0, atol=1e-15)
    assert np.all(np.abs(out) <= amp + 1e-15)
    assert np.abs(out[20:40]).max(axis=0)[0] > 0.5 * amp[0]  # it does move in the middle


def test_tremor_and_ar1_noise_have_the_stated_statistics():
    rng = np.random.default_rng(1)
    tremor = motion.tremor(20000, 0.002, FPS, rng)
    # 20000 correlated samples: the sample std is within a few percent; 10% leaves a wide margin.
    np.testing.assert_allclose(tremor.std(axis=0), 0.002, rtol=0.1)
    assert not motion.tremor(10, 0.0, FPS, rng).any()
    noise = motion.ar1_noise(20000, 0.003, 0.6, rng)
    np.testing.assert_allclose(noise.std(axis=0), 0.003, rtol=0.05)
    lag1 = [np.corrcoef(noise[1:, i], noise[:-1, i])[0, 1] for i in range(3)]
    np.testing.assert_allclose(lag1, 0.6, atol=0.03)  # standard error ~ 0.006 at n = 20000


def test_alpha_beta_smooth_matches_the_matrix_form_of_the_filter():
    rng = np.random.default_rng(2)
    z = np.cumsum(rng.normal(size=(50, 3)), axis=0)
    alpha = rng.uniform(0.2, 1.0, size=50)
    got = motion.alpha_beta_smooth(z, alpha)
    # Reference: state (position, velocity) per axis, F = [[1, 1], [0, 1]], gain K = [a, b].
    F = np.array([[1.0, 1.0], [0.0, 1.0]])
    for axis in range(3):
        state = np.array([z[0, axis], 0.0])
        ref = [state[0]]
        for t in range(1, 50):
            gain = np.array([alpha[t], alpha[t] ** 2 / (2 - alpha[t])])
            prior = F @ state
            state = prior + gain * (z[t, axis] - prior[0])
            ref.append(state[0])
        np.testing.assert_allclose(got[:, axis], ref, atol=1e-10)  # same operations, reordered: rounding only
    np.testing.assert_array_equal(motion.alpha_beta_smooth(z, np.ones(50)), z)  # alpha = 1 passes through


def test_alpha_beta_smooth_tracks_a_ramp_without_bias():
    ramp = np.outer(np.arange(200.0), [0.01, -0.02, 0.0])
    out = motion.alpha_beta_smooth(ramp, np.full(200, 0.3))
    np.testing.assert_allclose(out[-1], ramp[-1], atol=1e-8)  # a constant-velocity target has no steady error


def test_kinect_sensor_without_noise_or_smoothing_is_the_identity():
    path = np.random.default_rng(3).normal(size=(30, 3))
    np.testing.assert_array_equal(motion.kinect_sensor(path, 0.0, 0.0, np.random.default_rng(0), FPS, burst_rate=0.0), path)


# --- layouts -------------------------------------------------------------------------------------
def test_bundled_layout_loads_in_metres_with_every_action(card_graph):
    layout = load_layout(None, card_graph)
    assert default_layout_path(card_graph) == CARD_LAYOUT
    assert list(layout.actions) == list(card_graph.actions)
    np.testing.assert_allclose(layout.rest, [-0.093, -0.058, 0.778])  # written in cm
    assert layout.actions["take_card"].place == "card"
    np.testing.assert_allclose(layout.actions["take_card"].target, layout.places["card"])
    assert layout.actions["draw_lines"].origin is not None and layout.actions["draw_lines"].pull == 0.3


GOOD = """\
units: cm
rest: [0, 0, 50]
places: {a_spot: [10, 0, 50]}
actions:
  a: {motion: reach_and_take, to: a_spot, duration: 1.0}
  b: {motion: reach_and_take, to: [-10, 0, 50], duration: 1.0}
  c: {motion: writing, from: [0, 0, 50], to: [2, 0, 50], duration: 2.0}
  back: {motion: bring_back, to: [0, 0, 50], duration: 1.0}
"""


def _write(tmp_path, text: str) -> Path:
    path = tmp_path / "small.layout.yaml"
    path.write_text(text)
    return path


def test_a_small_layout_loads(tmp_path, small_graph):
    layout = load_layout(_write(tmp_path, GOOD), small_graph)
    np.testing.assert_allclose(layout.actions["b"].target, [-0.1, 0, 0.5])
    np.testing.assert_allclose(layout.actions["c"].amplitude, [0.004, 0.0005, 0.003])  # the writing default, cm -> m


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("  back: {motion: bring_back, to: [0, 0, 50], duration: 1.0}\n", "",
         r"small\.layout\.yaml: the layout has no entry for action\(s\) 'back' of task 'small'; add them"),
        ("actions:\n", "actions:\n  d: {motion: writing, to: [0, 0, 0], duration: 1}\n",
         r"small\.layout\.yaml: 'd' is not an action of task 'small' \(its actions: a, b, c, back\)"),
        ("motion: writing", "motion: knitting", r"action 'c': unknown motion 'knitting'; choose one of reach_and_take"),
        ("to: a_spot", "to: b_spot", r"'to' names place 'b_spot', which is not under 'places' \(a_spot\)"),
        ("to: [-10, 0, 50]", "to: [-10, 0]", r"action 'b' 'to' must be a list of 3 finite numbers"),
        ("to: [-10, 0, 50]", "to: [-10, .nan, 50]", r"must be a list of 3 finite numbers"),
        ("units: cm", "units: inch", r"units must be one of m, cm, mm; got 'inch'"),
        ("rest: [0, 0, 50]\n", "", r"missing 'rest'"),
        ("duration: 2.0}", "duration: 0}", r"action 'c': 'duration' must be > 0; got 0"),
        ("duration: 2.0}", "duration: two}", r"action 'c': 'duration' must be a number; got 'two'"),
        ("duration: 2.0}", "duration: 1" + "0" * 400 + "}", r"action 'c': 'duration' must be a number; got 1000"),
        ("duration: 2.0}", "duration: 2.0, speed: 3}", r"action 'c': unknown key\(s\) 'speed'"),
        ("to: [2, 0, 50], duration: 2.0}", "duration: 2.0}", r"action 'c': missing 'to'"),
        ("from: [0, 0, 50], ", "pull: 0.5, ", r"'pull' needs 'from'"),
        ("from: [0, 0, 50], ", "from: [0, 0, 50], pull: 1.5, ", r"'pull' must be in \[0, 1\]; got 1.5"),
        ("units: cm", "units: cm\nspeed: 2", r"unknown key\(s\) 'speed'; allowed:"),
        ("units: cm", "units: cm\ntask: chair", r"the layout is for task 'chair', not 'small'"),
        ("units: cm", "units: cm\nup: [0, 0, 0]", r"'up' must not be the zero vector"),
        ("  a: {motion", "  a: [motion", r"small\.layout\.yaml:\d+:\d+: not valid YAML"),
        ("units: cm", "units: [cm]", r"units must be one of m, cm, mm; got \['cm'\]"),
        ("units: cm", "units: {cm: 1}", r"units must be one of m, cm, mm; got \{'cm': 1\}"),
        ("motion: writing", "motion: [writing]", r"action 'c': unknown motion \['writing'\]; choose one of"),
        ("duration: 2.0}", "duration: 1e300}",
         (r"action 'c': 'duration' must be a number; got '1e300' \(YAML reads a number with an exponent only with a "
          r"decimal point and a signed exponent: write 1\.0e\+300\)")),
        ("duration: 2.0}", "duration: 25E-2}", r"got '25E-2' \(YAML reads .*: write 25\.0e-2\)"),
        ("duration: 2.0}", "duration: 2.e3}", r"got '2\.e3' \(YAML reads .*: write 2\.0e\+3\)"),
    ],
)
def test_layout_errors_name_the_file_and_the_problem(tmp_path, small_graph, old, new, message):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(LayoutError, match=message) as info:
        load_layout(path, small_graph)
    assert str(info.value).startswith(str(path)) and info.value.exit_code == 2


def test_a_number_that_is_no_number_gets_no_exponent_hint(tmp_path, small_graph):
    path = _write(tmp_path, GOOD.replace("duration: 2.0}", "duration: 1e3x}"))
    with pytest.raises(LayoutError, match=r"'duration' must be a number; got '1e3x'$"):
        load_layout(path, small_graph)


@pytest.mark.parametrize("change", ["duration: 1.0e+300}", "duration: 1.0e+6}"])
def test_an_action_lasting_absurdly_long_is_a_layout_error(tmp_path, small_graph, change):
    layout = load_layout(_write(tmp_path, GOOD.replace("duration: 2.0}", change)), small_graph)
    with pytest.raises(LayoutError, match=r"small\.layout\.yaml: action 'c' would last .* s, more than 600 s; check"):
        synthesize_action(small_graph, layout, DEFAULT_SUBJECT, "c", layout.rest, np.random.default_rng(0))


def test_layout_that_is_not_a_mapping_or_missing(tmp_path, small_graph):
    with pytest.raises(LayoutError, match=r"a layout must be a YAML mapping"):
        load_layout(_write(tmp_path, "- 1\n- 2\n"), small_graph)
    with pytest.raises(LayoutError, match=r"nothing\.layout\.yaml: layout file not found"):
        load_layout(tmp_path / "nothing.layout.yaml", small_graph)
    with pytest.raises(LayoutError, match=r"missing 'actions'"):
        load_layout(_write(tmp_path, "rest: [0, 0, 0]\n"), small_graph)


def test_a_layout_of_another_task_is_refused(card_graph, small_graph, tmp_path):
    layout = load_layout(_write(tmp_path, GOOD), small_graph)
    with pytest.raises(LayoutError, match=r"this layout is for task 'small'"):
        synthesize_episodes(card_graph, subject=DEFAULT_SUBJECT, episodes=1, seed=0, layout=layout)


# --- subjects ------------------------------------------------------------------------------------
def test_subjects_registry():
    assert DEFAULT_SUBJECT in SUBJECTS and len(SUBJECTS) >= 5
    assert get_subject(SUBJECTS["brisk"]) is SUBJECTS["brisk"]
    with pytest.raises(UnknownSubjectError, match=r"unknown synthetic subject 'bob'; choose one of steady, brisk"):
        get_subject("bob")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"speed": 0.0}, r"subject 'x': speed must be a finite number > 0; got 0.0"),
        ({"speed": float("inf")}, r"speed must be a finite number > 0; got inf"),
        ({"speed": 10**400}, r"speed must be a finite number > 0; got 1000"),  # was an OverflowError
        ({"smoothing": 1.0}, r"smoothing must be a number in \[0, 1\); got 1.0"),
        ({"seed": -1}, r"seed must be an integer >= 0; got -1"),
        ({"seed": True}, r"seed must be an integer >= 0; got True"),
        ({"tremor_cm": -0.1}, r"tremor_cm must be a finite number >= 0; got -0.1"),
        ({"tremor_cm": float("inf")}, r"tremor_cm must be a finite number >= 0; got inf"),
        ({"curvature": float("nan")}, r"curvature must be a finite number >= 0; got nan"),
        ({"curvature": "0.1"}, r"curvature must be a finite number >= 0; got '0.1'"),
        ({"side": float("nan")}, r"side must be a finite number; got nan"),
        ({"body_offset_cm": (1.0, 2.0)}, r"body_offset_cm must be 3 finite numbers \(cm\)"),
        ({"body_offset_cm": (float("nan"), 0, 0)}, r"body_offset_cm must be 3 finite numbers"),
        ({"body_offset_cm": ("a", "b", "c")}, r"body_offset_cm must be 3 finite numbers"),
    ],
)
def test_subject_parameters_are_checked(kwargs, message):
    """The non-finite, non-numeric and bool values were accepted before (or raised a raw TypeError), and
    failed later in synthesis: an action lasting nan s, or a raw numpy error."""
    with pytest.raises(SyntheticError, match=message):
        Subject("x", **kwargs)


def test_a_subject_takes_numpy_numbers_and_a_seed_of_numpy_s_integers():
    subject = Subject("x", speed=np.float32(1.5), seed=np.int64(3))
    assert subject.seed == 3 and type(subject.seed) is int


def test_a_reach_to_the_rest_place_from_there_takes_its_duration(tmp_path):
    """'to' equal to 'rest' with the hand exactly there (variability 0): a ZeroDivisionError before."""
    import taskgraph as tg
    from envs.synthetic import load_layout, synthesize_episodes

    graph = tg.parse("task t\naction a\naction b\nb <- a\ngoal <- b\n")
    (tmp_path / "l.yaml").write_text("units: cm\nrest: [0, 0, 50]\nactions:\n"
                                     "  a: {motion: reach_and_take, to: [0, 0, 50], duration: 1.0}\n"
                                     "  b: {motion: reach_and_take, to: [10, 0, 50], duration: 1.0}\n")
    still = Subject("still", variability=0.0, jitter_cm=0.0, tremor_cm=0.0)
    (episode,) = synthesize_episodes(graph, subject=still, episodes=1, seed=0, layout=load_layout(tmp_path / "l.yaml", graph))
    frames_of_a = int((episode.labels == episode.labels[0]).sum())
    assert episode.labels[0] == graph.labels["a"] and 2 <= frames_of_a <= 2 * 20  # about its 1 s at 20 Hz


def _windows(episodes, n=20, m=10, stride=4):
    """(history positions flattened, next m positions flattened) windows, metres."""
    xs, ys = [], []
    for ep in episodes:
        p = ep.positions[:, 0].astype(np.float64)
        for t in range(n, len(p) - m, stride):
            xs.append(p[t - n : t].ravel())
            ys.append(p[t : t + m].ravel())
    return np.array(xs), np.array(ys)


def _ridge(x, y):
    mean = x.mean(axis=0)
    a = np.c_[x - mean, np.ones(len(x))]
    return mean, np.linalg.solve(a.T @ a + 1e-4 * np.eye(a.shape[1]), a.T @ y)


def _mse_cm2(model, x, y):
    mean, w = model
    pred = np.c_[x - mean, np.ones(len(x))] @ w
    return float(((pred - y).reshape(len(y), -1, 3) ** 2).sum(-1).mean()) * 1e4


def test_a_model_of_the_default_subject_does_worse_on_each_other(card_graph):
    # A linear trajectory predictor (ridge on the last 20 positions) fitted to the default subject is
    # clearly worse on another subject's motion than the same predictor fitted to that subject.
    train = {s: _windows(synthesize_episodes(card_graph, subject=s, episodes=8, seed=0)) for s in SUBJECTS}
    test = {s: _windows(synthesize_episodes(card_graph, subject=s, episodes=3, seed=100)) for s in SUBJECTS}
    default = _ridge(*train[DEFAULT_SUBJECT])
    for name in SUBJECTS:
        if name == DEFAULT_SUBJECT:
            continue
        own = _mse_cm2(_ridge(*train[name]), *test[name])
        transferred = _mse_cm2(default, *test[name])
        assert transferred > 1.25 * own, (name, transferred, own)  # measured ratios are 1.5-2.6


def test_lefty_bends_reaches_the_other_way(card_graph):
    layout = load_layout(None, card_graph)
    start = layout.rest
    flat = {n: Subject(n, curvature=0.3, side=s, lift=0.0, overshoot=0.0, tremor_cm=0.0, variability=0.0)
            for n, s in (("right", 1.0), ("left", -1.0))}
    paths = {n: synthesize_action(card_graph, layout, s, "take_card", start, np.random.default_rng(0)) for n, s in flat.items()}
    chord = layout.places["card"] - start
    side = np.cross(layout.up, chord)
    offsets = {n: (p[len(p) // 2] - start) @ side for n, p in paths.items()}
    assert offsets["right"] > 0 > offsets["left"]


# --- synthesis -----------------------------------------------------------------------------------
def test_synthesize_action_starts_next_to_the_hand_and_ends_at_the_item(card_graph):
    layout = load_layout(None, card_graph)
    subject = SUBJECTS[DEFAULT_SUBJECT]
    start = layout.rest
    path = synthesize_action(card_graph, layout, subject, 0, start, np.random.default_rng(0))  # label 0 = take_card
    assert path.ndim == 2 and path.shape[1] == 3 and 25 <= len(path) <= 50
    assert np.linalg.norm(path[0] - start) < 0.01  # first frame is 1/20 s after the start: < 1 cm away
    assert np.linalg.norm(path[-1] - layout.places["card"]) < 0.04  # scatter 0.8 cm per axis, tremor 0.2 mm


def test_synthesize_episodes_is_deterministic_and_valid(card_graph):
    import taskgraph as tg

    a = synthesize_episodes(card_graph, subject=DEFAULT_SUBJECT, episodes=3, seed=7)
    b = synthesize_episodes(card_graph, subject=DEFAULT_SUBJECT, episodes=3, seed=7)
    c = synthesize_episodes(card_graph, subject=DEFAULT_SUBJECT, episodes=1, seed=8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.positions, y.positions)
        np.testing.assert_array_equal(x.labels, y.labels)
    assert not np.array_equal(a[0].positions[:50], c[0].positions[:50])
    # Episode i does not depend on how many were asked for.
    np.testing.assert_array_equal(synthesize_episodes(card_graph, subject=DEFAULT_SUBJECT, episodes=1, seed=7)[0].positions, a[0].positions)
    names = {v: k for k, v in card_graph.labels.items()}
    for ep in a:
        assert ep.kind == "task" and ep.subject == DEFAULT_SUBJECT and ep.source == f"synthetic:{DEFAULT_SUBJECT}"
        assert ep.positions.dtype == np.float32 and ep.valid.all()
        np.testing.assert_allclose(ep.timestamps, np.arange(ep.frames) / 20.0)
        sequence = [names[label] for label, _, _ in ep.segments()]
        assert sequence == ep.meta["execution"] and sum(ep.meta["action_frames"]) == ep.frames
        assert tg.is_complete(card_graph, [s for s in sequence if s in card_graph.steps])
        wrist = ep.positions[:, 0]
        assert np.abs(wrist).max() < 1.5  # metres, not centimetres
        assert np.linalg.norm(np.diff(wrist, axis=0), axis=1).max() < 0.05  # no jump over 5 cm in 1/20 s


def test_synthesized_episodes_pass_the_dataset_validator(card_graph):
    from envs.dataset import validate_episode

    for ep in synthesize_episodes(card_graph, subject="lefty", episodes=2, seed=0):
        validate_episode(card_graph, ep)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"episodes": -1, "seed": 0}, r"episodes must be an integer >= 0; got -1"),
        ({"episodes": 2.5, "seed": 0}, r"episodes must be an integer >= 0; got 2.5"),
        ({"episodes": 1, "seed": -3}, r"seed must be an integer >= 0; got -3"),
    ],
)
def test_synthesize_episodes_rejects_bad_counts(card_graph, kwargs, message):
    with pytest.raises(SyntheticError, match=message):
        synthesize_episodes(card_graph, subject=DEFAULT_SUBJECT, **kwargs)


def test_action_statistics_matches_a_hand_computed_example(small_graph):
    from envs.episode import Episode

    # Two actions: 'a' (label 0) moves 1 cm per frame along x for 4 frames, then 'b' (label 1)
    # moves 2 cm per frame for 3 frames. Frame rate 20 Hz.
    x = np.array([0, 1, 2, 3, 5, 7, 9], dtype=float) / 100
    ep = Episode(positions=np.stack([x, 0 * x, 0 * x], axis=1), labels=[0, 0, 0, 0, 1, 1, 1],
                 valid=np.ones(7, bool), timestamps=np.arange(7) / 20.0)
    stats = action_statistics([ep], small_graph)
    assert stats["a"] == {"count": 1, "duration_s": 4 / 20, "speed_cm_s": pytest.approx(1.0 * 20)}  # 3 steps of 1 cm
    assert stats["b"] == {"count": 1, "duration_s": 3 / 20, "speed_cm_s": pytest.approx(2.0 * 20)}  # step into it counts
    assert set(stats) == {"a", "b"}


@pytest.mark.data
def test_default_subject_is_within_30_percent_of_actor_a(card_graph, kinect_path):
    from envs.importers import import_kinect

    actor = action_statistics(import_kinect(kinect_path, "train"), card_graph)
    synth = action_statistics(synthesize_episodes(card_graph, subject=DEFAULT_SUBJECT, episodes=40, seed=0), card_graph)
    assert set(actor) == set(synth) == set(card_graph.actions)
    for name in card_graph.actions:
        for key in ("duration_s", "speed_cm_s"):
            ratio = synth[name][key] / actor[name][key]
            assert 0.7 <= ratio <= 1.3, (name, key, ratio)
