"""The online pipeline: the same numbers as the offline stream, graph decoding, whole-task scores."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from envs.synthetic import synthesize_episodes
from predictor.config import PredictorConfig
from predictor.errors import DataError
from predictor.model import MultiTaskPredictor
from predictor.online import OnlinePipeline, action_frames, completed_sets
from predictor.whole_task import whole_task_metrics


@pytest.fixture
def tiny_model(card_graph, seed):
    import torch

    model = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8), len(card_graph.actions))
    model.eval()
    with torch.no_grad():  # a trained model is not needed to compare two streams; random weights differ from 0
        for p in model.parameters():
            p.normal_(0, 0.3)
    return model


@pytest.fixture
def episode(card_graph):
    return synthesize_episodes(card_graph, subject="lefty", episodes=1, seed=3)[0]


def short(episode, frames=120):
    from envs.episode import Episode

    return Episode(episode.positions[:frames], episode.labels[:frames], episode.valid[:frames],
                   episode.timestamps[:frames], subject=episode.subject, kind="task")


@pytest.mark.slow
@pytest.mark.parametrize("method,options", [("none", {}), ("nrls", {"block": "neuron"}), ("rls", {})])
def test_pipeline_errors_equal_the_offline_stream(card_graph, tiny_model, episode, method, options):
    from predictor.adapt.stream import run_stream

    ep = short(episode)
    offline = run_stream(tiny_model, [ep], card_graph, method, k=2, **options)
    pipe = OnlinePipeline(tiny_model, card_graph, adapt=method, k=2, adapt_options=options)
    trace = pipe.run_episode(ep)
    online = trace.error_cm2[np.isfinite(trace.error_cm2)]
    # A prediction made at frame t is scored at t + H; the offline stream lists it at t.
    assert len(online) == offline.samples
    np.testing.assert_allclose(online, offline.sq_error_cm2, rtol=1e-4)


@pytest.mark.parametrize("method,options", [("none", {}), ("nrls", {"block": "neuron"})])
def test_pipeline_errors_equal_the_offline_stream_across_lost_frames(card_graph, tiny_model, episode, method,
                                                                      options):
    """A lost frame blinds both for the same windows: the first real frame's velocity needs the one before."""
    from predictor.adapt.stream import run_stream

    ep = short(episode)
    ep.valid[[40, 41, 77]] = False
    offline = run_stream(tiny_model, [ep], card_graph, method, k=2, **options)
    pipe = OnlinePipeline(tiny_model, card_graph, adapt=method, k=2, adapt_options=options)
    trace = pipe.run_episode(ep)
    online = trace.error_cm2[np.isfinite(trace.error_cm2)]
    assert len(online) == offline.samples < 120 - 3 * tiny_model.config.horizon
    np.testing.assert_allclose(online, offline.sq_error_cm2, rtol=1e-4)
    if method != "none":
        assert pipe.adaptor.updates == offline.updates


def test_a_model_of_another_task_is_refused(card_graph, small_graph, tiny_model):
    with pytest.raises(DataError, match=r"the model predicts 12 actions but task '.*' has \d+"):
        OnlinePipeline(tiny_model, small_graph, adapt="none")


@pytest.mark.parametrize("method,options", [("nrls", {"block": "neuron"}), ("sgd", {"lr": 0.1})])
def test_intention_from_the_trained_or_the_adapted_weights(card_graph, tiny_model, episode, method, options):
    ep = short(episode, 80)

    def stream(adapt, **kwargs):
        pipe = OnlinePipeline(tiny_model, card_graph, adapt=adapt, k=2, **kwargs)
        outs = [pipe.step(p) for p in ep.positions[:, 0]]
        errors = np.array([o.error_cm2 for o in outs if o.error_cm2 is not None])
        return pipe, np.array([o.raw for o in outs]), errors

    _, static_raw, static_errors = stream("none")
    runs = {which: stream(method, adapt_options=options, intention=which) for which in ("trained", "adapted")}
    for pipe, _, errors in runs.values():
        assert pipe.adaptor.updates > 30
        assert not np.allclose(errors, static_errors, rtol=1e-3)  # the trajectory is the adapted one either way
    np.testing.assert_allclose(runs["trained"][2], runs["adapted"][2], rtol=1e-9)
    np.testing.assert_allclose(runs["trained"][1], static_raw, rtol=1e-5, atol=1e-7)  # the trained classifier
    assert np.abs(runs["adapted"][1] - static_raw).max() > 1e-4  # the adapted weights do change it


def test_pipeline_never_scores_before_the_future_is_seen(card_graph, tiny_model, episode):
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    outs = [pipe.step(p) for p in episode.positions[:40, 0]]
    first = next(o.frame for o in outs if o.trajectory is not None)
    scored = [o.frame for o in outs if o.error_cm2 is not None]
    assert first == tiny_model.config.min_history - 1
    assert scored[0] == first + tiny_model.config.horizon


