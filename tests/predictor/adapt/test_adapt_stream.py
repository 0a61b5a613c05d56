"""The stream: k-step stacking indices, predict-score-update order, the scored windows, resets, validation."""

from __future__ import annotations

import types

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from envs.episode import Episode
from predictor.adapt import Adaptor, AdaptorError, NrlsAdaptor, run_stream
from predictor.adapt import stream as stream_module
from predictor.adapt.stream import StreamResult
from predictor.model import PredictorOutput

STEP = 0.01  # x = frame * STEP: every position names its frame


def _episode(T=20, invalid=(), label=0):
    t = np.arange(T)
    pos = np.stack([t * STEP, np.zeros(T), np.ones(T)], axis=-1)  # (T, 3)
    valid = np.ones(T, dtype=bool)
    valid[list(invalid)] = False
    return Episode(positions=pos, labels=np.full(T, label), valid=valid, timestamps=t / 20.0)


def _frame(x) -> int:
    return round(float(x) / STEP)


class Recorder(Adaptor):
    """Logs every call; predicts the hold-still trajectory."""

    name = "recorder"

    def __init__(self, model):
        super().__init__(model, copy_model=False)
        self.log = []
        self.windows = []  # (kind, the window's real frames, the first real frame's velocity)
        self.resets = 0

    def _window(self, kind, history, mask):
        h = torch.as_tensor(history)
        real = torch.ones(h.shape[0], dtype=torch.bool) if mask is None else torch.as_tensor(mask)
        frames = [_frame(x) for x in h[real, 0]]
        self.windows.append((kind, frames, h[real][0, 3:].tolist()))

    def predict(self, history, mask=None):
        self._window("predict", history, mask)
        h = torch.as_tensor(history)
        self.log.append(("predict", _frame(h[-1, 0])))
        H = 4
        traj = h[-1, :3].reshape(1, 1, 3).expand(1, H, 3).double()
        probs = torch.tensor([[0.1, 0.7, 0.1, 0.1]])
        return PredictorOutput(traj, probs.log(), probs, torch.zeros(1, H, 8))

    def update(self, history_window, observed_future_k, mask=None) -> bool:
        self._window("update", history_window, mask)
        h = torch.as_tensor(history_window)
        self.log.append(("update", _frame(h[-1, 0]), [_frame(v) for v in observed_future_k[:, 0]]))
        return True

    def _reset_state(self):
        self.resets += 1


@pytest.mark.parametrize("k", [1, 2, 4])
def test_stacking_indices_and_no_prediction_sees_its_future(tiny_predictor, small_graph, k):
    rec = Recorder(tiny_predictor)
    result = run_stream(tiny_predictor, [_episode()], small_graph, rec, k)
    predicted = [e[1] for e in rec.log if e[0] == "predict"]
    updates = [e for e in rec.log if e[0] == "update"]
    # scored windows: >= min_history (3) real frames and all H = 4 future frames inside the episode
    assert predicted == list(range(2, 20 - 4))
    assert result.frame.tolist() == predicted
    # each update stacks the window that ended at s with exactly its k observed frames s+1..s+k
    assert [u[1] for u in updates] == list(range(2, 20 - k))
    for _, s, observed in updates:
        assert observed == list(range(s + 1, s + k + 1))
    # order: at frame t, predict(t) comes before the update of window t-k, and no update before a
    # prediction has observed a frame after that prediction's last frame
    seen = -1
    for entry in rec.log:
        if entry[0] == "update":
            seen = max(seen, max(entry[2]))
        else:
            assert seen <= entry[1]
    for i, entry in enumerate(rec.log):
        if entry[0] == "update" and entry[1] + k in predicted:
            assert rec.log[i - 1] == ("predict", entry[1] + k)
    assert result.update_frame.tolist() == [u[1] for u in updates]
    # the hold-still prediction's error: (1/H) sum_j (j * 1 cm)^2
    assert np.allclose(result.sq_error_cm2, np.mean(np.arange(1, 5) ** 2.0))
    assert result.accuracy == 0.0 and result.predicted.tolist() == [1] * len(predicted)


