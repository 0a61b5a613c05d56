"""Property tests of make_windows / episode_windows against a slow, per-window reading of the
predictor.data module docstring, on random episodes (lengths, lost frames, min_history)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predictor.data import episode_windows, history_window, make_windows


def reference_windows(positions, valid, n, m, min_history):
    """Per last observed frame t, straight from the docstring:

    - history t-n+1 .. t, velocities p[s] - p[s-1]; future t+1 .. t+m;
    - a frame without a position (valid false, not finite, or exactly (0, 0, 0)) ends a run; the next
      run starts like a new stream: its first frame has velocity 0, the frames before it are padded
      with that first frame (velocity 0, mask False);
    - a window needs min_history real frames and a full, entirely valid future."""
    T = len(positions)
    good = [bool(valid[s]) and bool(np.isfinite(positions[s]).all()) and bool(np.any(positions[s] != 0))
            for s in range(T)]
    pos32 = positions.astype(np.float32)
    out = []
    for t in range(T):
        if t + m >= T or not good[t]:
            continue
        run_start = t
        while run_start > 0 and good[run_start - 1]:
            run_start -= 1
        first = max(t - n + 1, run_start)
        if t - first + 1 < min_history:
            continue
        if not all(good[t + 1: t + m + 1]):
            continue
        hist = np.zeros((n, 6), np.float32)
        mask = np.zeros(n, bool)
        for i in range(n):
            s = t - n + 1 + i
            if s >= first:
                mask[i] = True
                hist[i, :3] = pos32[s]
                if s > run_start:
                    hist[i, 3:] = (positions[s] - positions[s - 1]).astype(np.float32)
            else:
                hist[i, :3] = pos32[first]
        out.append((t, hist, pos32[t + 1: t + m + 1], mask))
    return out


@st.composite
def tracks(draw):
    T = draw(st.integers(0, 40))
    base = draw(st.lists(st.tuples(*[st.floats(-2, 2, allow_nan=False, width=32)] * 3), min_size=T, max_size=T))
    positions = np.array(base, dtype=np.float64).reshape(T, 3)
    valid = np.array(draw(st.lists(st.sampled_from([True, True, True, False]), min_size=T,
                                   max_size=T)), dtype=bool).reshape(T)
    for _ in range(draw(st.integers(0, 3))):  # a few frames without a position, valid or not
        if T:
            s = draw(st.integers(0, T - 1))
            positions[s] = draw(st.sampled_from([np.nan, np.inf, 0.0]))
    n = draw(st.integers(1, 8))
    m = draw(st.integers(1, 5))
    min_history = draw(st.integers(1, n))
    return positions, valid, n, m, min_history


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(track=tracks())
def test_episode_windows_equal_the_per_window_reference(track):
    positions, valid, n, m, min_history = track
    history, future, mask, last = episode_windows(positions, valid, n, m, min_history)
    ref = reference_windows(positions, valid, n, m, min_history)
    assert history.shape == (len(ref), n, 6) and future.shape == (len(ref), m, 3) and mask.shape == (len(ref), n)
    assert history.dtype == np.float32 and future.dtype == np.float32 and mask.dtype == bool
    assert last.tolist() == [t for t, *_ in ref]
    for i, (t, h, f, mk) in enumerate(ref):
        np.testing.assert_array_equal(mask[i], mk)
        np.testing.assert_array_equal(history[i], h)
        np.testing.assert_array_equal(future[i], f)
        assert np.isfinite(history[i]).all() and np.isfinite(future[i]).all()
        # the online pipeline builds the same model input
        online, online_mask = history_window(positions, t, n, valid)
        np.testing.assert_array_equal(online_mask, mk)
        np.testing.assert_array_equal(online, h)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tracks_=st.lists(tracks(), min_size=1, max_size=3), data=st.data())
def test_make_windows_concatenates_episodes_with_labels_frames_and_indices(tracks_, data):
    import taskgraph as tg
    from envs.episode import Episode

    graph = tg.parse("task t\naction x = 7\naction y = 3\naction z = 12\ngoal <- x & y & z\n")
    n, m, min_history = tracks_[0][2:]
    episodes, refs = [], []
    for positions, valid, *_ in tracks_:
        T = len(positions)
        labels = np.array(data.draw(st.lists(st.sampled_from([7, 3, 12]), min_size=T, max_size=T)), np.int64)
        ep = Episode(positions.astype(np.float32), labels, valid, np.arange(T) / 20.0)
        episodes.append(ep)
        refs.append((ep, reference_windows(ep.positions[:, 0].astype(np.float64), valid, n, m, min_history)))
    w = make_windows(episodes, graph, n=n, m=m, min_history=min_history)
    expect = [(i, t, h, f, mk, graph.index[graph.resolve(int(ep.labels[t]))])
              for i, (ep, ref) in enumerate(refs) for t, h, f, mk in ref]
    assert len(w) == len(expect)
    assert w.episode.tolist() == [e[0] for e in expect] and w.frame.tolist() == [e[1] for e in expect]
    assert w.labels.tolist() == [e[5] for e in expect] and w.labels.dtype == np.int64
    for j, (_, _, h, f, mk, _) in enumerate(expect):
        np.testing.assert_array_equal(w.history[j], h)
        np.testing.assert_array_equal(w.future[j], f)
        np.testing.assert_array_equal(w.mask[j], mk)