@pytest.mark.parametrize("threads", [1, 2, None])
def test_a_frame_runs_on_the_pipelines_threads_and_gives_the_callers_back(card_graph, tiny_model, episode, threads):
    import torch

    before = torch.get_num_threads()
    caller = 3
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="nrls", adapt_options={"block": "tensor"}, threads=threads)
    seen = []
    inner = pipe.adaptor.update

    def update(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return inner(*args, **kwargs)

    pipe.adaptor.update = update
    try:
        torch.set_num_threads(caller)
        for position in episode.positions[:40, 0]:
            pipe.step(position)
            assert torch.get_num_threads() == caller
        pipe.reset()
        for i, position in enumerate(episode.positions[:40, 0]):
            pipe.feed(position, i / 20)
            assert torch.get_num_threads() == caller
    finally:
        torch.set_num_threads(before)
    assert seen and set(seen) == {caller if threads is None else threads}
    for bad in (0, 1.5, True, "2"):
        with pytest.raises(DataError, match="threads must be an integer >= 1"):
            OnlinePipeline(tiny_model, card_graph, adapt="none", threads=bad)


def test_bad_frames_are_refused(card_graph, tiny_model):
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    with pytest.raises(DataError, match=r"one wrist position \(3,\) in metres; got shape \(2,\)"):
        pipe.step([0.0, 1.0])
    out = pipe.step([np.nan, 0.0, 0.0])  # a lost frame: no prediction, no crash
    assert out.trajectory is None
    for junk in ("abc", [1j, 0, 0], np.array([True, False, True])):
        with pytest.raises(DataError, match=r"one wrist position \(3,\) in metres, real numbers"):
            pipe.step(junk)
    with pytest.raises(DataError, match=r"unknown decoder option: 'bogus' \(see taskgraph.GraphDecoder"):
        OnlinePipeline(tiny_model, card_graph, adapt="none", decoder_options={"bogus": 1})
    with pytest.raises(DataError, match="k must be an integer in 1..10"):
        OnlinePipeline(tiny_model, card_graph, k=11)


@pytest.mark.parametrize("method,options", [("none", {}), ("nrls", {"block": "neuron"})])
def test_a_frame_beyond_reach_is_a_lost_frame(card_graph, tiny_model, episode, method, options):
    """A glitch (3.4e38, a tracker's "no reading"; 1 km) streams exactly as a NaN frame does, with one warning."""
    ep = short(episode, 90)

    def stream(glitches):
        pipe = OnlinePipeline(tiny_model, card_graph, adapt=method, k=2, adapt_options=options)
        outs = []
        for t, p in enumerate(ep.positions[:, 0].astype(np.float64)):
            outs.append(pipe.step(glitches.get(t, p)))
        return pipe, outs

    lost, lost_outs = stream({40: np.array([np.nan, 0, 0]), 60: np.array([np.nan, 0, 0])})
    with pytest.warns(UserWarning, match=r"frame 40: wrist position .* lies more than 10 m from the sensor") as caught:
        far, far_outs = stream({40: np.array([3.4028235e38, 0, 0]), 60: np.array([0.2, 1e3, 0.5])})
    assert len(caught) == 1 and far.out_of_reach == 2 and lost.out_of_reach == 0
    for a, b in zip(lost_outs, far_outs):
        assert (a.trajectory is None) == (b.trajectory is None) and a.error_cm2 == b.error_cm2
        assert a.updated == b.updated and a.intention == b.intention
    assert far.adaptor.skipped == 0


def _stream(model, graph, positions, **options):
    pipe = OnlinePipeline(model, graph, adapt="nrls", k=2, adapt_options={"block": "neuron"}, **options)
    return pipe, [pipe.step(p) for p in positions]


def _same(outs_a, outs_b):
    for a, b in zip(outs_a, outs_b, strict=True):
        assert (a.trajectory is None) == (b.trajectory is None) and a.error_cm2 == b.error_cm2
        assert a.updated == b.updated and a.intention == b.intention


def test_a_tracker_jump_is_a_lost_frame_and_a_true_move_is_taken_up(card_graph, tiny_model, episode):
    positions = short(episode, 90).positions[:, 0].astype(np.float64)
    lost = np.array([np.nan, np.nan, np.nan])

    jumped = positions.copy()
    jumped[40] += [0.0, 1.0, 0.0]  # one frame 1 m off: a joint swap
    with_nan = positions.copy()
    with_nan[40] = lost
    pipe, outs = _stream(tiny_model, card_graph, jumped)
    _same(outs, _stream(tiny_model, card_graph, with_nan, max_jump_m=None)[1])
    assert pipe.jumps == 1 and pipe.adaptor.skipped == 0

    moved = positions.copy()
    moved[50:] += [0.5, 0.0, 0.0]  # the wrist is truly elsewhere from frame 50 on (say, the sensor was moved)
    expected = moved.copy()
    expected[50:52] = lost  # refused until 3 frames in a row agree
    pipe, outs = _stream(tiny_model, card_graph, moved)
    _same(outs, _stream(tiny_model, card_graph, expected, max_jump_m=None)[1])  # the same frames lost, ungated
    assert pipe.jumps == 2 and outs[-1].trajectory is not None

    first = positions.copy()
    first[0] += [0.0, 0.0, 1.0]  # the glitch is the first frame: the track moves to the wrist after 3 frames
    expected = first.copy()
    expected[1:3] = lost
    pipe, outs = _stream(tiny_model, card_graph, first)
    _same(outs, _stream(tiny_model, card_graph, expected, max_jump_m=None)[1])
    assert pipe.jumps == 2

    ungated, outs = _stream(tiny_model, card_graph, jumped, max_jump_m=None)
    assert ungated.jumps == 0 and outs[41].trajectory is not None  # taken as it came
    for bad, match in (({"max_jump_m": 0}, "max_jump_m must be a number of metres > 0, or None"),
                       ({"relock": 0}, "relock must be an integer >= 1")):
        with pytest.raises(DataError, match=match):
            OnlinePipeline(tiny_model, card_graph, adapt="none", **bad)


def test_jumps_apart_never_move_the_track_and_a_moving_wrist_is_followed(card_graph, tiny_model, episode):
    positions = short(episode, 90).positions[:, 0].astype(np.float64)
    apart = positions.copy()
    apart[[40, 42, 44]] = positions[39] + [0.0, 1.0, 0.0]  # the same wrong place, with real frames between
    expected = positions.copy()
    expected[[40, 42, 44]] = np.nan
    pipe, outs = _stream(tiny_model, card_graph, apart)
    _same(outs, _stream(tiny_model, card_graph, expected, max_jump_m=None)[1])
    assert pipe.jumps == 3

    moving = positions.copy()
    moving[50:] += [0.5, 0.0, 0.0]
    moving[51:] += [0.2, 0.0, 0.0]
    moving[52:] += [0.2, 0.0, 0.0]  # each jumped frame within 0.3 m of the one before, not of the first
    expected = moving.copy()
    expected[50:52] = np.nan
    pipe, outs = _stream(tiny_model, card_graph, moving)
    _same(outs, _stream(tiny_model, card_graph, expected, max_jump_m=None)[1])
    assert pipe.jumps == 2


def test_the_graph_model_and_joint_are_checked(card_graph, tiny_model, episode):
    with pytest.raises(DataError, match=r"graph must be a task graph \(taskgraph.load"):
        OnlinePipeline(tiny_model, "tasks/card_making.aog")
    with pytest.raises(DataError, match=r"model must be a trained predictor \(predictor.io.load_model"):
        OnlinePipeline("card.pt", card_graph)
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    with pytest.raises(DataError, match=r"joint must be an index in 0..0 \(the episode's joints\); got 1"):
        pipe.run_episode(short(episode, 30), joint=1)


def test_completed_sets_follow_the_decoder_rule(small_graph):
    from envs.episode import Episode

    labels = np.array([0, 0, 3, 2, 2, 1, 1, 2])  # a, back, c (off-graph: b missing), b, c
    ep = Episode(np.zeros((8, 3)), labels, np.ones(8, bool), np.arange(8) / 20)
    sets = completed_sets(small_graph, ep)
    assert sets[0] == frozenset() and sets[2] == {"a"} and sets[5] == {"a"} and sets[7] == {"a", "b"}


def test_action_frames(card_graph):
    from envs.episode import Episode

    def clip(labels):
        n = len(labels)
        return Episode(np.zeros((n, 1, 3), np.float32), np.array(labels), np.ones(n, bool), np.arange(n) / 20.0)

    # take_card (0): runs of 20 and 30 frames; bring_back (11): 4 frames; take_red_sharpie (1): 12
    frames = action_frames([clip([0] * 20 + [11] * 4 + [1] * 12), clip([0] * 30)], card_graph)
    assert frames[0] == 25 and frames[1] == 12
    assert frames[11] == 9  # 4 frames on average, counted as 9: the decoder's 8 phases need more than 8
    overall = (20 + 4 + 12 + 30) / 4  # an action never seen gets the mean of all runs
    assert frames[2] == overall and frames.shape == (12,)
    assert action_frames([clip([11] * 4)], card_graph, at_least=1)[11] == 4
    with pytest.raises(DataError, match="no action segments"):
        action_frames([], card_graph)


def test_whole_task_metrics_keys(card_graph, tiny_model, episode):
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    m = whole_task_metrics([pipe.run_episode(short(episode, 200))], card_graph)
    assert set(m["intention_accuracy"]) == {"raw", "masked", "filtered"}
    assert 0 <= m["progress_mae_actions"] <= 11 and m["frames"] == 200
    assert m["switch_latency_frames"] == m["switch_latency_by_output"]["filtered"]


def _oracle(pipe, graph, episode):
    """Make the pipeline's classifier name the true action of each window's last frame."""
    lookup = {graph.labels[a]: i for i, a in enumerate(graph.actions)}
    labels = [lookup[int(label)] for label in episode.labels]
    inner = pipe.adaptor.predict_window

    def predict_window(hist, mask):
        trajectory, _ = inner(hist, mask)
        return trajectory, np.eye(len(graph.actions), dtype=np.float32)[labels[pipe._t]] * 0.9 + 0.1 / 12

    pipe.adaptor.predict_window = predict_window


@pytest.mark.parametrize("repeat", [False, True])
def test_a_stream_of_executions_starts_the_task_again_with_repeat(card_graph, tiny_model, repeat):
    from envs.episode import Episode

    first, second = synthesize_episodes(card_graph, subject="lefty", episodes=2, seed=4)
    both = Episode(np.concatenate([first.positions, second.positions]), np.concatenate([first.labels, second.labels]),
                   np.concatenate([first.valid, second.valid]),
                   np.arange(first.frames + second.frames) / 20.0, subject="lefty", kind="task")
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none", repeat=repeat)
    _oracle(pipe, card_graph, both)
    outs = [pipe.step(both.positions[t, 0]) for t in range(both.frames)]
    second_actions = [card_graph.resolve(label) for label, *_ in second.segments()]
    later = np.array([o.progress for o in outs[first.frames + 30:]])  # 30 frames into the second execution
    decoded = np.array([o.intention for o in outs[first.frames:]])
    truth = np.array([card_graph.index[card_graph.resolve(int(label))] for label in second.labels])
    if repeat:
        assert pipe.executions == pipe.decoder.executions == 1
        assert pipe.tracker.history == second_actions and pipe.tracker.complete
        assert later[0] < 0.1 and later.max() > 0.85  # progress starts again and reaches the end again
        assert np.mean(decoded == truth) > 0.95, np.mean(decoded == truth)
    else:  # the second execution is decoded against a finished task
        assert pipe.executions == pipe.decoder.executions == 0
        assert later.min() > 0.85
    pipe.reset()
    assert pipe.executions == pipe.decoder.executions == 0


def test_repeat_is_given_to_the_pipeline(card_graph, tiny_model):
    with pytest.raises(DataError, match="repeat must be True or False; got 'yes'"):
        OnlinePipeline(tiny_model, card_graph, adapt="none", repeat="yes")
    with pytest.raises(DataError, match="give repeat to OnlinePipeline, not in decoder_options"):
        OnlinePipeline(tiny_model, card_graph, adapt="none", decoder_options={"repeat": True})


def test_the_pipeline_counts_time_at_the_rate_of_the_model_file(card_graph, tiny_model, tmp_path):
    """A 30 Hz model fed at 30 Hz steps every reading (the default of 20 Hz dropped a third of them),
    and coasts 10 s of its own frames."""
    from predictor.io import load_model, model_header, save_model

    save_model(tmp_path / "m30.pt", tiny_model, model_header(card_graph, tiny_model, fps=30.0))
    save_model(tmp_path / "m.pt", tiny_model, model_header(card_graph, tiny_model))
    m30, _ = load_model(tmp_path / "m30.pt", card_graph)
    plain, _ = load_model(tmp_path / "m.pt", card_graph)
    assert m30.frame_rate == 30.0 and plain.frame_rate is None
    pipe = OnlinePipeline(m30, card_graph, adapt="none")
    assert (pipe.fps, pipe.coast_frames) == (30.0, 300)
    stepped = sum(pipe.feed([0.1, 0.2, 0.9 + 0.001 * i], i / 30.0) is not None for i in range(60))
    assert stepped == 60 and pipe.dropped == 0
    assert (OnlinePipeline(plain, card_graph, adapt="none").fps, OnlinePipeline(tiny_model, card_graph).coast_frames) \
        == (20.0, 200)
    assert OnlinePipeline(m30, card_graph, adapt="none", fps=20, coast_frames=7).coast_frames == 7


def test_the_pair_load_model_returns_is_named_where_a_model_is_expected(card_graph, tiny_model, episode, tmp_path):
    from predictor.adapt import make_adaptor, run_stream
    from predictor.adapt.base import AdaptorError
    from predictor.evaluate import evaluate_model
    from predictor.io import load_model, model_header, save_model

    save_model(tmp_path / "card.pt", tiny_model, model_header(card_graph, tiny_model))
    pair = load_model(tmp_path / "card.pt", card_graph)
    hint = r"got tuple: that is the \(model, header\) pair load_model returns; pass the model"
    for call, error in [(lambda: OnlinePipeline(pair, card_graph), DataError),
                        (lambda: evaluate_model(pair, [episode], card_graph), DataError),
                        (lambda: run_stream(pair, [episode], card_graph, "none"), AdaptorError),
                        (lambda: make_adaptor("nrls", pair), AdaptorError)]:
        with pytest.raises(error, match=hint):
            call()
    with pytest.raises(DataError, match=r"evaluate_model: model must be a trained predictor .*; got str$"):
        evaluate_model("card.pt", [episode], card_graph)


def test_a_revised_start_gives_the_tracker_of_the_execution_back(card_graph, tiny_model):
    from envs.episode import Episode

    first, second = synthesize_episodes(card_graph, subject="lefty", episodes=2, seed=4)
    blip = [int(second.labels[0])] * 2 + [int(first.labels[-1])] * 6  # a start taken too early, then revised
    labels = np.concatenate([first.labels, blip, second.labels])
    positions = np.concatenate([first.positions, second.positions[:len(blip)], second.positions])
    both = Episode(positions, labels, np.ones(len(labels), dtype=bool), np.arange(len(labels)) / 20.0,
                   subject="lefty", kind="task")
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none", repeat=True,
                          decoder_options={"weight": 1.0, "phases": 2})
    _oracle(pipe, card_graph, both)
    counts = []
    for t in range(both.frames):
        pipe.step(both.positions[t, 0])
        counts.append(pipe.executions)
        if t == first.frames - 1:
            finished = pipe.tracker
            assert finished.complete
        if t == first.frames + len(blip) - 1:  # the first execution's tracker is back, as it was
            assert pipe.tracker is finished and finished.complete
    assert max(counts[first.frames:first.frames + len(blip)]) == 1  # the start was taken, then revised
    assert counts[first.frames + len(blip) - 1] == 0
    assert pipe.executions == 1 and pipe.tracker.history == [card_graph.resolve(label) for label, *_ in second.segments()]