def test_invalid_frames_are_neither_scored_nor_used(tiny_predictor, small_graph):
    """A lost frame is never read: the frames after it start again like a new stream."""
    rec = Recorder(tiny_predictor)
    H, min_history = tiny_predictor.config.horizon, tiny_predictor.config.min_history
    run_stream(tiny_predictor, [_episode(T=30, invalid=[12])], small_graph, rec, 2)
    assert len(rec.log) == len(rec.windows)
    for entry, (kind, real, first_velocity) in zip(rec.log, rec.windows):
        assert real == list(range(real[0], entry[1] + 1)) and len(real) >= min_history and 12 not in real
        if real[0] == 13:  # the run after the lost frame: its first velocity cannot read frame 12
            assert first_velocity == [0.0, 0.0, 0.0]
        elif real[0] > 0:
            assert first_velocity[0] == pytest.approx(STEP)
        if kind == "predict":
            assert not entry[1] < 12 <= entry[1] + H  # the scored future
        else:
            assert 12 not in entry[2]
    predicted = [e[1] for e in rec.log if e[0] == "predict"]
    assert 13 + min_history - 1 in predicted  # back min_history frames after the lost one, not n
    assert all(t not in predicted for t in range(12 - H, 13 + min_history - 1))


def test_static_stream_equals_offline_evaluation(tiny_predictor, small_graph):
    from predictor.data import make_windows

    rng = np.random.default_rng(0)
    episodes = []
    for i in range(2):
        pos = np.cumsum(rng.normal(0, 0.01, size=(25, 3)), axis=0)
        episodes.append(Episode(positions=pos, labels=np.full(25, i), valid=np.ones(25, bool),
                                timestamps=np.arange(25) / 20.0))
    result = run_stream(tiny_predictor, episodes, small_graph, "none", 1)
    w = make_windows(episodes, small_graph, 6, 4, min_history=3)
    with torch.no_grad():
        out = tiny_predictor(torch.from_numpy(w.history), torch.from_numpy(w.mask))
    err = ((out.trajectory.double().numpy() - w.future) * 100) ** 2
    assert result.samples == len(w)
    assert np.allclose(result.sq_error_cm2, err.sum(-1).mean(-1), rtol=1e-6)
    assert result.accuracy == pytest.approx(float((out.probs.argmax(-1).numpy() == w.labels).mean()))
    assert result.updates == 0 and result.skipped == 0


@pytest.mark.parametrize("reset, count", [("never", 0), ("state", 2), ("all", 2)])
def test_reset_between_episodes(tiny_predictor, small_graph, reset, count):
    rec = Recorder(tiny_predictor)
    run_stream(tiny_predictor, [_episode(), _episode(), _episode()], small_graph, rec, 1, reset=reset)
    assert rec.resets == count


def test_nrls_stream_summary(tiny_predictor, small_graph):
    rng = np.random.default_rng(1)
    pos = np.cumsum(rng.normal(0, 0.01, size=(30, 3)), axis=0)
    ep = Episode(positions=pos, labels=np.zeros(30, int), valid=np.ones(30, bool), timestamps=np.arange(30) / 20)
    base = run_stream(tiny_predictor, [ep], small_graph, "none", 2)
    res = run_stream(tiny_predictor, [ep], small_graph, "nrls", 2, block="neuron", keep_predictions=True)
    row = res.summary(base)
    assert row["method"] == "nrls" and row["block"] == "neuron" and row["k"] == 2
    assert row["updates"] == 30 - 2 - 2 and row["skipped"] == 0
    assert row["median_update_ms"] > 0 and row["ms_per_sample"] > 0
    assert "mse_change" in row and res.trajectories.shape == (res.samples, 4, 3)
    assert res.running_mse(5).shape == (res.samples,)