def test_run_episode_without_reset_continues_the_stream(card_graph, tiny_model):
    first, second = (short(e, 60) for e in synthesize_episodes(card_graph, subject="lefty", episodes=2, seed=6))
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="nrls", k=2, adapt_options={"block": "neuron"}, repeat=True)
    traces = [pipe.run_episode(first), pipe.run_episode(second, reset=False)]
    one = OnlinePipeline(tiny_model, card_graph, adapt="nrls", k=2, adapt_options={"block": "neuron"}, repeat=True)
    outs = [one.step(p) for p in np.concatenate([first.positions[:, 0], second.positions[:, 0]])]
    np.testing.assert_array_equal(np.concatenate([t.filtered for t in traces]), [o.intention for o in outs])
    np.testing.assert_array_equal(np.concatenate([t.error_cm2 for t in traces]),
                                  [np.nan if o.error_cm2 is None else o.error_cm2 for o in outs])
    assert np.isfinite(traces[1].error_cm2[:10]).any()  # scored at once: the history carried over


@pytest.mark.parametrize("repeat", [False, True])
def test_a_long_loss_of_tracking_moves_neither_the_intention_nor_the_progress(card_graph, tiny_model, repeat):
    # before: 5 minutes without a reading reported progress 0.91 and fed the tracker 13 actions
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none", repeat=repeat)
    outs = [pipe.step([np.nan] * 3, valid=False) for _ in range(3000)]
    assert all(o.lost and o.progress == 0.0 and o.intention == outs[0].intention for o in outs)
    assert pipe.tracker.history == [] and pipe.executions == 0 and pipe.decoder.frames == 1


def test_frames_before_the_person_is_seen_change_nothing(card_graph, tiny_model, episode):
    decoded = []
    for prefix in (30, 400):
        pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
        for _ in range(prefix):
            pipe.step([np.nan] * 3, valid=False)
        decoded.append([(o.intention, o.progress) for o in (pipe.step(p) for p in short(episode).positions[:, 0])])
    assert decoded[0] == decoded[1]


@pytest.mark.parametrize("coast", [0, 10, 200])
def test_after_a_loss_the_task_goes_on_through_at_most_coast_frames(card_graph, tiny_model, episode, coast):
    from taskgraph.decoder import GraphDecoder

    lost = np.zeros(120, dtype=bool)
    lost[40:70] = True  # 30 frames lost (and the history then refills)
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none", coast_frames=coast)
    reference, seen, missed = GraphDecoder(card_graph), False, 0  # the decoder fed by hand, the rule spelled out
    for t, p in enumerate(short(episode).positions[:, 0]):
        out = pipe.step(p, valid=not lost[t])
        if out.trajectory is None and t > 0:
            missed += seen
            continue
        for _ in range(min(missed, coast)):
            reference.step(np.full(12, 1 / 12))
        r = reference.step(out.raw)
        seen, missed = seen or out.trajectory is not None, 0
        assert out.intention == r.intention and out.progress == pytest.approx(r.progress, abs=1e-12)
    np.testing.assert_allclose(pipe.decoder.state_posterior, reference.state_posterior, rtol=0, atol=1e-12)
    assert pipe.decoder.frames == reference.frames