def test_stream_refuses_bad_arguments(tiny_predictor, small_graph):
    ep = _episode()
    with pytest.raises(AdaptorError, match=r"k must be an integer in 1..4 \(the horizon\)"):
        run_stream(tiny_predictor, [ep], small_graph, "none", 5)
    with pytest.raises(AdaptorError, match="reset must be one of never, state, all"):
        run_stream(tiny_predictor, [ep], small_graph, "none", 1, reset="sometimes")
    with pytest.raises(AdaptorError, match="adaptation method must be one of none, nrls, rls, sgd, adam"):
        run_stream(tiny_predictor, [ep], small_graph, "kalman", 1)
    with pytest.raises(AdaptorError, match="adaptor must be an Adaptor or a method name"):
        run_stream(tiny_predictor, [ep], small_graph, 3, 1)
    with pytest.raises(AdaptorError, match=r"options \['block'\] only apply when adaptor is a method name"):
        run_stream(tiny_predictor, [ep], small_graph, NrlsAdaptor(tiny_predictor), 1, block="gate")
    with pytest.raises(AdaptorError, match=r"label\(s\) \[7\] are not actions of task"):
        run_stream(tiny_predictor, [_episode(label=7)], small_graph, "none", 1)
    with pytest.raises(AdaptorError, match="nrls: .*unexpected keyword"):
        run_stream(tiny_predictor, [ep], small_graph, "nrls", 1, colour="red")


def test_stream_threads_are_restored(tiny_predictor, small_graph):
    torch.set_num_threads(1)
    run_stream(tiny_predictor, [_episode()], small_graph, "none", 1, threads=2)
    assert torch.get_num_threads() == 1
    with pytest.raises(AdaptorError, match="threads must be an integer >= 1 or None; got 0"):
        run_stream(tiny_predictor, [_episode()], small_graph, "none", 1, threads=0)


def test_max_updates_caps_the_updates_not_the_scoring(tiny_predictor, small_graph):
    free = run_stream(tiny_predictor, [_episode()], small_graph, Recorder(tiny_predictor), 1)
    rec = Recorder(tiny_predictor)
    capped = run_stream(tiny_predictor, [_episode()], small_graph, rec, 1, max_updates=3)
    assert [e[0] for e in rec.log].count("update") == 3 and capped.updates == 3 < free.updates
    assert capped.frame.tolist() == free.frame.tolist()  # every window is still predicted and scored


def _result(err, predicted, label, *, frame=None, pms=None, uframe=(), ums=(), k=1):
    n = len(err)
    a = np.asarray
    return StreamResult(settings={"method": "x", "k": k, "mode": "multi"}, episode=np.zeros(n, np.int64),
                        frame=a(range(n) if frame is None else frame, np.int64), sq_error_cm2=a(err, float),
                        predicted=a(predicted, np.int64), label=a(label, np.int64),
                        predict_ms=a(np.ones(n) if pms is None else pms, float),
                        update_episode=np.zeros(len(uframe), np.int64), update_frame=a(uframe, np.int64),
                        update_ms=a(ums, float), update_ok=np.ones(len(uframe), bool))


def test_summary_mse_is_the_mean_and_changes_are_against_the_baseline():
    res = _result([1.0, 2.0, 6.0], [0, 1, 1], [0, 1, 2])
    base = _result([2.0, 2.0, 2.0], [0, 0, 0], [0, 1, 2])
    assert res.mse_cm2 == 3.0 and res.accuracy == pytest.approx(2 / 3)
    row = res.summary(base)
    assert row["mse_change"] == pytest.approx(0.5)  # 50 % worse than the baseline's 2 cm^2
    assert row["accuracy_change"] == pytest.approx(1 / 3)


def test_ms_per_sample_adds_each_update_to_the_frame_it_ran_at():
    # k = 2: the update of window s runs at frame s + 2
    res = _result([0.0] * 3, [0] * 3, [0] * 3, frame=[5, 6, 7], uframe=[3, 4, 5], ums=[10.0, 10.0, 0.0], k=2)
    assert res.ms_per_sample == 11.0  # frames 5, 6, 7: 1 + 10, 1 + 10, 1 + 0