def test_what_trackers_send_for_an_unseen_joint_is_a_lost_frame(card_graph, tiny_model, episode):
    positions = short(episode, 80).positions[:, 0].astype(np.float64)
    zeros, masked = positions.copy(), []
    zeros[30:33] = 0.0  # (0, 0, 0): a joint the tracker does not see
    expected = positions.copy()
    expected[30:33] = np.nan
    pipe, outs = _stream(tiny_model, card_graph, zeros)
    _same(outs, _stream(tiny_model, card_graph, expected)[1])
    assert pipe.at_origin == 3 and [o.lost for o in outs[29:34]] == [False, True, True, True, False]
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    for t, p in enumerate(positions):
        masked.append(pipe.step(np.ma.masked_array(p, mask=[False, t in (30, 31), False])))
    assert [o.lost for o in masked[29:33]] == [False, True, True, False]


def test_jumped_frames_apart_from_lost_ones_are_not_in_a_row(card_graph, tiny_model, episode):
    positions = short(episode, 60).positions[:, 0].astype(np.float64)
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    for p in positions[:30]:
        pipe.step(p)
    glitch = positions[29] + [1.0, 0.0, 0.0]
    lost = [pipe.step(p, valid=v).lost for p, v in [(glitch, True), (glitch, False), (glitch, True), (glitch, False),
                                                     (glitch, True), (glitch, True), (glitch, True)]]
    assert lost == [True, True, True, True, True, True, False]  # only three in a row move the track


def test_the_returned_trajectory_is_the_callers(card_graph, tiny_model, episode):
    positions = short(episode, 80).positions[:, 0]
    pipe, plain = _stream(tiny_model, card_graph, positions)
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="nrls", k=2, adapt_options={"block": "neuron"})
    for p in positions:
        out = pipe.step(p)
        if out.trajectory is not None:
            out.trajectory[:] += 1.0  # e.g. a camera-to-robot transform done in place
        assert out.error_cm2 == plain[out.frame].error_cm2


def test_options_and_inputs_of_the_wrong_kind_are_refused(card_graph, tiny_model, episode):
    import torch

    from predictor.adapt import make_adaptor

    for options, message in [({"adapt_options": "neuron"}, r"adapt_options must be a dict of options \(e.g. "),
                             ({"decoder_options": [30.0] * 12}, r"decoder_options must be a dict of options"),
                             ({"adapt": make_adaptor("nrls", tiny_model), "adapt_options": {"block": "dense"}},
                              "adapt_options apply to an adaptor the pipeline builds")]:
        with pytest.raises(DataError, match=message):
            OnlinePipeline(tiny_model, card_graph, **options)
    other = MultiTaskPredictor(PredictorConfig(hidden=8, classifier_hidden=8, horizon=5), len(card_graph.actions))
    with pytest.raises(DataError, match=r"the adaptor adapts another model than this pipeline's \(history, horizon, "
                                        r"actions \(20, 10, 12\)\)"):
        OnlinePipeline(tiny_model, card_graph, adapt=make_adaptor("nrls", other))
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    with pytest.raises(DataError, match="run_episode streams one episode"):
        pipe.run_episode([episode])
    for valid in (np.ones(3, dtype=bool), "no", 2):
        with pytest.raises(DataError, match="valid must be True or False"):
            pipe.step([0.1, 0.2, 1.5], valid=valid)
    with pytest.raises(DataError, match="a frame is one wrist position"):
        pipe.step(torch.ones(3, requires_grad=True))
    assert not pipe.step([0.1, 0.2, 1.5], valid=np.bool_(False)).updated


def test_progress_counting_the_current_action_reaches_1_on_the_last_action(card_graph, tiny_model):
    (episode,) = synthesize_episodes(card_graph, subject="lefty", episodes=1, seed=4)
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    _oracle(pipe, card_graph, episode)
    outs = [pipe.step(p) for p in episode.positions[:, 0]]
    last = outs[-1]
    assert last.progress_with_current == pytest.approx(1.0, abs=1e-3) and pipe.tracker.progress == 1.0
    assert last.progress < 0.95  # the last action is not left yet: it does not count in progress
    assert all(o.progress <= o.progress_with_current + 1e-12 for o in outs)


def _outputs_equal(a, b):
    assert a.frame == b.frame and a.lost == b.lost and a.intention == b.intention and a.updated == b.updated
    assert (a.error_cm2 is None) == (b.error_cm2 is None) and (a.trajectory is None) == (b.trajectory is None)
    if a.trajectory is not None:
        np.testing.assert_allclose(a.trajectory, b.trajectory, rtol=0, atol=1e-6)  # float32 model: a micrometre
    if a.error_cm2 is not None:
        np.testing.assert_allclose(a.error_cm2, b.error_cm2, rtol=1e-5)
    np.testing.assert_allclose(a.progress, b.progress, rtol=0, atol=1e-9)


def test_frames_fed_on_time_stream_as_stepped(card_graph, tiny_model, episode):
    positions = short(episode, 80).positions[:, 0].astype(np.float64)
    stepped, fed = _stream(tiny_model, card_graph, positions)[1], _stream(tiny_model, card_graph, [])[0]
    rng = np.random.default_rng(0)
    times = 100.0 + np.arange(80) / 20 + rng.uniform(-0.002, 0.002, 80)  # stamps a little off: the frames as they are
    for out, p, t in zip(stepped, positions, times, strict=True):
        _outputs_equal(fed.feed(p, t), out)
    assert fed.dropped == fed.interpolated == 0


def test_a_faster_sensor_is_resampled_to_the_models_rate(card_graph, tiny_model, episode):
    sensor = np.arange(91) / 30  # 3 s at 30 Hz
    seen = short(episode, 91).positions[:, 0].astype(np.float64)
    # the 20 Hz frames on the path drawn straight between the sensor's points
    path = np.stack([np.interp(np.arange(61) / 20, sensor, seen[:, d]) for d in range(3)], axis=1)
    pipe = _stream(tiny_model, card_graph, [])[0]
    outs = [pipe.feed(p, t) for p, t in zip(seen, sensor, strict=True)]
    expected = _stream(tiny_model, card_graph, path)[1]
    kept = [o for o in outs if o is not None]
    assert len(kept) == 61 and pipe.dropped == 30 and pipe.interpolated == 30  # every odd 20 Hz frame
    for a, b in zip(kept, expected, strict=True):
        _outputs_equal(a, b)


def test_a_short_gap_is_interpolated_and_a_long_one_is_lost(card_graph, tiny_model, episode):
    positions = short(episode, 80).positions[:, 0].astype(np.float64)
    times = np.arange(80) / 20
    skip = [30, 31, 50, 51, 52, 53]  # a gap of 2 frames, then one of 4
    filled = positions.copy()
    filled[30:32] = positions[29] + (positions[32] - positions[29]) * np.array([[1 / 3], [2 / 3]])
    valid = np.ones(80, bool)
    valid[50:54] = False
    reference = OnlinePipeline(tiny_model, card_graph, adapt="nrls", k=2, adapt_options={"block": "neuron"})
    expected = [reference.step(p, bool(v)) for p, v in zip(filled, valid, strict=True)]
    pipe = _stream(tiny_model, card_graph, [])[0]
    outs = {t: pipe.feed(positions[t], times[t]) for t in range(80) if t not in skip}
    for t, out in outs.items():
        _outputs_equal(out, expected[t])
    assert pipe.interpolated == 2 and pipe.dropped == 0
def test_an_hour_without_frames_is_fast_and_streams_as_every_frame_lost(card_graph, tiny_model, episode):
    import time

    positions = short(episode, 60).positions[:, 0].astype(np.float64)
    for gap in (300, 317, 72_000):
        reference = _stream(tiny_model, card_graph, [])[0]
        pipe = _stream(tiny_model, card_graph, [])[0]
        expected = [reference.step(p) for p in positions[:30]]
        start = time.perf_counter()
        outs = [pipe.feed(p, t / 20) for t, p in enumerate(positions[:30])]
        if gap < 1000:  # the reference steps every lost frame
            for _ in range(gap):
                reference.step(np.zeros(3), valid=False)
            expected += [reference.step(p) for p in positions[30:]]
            outs += [pipe.feed(p, (t + gap) / 20) for t, p in enumerate(positions[30:], start=30)]
            for a, b in zip(outs, expected, strict=True):
                _outputs_equal(a, b)
        else:
            out = pipe.feed(positions[30], (30 + gap) / 20)
            assert out.frame == 30 + gap and time.perf_counter() - start < 5
            assert out.lost is False and out.trajectory is None  # the history fills again


def test_feed_refuses_what_is_not_a_stamp_and_mixing_with_step(card_graph, tiny_model):
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    pipe.feed([0.1, 0.2, 1.0], 5.0)
    for bad in (float("nan"), "5.1", None, True, np.array([5.1, 5.2])):
        with pytest.raises(DataError, match="the time stamp must be a finite number of seconds"):
            pipe.feed([0.1, 0.2, 1.0], bad)
    assert pipe.feed([0.1, 0.2, 1.0], 5.01) is None and pipe.dropped == 1  # no frame due yet
    assert pipe.feed([0.1, 0.2, 1.0], np.array(5.05)).frame == 1  # a 0-d array is a number
    assert pipe.feed(None, 5.1, valid=False) is None  # no position: it waits for a reading to bridge from
    with pytest.raises(DataError, match=r"step\(\) after feed\(\) in one stream"):
        pipe.step([0.1, 0.2, 1.0])
    pipe.reset()
    assert pipe.step(None, valid=False).lost
    with pytest.raises(DataError, match=r"feed\(\) after step\(\) in one stream"):
        pipe.feed([0.1, 0.2, 1.0], 5.1)
    with pytest.raises(DataError, match=r"got None \(a frame without one: valid=False\)"):
        pipe.step(None)
    pipe.reset()
    assert pipe.feed([0.1, 0.2, 1.0], 0.0).frame == 0
    for bad, message in (({"fps": 0}, "fps must be a frame rate > 0"), ({"fps": "20"}, "fps must be a frame rate"),
                         ({"fill_frames": -1}, "fill_frames must be an integer >= 0")):
        with pytest.raises(DataError, match=message):
            OnlinePipeline(tiny_model, card_graph, adapt="none", **bad)


def _line(frames, fps):
    """A wrist moving straight at 0.5 m/s: its position at frame times f / fps."""
    return np.array([0.1, 0.2, 0.9]) + np.outer(np.arange(frames) / fps, [0.5, 0.0, -0.1])


def test_a_reading_without_a_position_or_off_the_track_is_never_interpolated_towards(card_graph, tiny_model):
    sensor = np.arange(72) / 24  # 3 s at 24 Hz: most frames are interpolated
    readings = _line(72, 24)
    readings[30] = 0.0  # what a tracker sends for a joint it does not see
    readings[50] = readings[50] + [1.0, 0.0, 0.0]  # a glitch a metre out
    pipe = _stream(tiny_model, card_graph, [])[0]
    outs = [o for o in (pipe.feed(p, t) for p, t in zip(readings, sensor, strict=True)) if o is not None]
    expected = _stream(tiny_model, card_graph, _line(60, 20))[1]  # every frame on the line
    assert outs[-1].frame == 59 and len(outs) >= 58 and pipe.at_origin == 1  # a skipped reading: 2 frames at once
    for out in outs:
        _outputs_equal(out, expected[out.frame])