@pytest.mark.parametrize("method", ["none", "recorder"])
def test_each_scored_window_has_the_label_of_its_last_observed_frame(tiny_predictor, small_graph, method):
    ep = _episode(T=20)
    ep.labels[9:] = small_graph.labels["b"]  # the action changes at frame 9
    adaptor = "none" if method == "none" else Recorder(tiny_predictor)
    res = run_stream(tiny_predictor, [ep], small_graph, adaptor, 1)
    lookup = {small_graph.labels[a]: small_graph.index[a] for a in small_graph.actions}
    assert res.label.tolist() == [lookup[int(ep.labels[t])] for t in res.frame]
    assert 8 in res.frame.tolist()


def test_state_reset_is_not_a_full_reset(tiny_predictor, small_graph):
    class Counting(Recorder):
        def __init__(self, model):
            super().__init__(model)
            self.full = 0

        def reset(self):
            self.full += 1
            super().reset()

    for reset, full in [("state", 0), ("all", 2)]:
        rec = Counting(tiny_predictor)
        run_stream(tiny_predictor, [_episode(), _episode(), _episode()], small_graph, rec, 1, reset=reset)
        assert rec.full == full, reset


def test_a_static_stream_over_an_episode_too_short_for_a_window(tiny_predictor, small_graph):
    res = run_stream(tiny_predictor, [_episode(T=5), _episode(T=20)], small_graph, "none", 1)
    assert res.episode.tolist() == [1] * 14 and res.frame.tolist() == list(range(2, 16))
    alone = run_stream(tiny_predictor, [_episode(T=6)], small_graph, "none", 1)
    assert alone.samples == 0 and alone.updates == 0  # fixed weights: no updates, even on a short episode


@pytest.mark.parametrize("min_history", [0, -1, "n + 1"])
def test_run_stream_refuses_a_min_history_outside_1_to_n(tiny_predictor, small_graph, min_history):
    n = tiny_predictor.config.n_history
    min_history = n + 1 if min_history == "n + 1" else min_history
    with pytest.raises(AdaptorError, match=rf"min_history must be in 1..{n} .*; got {min_history}"):
        run_stream(tiny_predictor, [_episode()], small_graph, "none", 1, min_history=min_history)


def test_a_static_streams_prediction_time_is_per_window(tiny_predictor, small_graph, monkeypatch):
    clock = iter(range(10**6))
    monkeypatch.setattr(stream_module, "time", types.SimpleNamespace(perf_counter=lambda: float(next(clock))))
    res = run_stream(tiny_predictor, [_episode(T=20)], small_graph, "none", 1)
    assert res.samples == 14 and np.allclose(res.predict_ms, 1000.0 / 14)  # one batched call of 1 s


class Log(Recorder):
    def update(self, history_window, observed_future_k, mask=None):
        h = torch.as_tensor(history_window)
        self.log.append(("update", _frame(h[-1, 0]), int(torch.as_tensor(mask).sum()),
                         observed_future_k.tolist()))
        return True


def test_a_frame_without_a_position_is_lost_for_the_updates_too(tiny_predictor, small_graph):
    ep = _episode(T=30)
    ep.positions[12] = 0.0  # what a tracker sends for an unseen joint: has_position() calls it lost
    rec = Log(tiny_predictor)
    run_stream(tiny_predictor, [ep], small_graph, rec, 2)
    predicted = [e[1] for e in rec.log if e[0] == "predict"]
    assert all(not t < 12 <= t + 4 for t in predicted)  # the scoring treats frame 12 as lost
    ups = [e for e in rec.log if e[0] == "update"]
    assert ups
    bad = [u for u in ups if u[2] < tiny_predictor.config.min_history or [0.0, 0.0, 0.0] in u[3]]
    assert not bad  # no update reads frame 12 or has fewer than min_history real frames