def test_readings_without_a_position_are_left_out_like_readings_never_sent(card_graph, tiny_model, episode):
    readings = short(episode, 120).positions[:, 0].astype(np.float64)
    stamps = np.arange(120) / 20
    missing = np.random.default_rng(1).random(120) < 0.1
    missing[0] = False
    flagged, omitted = _stream(tiny_model, card_graph, [])[0], _stream(tiny_model, card_graph, [])[0]
    a = [flagged.feed(p, t, valid=not m) for p, t, m in zip(readings, stamps, missing, strict=True)]
    b = [omitted.feed(p, t) for p, t, m in zip(readings, stamps, missing, strict=True) if not m]
    a, b = [o for o in a if o is not None], [o for o in b if o is not None]
    assert len(a) == len(b) > 100 and flagged.interpolated == omitted.interpolated == missing.sum()
    for x, y in zip(a, b, strict=True):
        _outputs_equal(x, y)


def test_a_fast_sensor_with_bad_readings_keeps_every_frame(card_graph, tiny_model):
    sensor = np.arange(601) / 200  # 3 s at 200 Hz
    clean, noisy = _stream(tiny_model, card_graph, [])[0], _stream(tiny_model, card_graph, [])[0]
    bad = np.random.default_rng(2).random(601) < 0.05
    bad[0] = False
    a = [clean.feed(p, t) for p, t in zip(_line(601, 200), sensor, strict=True)]
    b = [noisy.feed(p, t, valid=not m) for p, t, m in zip(_line(601, 200), sensor, bad, strict=True)]
    a, b = [o for o in a if o is not None], [o for o in b if o is not None]
    assert [o.frame for o in b][-1] == 60 and sum(o.trajectory is not None for o in b) == sum(
        o.trajectory is not None for o in a) > 50
    assert all(x.lost is False for x in b)


def test_a_clock_set_back_drops_readings_then_goes_on_from_the_new_stamps(card_graph, tiny_model):
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    for f in range(10):
        pipe.feed([0.1, 0.2, 1.0], 100 + f / 20)
    with pytest.warns(UserWarning, match=r"stamped 99.0 s came after one stamped 100.45 s: it is dropped"):
        assert pipe.feed([0.1, 0.2, 1.0], 99.0) is None
    assert pipe.feed([0.1, 0.2, 1.0], 100.5).frame == 10  # one late packet: the stream goes on
    assert pipe.feed([0.1, 0.2, 1.0], 50.0) is None and pipe.feed([0.1, 0.2, 1.0], 50.05) is None
    assert pipe.feed([0.1, 0.2, 1.0], 50.1) is None  # the third in a row: the clock was set back
    assert pipe.feed([0.1, 0.2, 1.0], 50.15).frame == 11 and pipe.out_of_order == 4


@pytest.mark.parametrize("case", ["milliseconds", "float32", "slow"])
def test_stamps_that_cannot_work_are_warned_about(card_graph, tiny_model, case):
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    if case == "milliseconds":
        stamps, expected = np.arange(30) * 50.0, r"the last 50 s\): .* Are the stamps in seconds\?"
    elif case == "float32":
        stamps, expected = (1.7e9 + np.arange(30) / 20).astype(np.float32), "the stamps do not advance"
    else:
        stamps, expected = np.arange(30) / 5, r"A sensor this slow needs fill_frames >= 3"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for f, t in enumerate(stamps):
            pipe.feed(_line(30, 20)[f], t)
    assert [w for w in caught if re.search(expected, str(w.message))], [str(w.message) for w in caught]
    if case == "slow":  # as it says: a 5 Hz sensor streams with fill_frames=3
        slow = OnlinePipeline(tiny_model, card_graph, adapt="none", fill_frames=3)
        outs = [slow.feed(p, t) for p, t in zip(_line(30, 5), stamps, strict=True)]
        assert outs[-1].frame == 116 and outs[-1].trajectory is not None


def test_a_clock_that_jumps_ahead_a_year_costs_no_time(card_graph, tiny_model):
    import time

    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    pipe.feed([0.1, 0.2, 1.0], 0.0)
    start = time.perf_counter()
    out = pipe.feed([0.1, 0.2, 1.0], 3.2e7)
    assert out.frame == 640_000_000 and time.perf_counter() - start < 1.0


def test_an_error_inside_feed_leaves_the_stream_usable(card_graph, tiny_model, episode, monkeypatch):
    pipe = _stream(tiny_model, card_graph, [])[0]
    readings = short(episode, 60).positions[:, 0].astype(np.float64)
    for f in range(30):
        pipe.feed(readings[f], f / 20)
    real = pipe.adaptor.update
    monkeypatch.setattr(pipe.adaptor, "update", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(KeyboardInterrupt):
        pipe.feed(readings[30], 30 / 20)
    monkeypatch.setattr(pipe.adaptor, "update", real)
    assert pipe.feed(readings[31], 31 / 20).frame == 31


def test_feed_paths_a_mutation_hunt_found_untested(card_graph, tiny_model, episode):
    """Each case here once survived a change to feed() that alters what a caller sees."""
    # A gap too long to bridge that ends between two frames: the frames in it are lost, not dropped.
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    pipe.feed([0.1, 0.2, 1.0], 0.0)
    out = pipe.feed([0.1, 0.2, 1.0], 0.52)
    assert out.frame == 10 and out.lost and pipe.dropped == 0
    # A glitch on its frame is stepped as a jump and never interpolated from (15 Hz: most frames are).
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    readings = _line(30, 15)
    readings[3] += [1.0, 0.0, 0.0]
    outs = [pipe.feed(p, k / 15) for k, p in enumerate(readings[:6])]
    assert outs[-1].frame == 6 and not outs[-1].lost and pipe.jumps == 1
    # Readings that never came, then a glitch on its own frame: the frame count does not slip.
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    readings = _line(30, 20)
    for f in range(10):
        pipe.feed(readings[f], f / 20)
    assert pipe.feed(readings[15] + [1.0, 0.0, 0.0], 0.75).frame == 15
    # A first reading without a position is not interpolated from.
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    assert pipe.feed(None, 0.0, valid=False).lost
    out = pipe.feed([0.4, 0.2, 1.0], 0.1)
    assert out.frame == 2 and pipe.interpolated == 0
    # Before the stream's first prediction nothing goes on through a gap: as step() with lost frames.
    positions = short(episode, 40).positions[:, 0].astype(np.float64)
    reference, pipe = _stream(tiny_model, card_graph, [])[0], _stream(tiny_model, card_graph, [])[0]
    expected = [reference.step(positions[0])] + [reference.step(None, valid=False) for _ in range(99)]
    expected += [reference.step(p) for p in positions[1:]]
    outs = [pipe.feed(positions[0], 0.0)] + [pipe.feed(p, (f + 99) / 20) for f, p in enumerate(positions[1:], 1)]
    for a, b in zip(outs[1:], expected[100:], strict=True):
        _outputs_equal(a, b)
        np.testing.assert_allclose(a.posterior, b.posterior, rtol=0, atol=1e-9)
    # An unsigned integer is a stamp.
    assert OnlinePipeline(tiny_model, card_graph, adapt="none").feed([0.1, 0.2, 1.0], np.uint64(5)).frame == 0


@pytest.mark.parametrize("stamps, warned", [
    (np.repeat(np.arange(15) / 20, 2), 0),  # every stamp twice: a run never reaches 10 equal ones
    (np.sort(np.concatenate([np.arange(12) * 0.35, np.arange(12) * 0.35 + 0.05])), 0),  # a gap every other one
    (np.array([0.0] * 11 + [0.05, 0.1] + [0.15] * 11), 1),  # two runs of equal stamps: warned once a stream
])
def test_stamp_warnings_need_ten_in_a_row_and_come_once(card_graph, tiny_model, stamps, warned):
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for f, t in enumerate(stamps):
            pipe.feed(_line(len(stamps), 20)[f], t)
    assert len([w for w in caught if "10 readings in a row" in str(w.message)]) == warned, \
        [str(w.message) for w in caught]


def test_a_coordinate_of_exactly_max_reach_is_a_position(card_graph, tiny_model):
    """"More than MAX_REACH_M" is refused; exactly 10 m is not. Kills: > made >= in _screen."""
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    out = pipe.step([10.0, 0.2, -10.0])
    assert not out.lost and pipe.out_of_reach == 0


def test_no_adaptation_reports_no_update(card_graph, tiny_model, episode):
    """Kills: the static adaptor's update called (it returns True), so every frame of adapt="none" said updated."""
    positions = short(episode, 60).positions[:, 0]
    none = OnlinePipeline(tiny_model, card_graph, adapt="none", k=2)
    assert not any(none.step(p).updated for p in positions)
    nrls = OnlinePipeline(tiny_model, card_graph, adapt="nrls", k=2, adapt_options={"block": "neuron"})
    assert sum(nrls.step(p).updated for p in positions) > 30


def test_a_frame_without_a_prediction_has_uniform_raw_and_raw_intention_0(card_graph, tiny_model, episode):
    """The FrameOutput docstring: without a prediction ``raw`` is uniform and ``raw_intention`` 0 (the
    decoded intention and posterior hold). Kills: the held frame reporting the last frame's raw
    distribution, or its raw intention (EpisodeTrace.raw would hold stale classes)."""
    ep = short(episode, 80)
    ep.valid[40:43] = False
    pipe = OnlinePipeline(tiny_model, card_graph, adapt="none")
    outs = [pipe.step(p, bool(v)) for p, v in zip(ep.positions[:, 0], ep.valid, strict=True)]
    uniform = np.full(len(card_graph.actions), 1 / len(card_graph.actions))
    held = [o for o in outs if o.trajectory is None and o.frame > 30]
    assert held and outs[39].trajectory is not None and outs[39].raw_intention != 0
    for o in held:
        np.testing.assert_array_equal(o.raw, uniform)
        assert o.raw_intention == 0
        assert o.intention == outs[39].intention
        np.testing.assert_array_equal(o.posterior, outs[39].posterior)


def test_reset_with_adaptor_restores_the_trained_weights(card_graph, tiny_model, episode):
    """Kills: reset(adaptor=True) leaving the adaptation in place."""
    import torch

    pipe = OnlinePipeline(tiny_model, card_graph, adapt="nrls", k=2, adapt_options={"block": "neuron"})
    for p in short(episode, 60).positions[:, 0]:
        pipe.step(p)
    assert pipe.adaptor.updates > 0
    pipe.reset()
    assert pipe.adaptor.updates > 0  # the same person: the adaptation carries over
    pipe.reset(adaptor=True)
    assert pipe.adaptor.updates == 0
    assert torch.equal(pipe.adaptor.model.encoder.weight_hh, tiny_model.encoder.weight_hh)


def test_the_callers_threads_come_back_when_a_frame_raises(card_graph, tiny_model, episode, monkeypatch):
    """Kills: the caller's torch threads restored only when a frame returns (not in a finally)."""
    import torch

    pipe = OnlinePipeline(tiny_model, card_graph, adapt="nrls", k=2, adapt_options={"block": "tensor"}, threads=1)
    positions = short(episode, 40).positions[:, 0]
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        for p in positions[:30]:
            pipe.step(p)
        monkeypatch.setattr(pipe.adaptor, "update", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))
        with pytest.raises(KeyboardInterrupt):
            pipe.step(positions[30])
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
