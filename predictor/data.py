"""From episodes to training windows: sliding windows, short-clip padding, splits and augmentation.

A window ending at frame ``t`` of an episode holds the history ``t-n+1 .. t`` (positions and
velocities ``p[s] - p[s-1]``), the future positions ``t+1 .. t+m`` and the label of frame ``t``
(the action being performed at the last observed frame) as a class index in ``graph.index`` order.

Short clips are padded and masked, not dropped. The public dataset's clips are single actions
of 11-196 frames and 31 % of actor A's training clips are shorter than n + m = 30 frames:
dropping them would remove those clips (and so the fastest executions of each action)
altogether. A window therefore needs ``min_history`` real frames (default 10) and the full m
future frames (so that every MSE is the paper's average over m steps); the missing start of
its history is filled with the first frame (the hand at rest, velocity 0) and marked False in
``mask``, which the model uses to hold its encoder state and to exclude those steps from attention.
A frame without a position (``valid`` false, or not finite) ends a run of frames: the next run starts
like a new stream, its first frame with velocity 0 and the frames before it padded, so that after a
lost frame a window is back as soon as it holds ``min_history`` real frames again. A window's
future must be entirely valid.
Measured on actor A (train -> valid, default model, one seed): trained with padding, 0.9925 accuracy
and 2.44 cm^2 on all 1875 windows with >= 10 real frames; trained on full windows only, 0.9867 and
3.53 cm^2 there, and the same on the 1344 full-history windows (0.9948 / 1.50 vs 0.9933 / 1.44).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import DataError

__all__ = [
    "Windows",
    "augment_episode",
    "episode_velocities",
    "episode_windows",
    "has_position",
    "history_window",
    "make_windows",
    "run_starts",
    "sensor_noise",
    "split_episodes",
]


@dataclass
class Windows:
    """N windows; arrays are numpy, ready for ``torch.from_numpy``.

    Attributes
    ----------
    history : float32 (N, T, 6)   positions (m) and velocities (m per frame)
    future : float32 (N, H, 3)    positions (m) of the next H frames
    labels : int64 (N,)           class index (``graph.index`` order) of the last observed frame's action
    episode : int64 (N,)          index of the source episode in the list given to :func:`make_windows`
    frame : int64 (N,)            index of the last observed frame in its episode
    mask : bool (N, T)            True for real frames, False for the padding of a short history
    """

    history: np.ndarray
    future: np.ndarray
    labels: np.ndarray
    episode: np.ndarray
    frame: np.ndarray
    mask: np.ndarray

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def subset(self, index) -> Windows:
        return Windows(self.history[index], self.future[index], self.labels[index], self.episode[index],
                       self.frame[index], self.mask[index])

    def tensors(self):
        """The arrays as torch tensors: history, future, labels, mask."""
        import torch

        return (torch.from_numpy(self.history), torch.from_numpy(self.future), torch.from_numpy(self.labels),
                torch.from_numpy(self.mask))


def episode_velocities(positions: np.ndarray, starts: np.ndarray | None = None) -> np.ndarray:
    """``p[t] - p[t-1]`` with 0 for the first frame of each run: (T, 3) -> (T, 3), metres per frame.

    ``starts`` (T,) is :func:`run_starts` of the frames' validity; None means one run, all valid.
    """
    vel = np.zeros_like(positions)
    with np.errstate(invalid="ignore"):  # inf - inf beside a lost frame: NaN, zeroed or masked below
        vel[1:] = positions[1:] - positions[:-1]
    if starts is not None:
        vel[starts >= np.arange(len(starts))] = 0.0  # a run's first frame, and the lost frames themselves
    return vel


def run_starts(good: np.ndarray) -> np.ndarray:
    """For each frame, the first frame of the run of valid frames it belongs to: (T,) bool -> (T,) int.

    A lost frame gets its own index + 1 (a run that has not started), so ``t - starts[t] + 1`` is the
    number of real frames up to ``t`` in every case (0 for a lost frame).
    """
    frames = np.arange(len(good))
    last_lost = np.maximum.accumulate(np.where(good, -1, frames)) if len(good) else frames  # -1: none yet
    return last_lost + 1


def _class_indices(episode, graph, where: str) -> np.ndarray:
    by_label = {graph.labels[a]: graph.index[a] for a in graph.actions}
    labels = np.asarray(episode.labels)
    unknown = sorted(set(np.unique(labels).tolist()) - set(by_label))
    if unknown:
        raise DataError(f"{where}: label(s) {unknown} are not actions of task {graph.name!r} "
                        f"(labels {sorted(by_label)}); was the data recorded for another task?")
    lookup = np.full(max(by_label) + 1, -1, dtype=np.int64)
    for label, index in by_label.items():
        lookup[label] = index
    return lookup[labels]


def has_position(positions: np.ndarray) -> np.ndarray:
    """Boolean (...,) over (..., 3) positions: finite, and not exactly (0, 0, 0), which trackers
    report for a joint they do not see (the online pipeline counts such a frame lost too)."""
    return np.isfinite(positions).all(-1) & positions.any(-1)


def episode_windows(positions: np.ndarray, valid: np.ndarray, n: int, m: int, min_history: int):
    """Window arrays of one episode's (T, 3) track: history, future, mask and the last observed frames.

    Windows whose history or future touches an invalid (lost) frame are left out: one marked
    invalid, or without a position (:func:`has_position`).
    """
    T = positions.shape[0]
    last = np.arange(min_history - 1, T - m)  # (W,) last observed frame of each window
    if last.size == 0:
        return (np.zeros((0, n, 6), np.float32), np.zeros((0, m, 3), np.float32),
                np.zeros((0, n), bool), last.astype(np.int64))
    good = valid & has_position(positions)  # (T,)
    starts = run_starts(good)  # (T,)
    first = np.maximum(last - n + 1, starts[last])  # (W,) first real frame: the window's, or its run's
    fut_idx = last[:, None] + np.arange(1, m + 1)  # (W, m)
    keep = (last - first + 1 >= min_history) & good[fut_idx].all(1)  # every real frame is valid by construction
    last, first, fut_idx = last[keep], first[keep], fut_idx[keep]
    # Cast per frame, then gather per window, into one float32 array: the values of gathering in float64
    # and casting, with a fifth of the temporaries (2.7 KB a frame of training data before).
    pos = positions.astype(np.float32)  # (T, 3)
    vel = episode_velocities(positions, starts).astype(np.float32)  # (T, 3)
    idx = last[:, None] + np.arange(-n + 1, 1)  # (W, n)
    mask = idx >= first[:, None]  # (W, n)
    np.maximum(idx, first[:, None], out=idx)  # padding repeats the first real frame
    history = np.empty((len(last), n, 6), np.float32)  # (W, n, 6)
    history[..., :3] = pos[idx]
    history[..., 3:] = np.where(mask[..., None], vel[idx], np.float32(0.0))  # the resting hand does not move
    return history, pos[fut_idx], mask, last.astype(np.int64)


def make_windows(episodes, graph, n: int = 20, m: int = 10, *, min_history: int | None = None,
                 joint: int = 0) -> Windows:
    """Sliding windows (stride 1) over every episode.

    Parameters
    ----------
    episodes : sequence of envs.episode.Episode
    graph : taskgraph.AndOrGraph
        Maps the episodes' integer labels to class indices (``graph.index`` order).
    n, m : int
        History and horizon lengths (frames).
    min_history : int, optional
        Real frames a window needs (default ``n``: no padding). Fewer are padded and masked.
    joint : int
        Which joint of ``Episode.positions`` (T, J, 3) to use; 0 is the right wrist.

    Returns
    -------
    Windows
    """
    n, m = int(n), int(m)
    min_history = n if min_history is None else int(min_history)
    if n < 1 or m < 1 or not 1 <= min_history <= n:
        raise DataError(f"need n >= 1, m >= 1 and 1 <= min_history <= n; got n={n}, m={m}, min_history={min_history}")
    parts = []
    for i, ep in enumerate(episodes):
        where = f"episode {i} ({ep.source or ep.subject})"
        if ep.positions.ndim != 3 or not 0 <= joint < ep.positions.shape[1]:
            raise DataError(f"{where}: has no joint {joint}; positions are {ep.positions.shape}")
        classes = _class_indices(ep, graph, where)  # (T,)
        hist, fut, mask, last = episode_windows(ep.positions[:, joint, :].astype(np.float64), ep.valid, n, m,
                                                min_history)
        parts.append((hist, fut, classes[last], np.full(last.shape, i, np.int64), last, mask))
    if not parts:
        raise DataError("no episodes to make windows from")
    cat = [np.concatenate([p[k] for p in parts]) for k in range(6)]
    return Windows(cat[0], cat[1], cat[2].astype(np.int64), cat[3], cat[4], cat[5])


def history_window(positions: np.ndarray, t: int, n: int, valid: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The model input for a stream at frame ``t``: positions (T, 3) m -> history (n, 6), mask (n,).

    Frames before the stream's start, or before the run of ``valid`` frames that holds ``t``, are
    padded like a short clip (the run's first frame, velocity 0, mask False), as in
    :func:`episode_windows`. ``mask.sum()`` is the number of real frames; 0 when frame ``t`` is lost.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3 or not 0 <= t < positions.shape[0]:
        raise DataError(f"positions must be (T, 3) and 0 <= t < T; got {positions.shape} and t={t}")
    good = np.ones(t + 1, bool) if valid is None else np.asarray(valid[: t + 1], bool)
    good = good & has_position(positions[: t + 1])
    starts = run_starts(good)  # (t+1,)
    vel = episode_velocities(positions[: t + 1], starts)  # (t+1, 3)
    idx = t + np.arange(-n + 1, 1)  # (n,)
    first = max(t - n + 1, int(starts[t]))
    mask = idx >= first
    idx = np.clip(idx, min(first, t), None)
    vel_h = np.where(mask[:, None], vel[idx], 0.0)  # (n, 3)
    return np.concatenate([positions[idx], vel_h], axis=-1).astype(np.float32), mask


def split_episodes(episodes, fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Indices (train, held-out) of a seeded split; stratified by an episode's first label.

    Every label keeps at least one training episode; a label with two or more episodes gives
    ``round(fraction * count)`` (at least one) of them to the held-out part.
    """
    if len(episodes) < 2:
        raise DataError(f"need at least 2 episodes to hold some out for validation; got {len(episodes)}")
    rng = np.random.default_rng(seed)
    groups: dict[int, list[int]] = {}
    for i, ep in enumerate(episodes):
        groups.setdefault(int(ep.labels[0]) if ep.frames else -1, []).append(i)
    train, held = [], []
    for key in sorted(groups):
        members = list(rng.permutation(groups[key]))
        k = 0 if len(members) < 2 else min(len(members) - 1, max(1, round(fraction * len(members))))
        held += [int(i) for i in members[:k]]
        train += [int(i) for i in members[k:]]
    if not held:  # every label has one episode: hold out a random share anyway
        order = list(rng.permutation(len(episodes)))
        k = min(len(episodes) - 1, max(1, round(fraction * len(episodes))))  # and at least one to train on
        held, train = sorted(int(i) for i in order[:k]), sorted(int(i) for i in order[k:])
    return sorted(train), sorted(held)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula: the 3x3 rotation by ``angle`` (rad) about the unit vector ``axis``."""
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _bend_arcs(pos: np.ndarray, labels: np.ndarray, rng: np.random.Generator, aug) -> np.ndarray:
    """Mirror, turn and rescale each action's deviation from its chord: (T, J, 3) -> (T, J, 3).

    With probability ``aug.arc_mirror`` the sideways part of the deviation (along up x chord) changes
    sign while its lift along ``aug.up`` stays: the path bends the other way, as a reach of the other
    hand's habit does. Then the deviation turns about the chord by up to ``aug.arc_rotate_deg`` and
    scales by a factor in ``1 +- aug.arc_scale``. A segment's first and last frames lie on its chord,
    so they do not move and chained actions stay continuous. This varies which way and how far a
    reach bends, which differs between people.
    """
    out = pos.copy()
    up = np.asarray(aug.up, dtype=np.float64)
    up /= np.linalg.norm(up)
    change = np.flatnonzero(np.diff(labels)) + 1
    for a, b in zip(np.concatenate([[0], change]), np.concatenate([change, [len(labels)]])):
        if b - a < 3:
            continue
        start, end = pos[a, 0], pos[b - 1, 0]  # (3,) chord of the tracked joint
        chord = end - start
        length = float(np.linalg.norm(chord))
        if length < max(aug.arc_min_m, 1e-6):
            continue
        u = chord / length
        d = pos[a:b] - start  # (S, J, 3)
        along = (d @ u)[..., None] * u  # (S, J, 3)
        perp = d - along
        if aug.arc_mirror > 0 and rng.uniform() < aug.arc_mirror:
            side = np.cross(up, u)  # horizontal, across the chord (none for a vertical chord)
            norm = float(np.linalg.norm(side))
            if norm > 1e-6:
                side /= norm
                perp = perp - 2.0 * (perp @ side)[..., None] * side  # reflect the sideways bend, keep the lift
        phi = math.radians(rng.uniform(-aug.arc_rotate_deg, aug.arc_rotate_deg))
        k = 1.0 + rng.uniform(-aug.arc_scale, aug.arc_scale)
        turned = math.cos(phi) * perp + math.sin(phi) * np.cross(u, perp)  # Rodrigues with perp orthogonal to u
        out[a:b] = start + along + k * turned
    return out


def _move_places(pos: np.ndarray, labels: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """Shift every action's end point by N(0, sigma) per axis, blending linearly within each action.

    The first frame stays; the displacement at frame t interpolates between the displacements of
    the boundaries around it, so the path stays continuous and each action still ends at its
    (moved) place: as if the items on the table were placed a little differently.
    """
    change = np.flatnonzero(np.diff(labels)) + 1
    knots = np.concatenate([[0], change - 1, [len(labels) - 1]])  # last frame of each action
    knots = np.unique(knots)
    shifts = rng.normal(0.0, sigma, size=(len(knots), 3))
    shifts[0] = 0.0
    frames = np.arange(len(labels))
    field = np.stack([np.interp(frames, knots, shifts[:, k]) for k in range(3)], axis=-1)  # (T, 3)
    return pos + field[:, None, :]


def sensor_noise(shape, rng: np.random.Generator, sigma: float, rho: float) -> np.ndarray:
    """AR(1) noise along the first axis: ``n[t] = rho n[t-1] + sqrt(1 - rho^2) w[t]``, scaled by ``sigma``.

    Stationary from the first frame (``n[0] = w[0]``), so every frame's standard deviation is
    ``sigma``. The recurrence is unrolled by doubling (``n[t] += rho^s n[t-s]`` for s = 1, 2, 4, ...):
    log2(T) array operations instead of T, stopping once ``rho^s`` is below 1e-12.
    """
    n = rng.normal(size=shape)
    n[1:] *= math.sqrt(1.0 - rho * rho)
    step, decay = 1, rho
    while step < len(n) and decay > 1e-12:
        n[step:] += decay * n[:-step]  # the product is a new array, made before the sum: old values
        step, decay = 2 * step, decay * decay
    return sigma * n


def _filled(pos: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``pos`` (T, J, 3) with each frame that is not valid (or not finite) interpolated from the valid frames
    around it, so that no perturbation mixes a lost frame's NaN into valid ones (they stay marked lost)."""
    good = np.flatnonzero(valid & np.isfinite(pos).all(axis=(1, 2)))
    if good.size == len(pos):
        return pos
    if good.size == 0:
        return np.zeros_like(pos)
    frames = np.arange(len(pos))
    out = np.empty_like(pos)
    for j in range(pos.shape[1]):
        for c in range(3):
            out[:, j, c] = np.interp(frames, good, pos[good, j, c])
    return out


def augment_episode(episode, rng: np.random.Generator, aug):
    """A randomly perturbed copy of an episode: time warping, bent arcs, rigid motion and scaling.

    Rotation (angle up to ``aug.rotate_deg`` about a random axis) and scaling (factor in
    ``1 +- aug.scale``) are about the first valid position, so the motion keeps its start;
    the whole episode then shifts by up to ``aug.translate_m``. Time warping replays it at a
    speed factor in ``1 +- aug.time_warp`` by linear interpolation (labels and validity by the
    nearest frame). With ``aug.arc_mirror`` / ``aug.arc_rotate_deg`` / ``aug.arc_scale`` each
    action's path first mirrors, turns and bends about its own start-to-end chord (see
    :func:`_bend_arcs`). ``aug`` is an :class:`predictor.config.AugmentConfig`. Lost frames are
    first filled in from their valid neighbours (:func:`_filled`) and stay marked lost; an episode
    without frames is returned as it is.
    """
    from envs.episode import Episode

    if episode.frames == 0:
        return episode
    valid = np.asarray(episode.valid, bool) & has_position(episode.positions).all(-1)  # (T,) (0, 0, 0) is lost
    pos = _filled(episode.positions.astype(np.float64), valid)  # (T, J, 3); lost frames stay marked lost
    T = pos.shape[0]
    labels = np.asarray(episode.labels)
    if aug.time_warp > 0 and T > 1:
        speed = rng.uniform(1 - aug.time_warp, 1 + aug.time_warp)
        src = np.arange(0.0, T - 1 + 1e-9, speed)  # (T',) fractional source frames
        lo = np.floor(src).astype(int)
        hi = np.minimum(lo + 1, T - 1)
        w = (src - lo)[:, None, None]
        pos = (1 - w) * pos[lo] + w * pos[hi]
        near = np.rint(src).astype(int)
        valid = valid[lo] & valid[hi]
        labels = labels[near]
    if aug.arc_mirror > 0 or aug.arc_rotate_deg > 0 or aug.arc_scale > 0:
        pos = _bend_arcs(pos, labels, rng, aug)
    if aug.place_jitter_m > 0:
        pos = _move_places(pos, labels, rng, aug.place_jitter_m)
    first = np.flatnonzero(valid)
    centre = pos[first[0]].mean(0) if first.size else np.zeros(3)  # (3,)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis) + 1e-12
    R = _rotation(axis, math.radians(rng.uniform(-aug.rotate_deg, aug.rotate_deg)))
    s = rng.uniform(1 - aug.scale, 1 + aug.scale)
    shift = rng.normal(size=3)
    shift *= aug.translate_m * rng.uniform() ** (1 / 3) / (np.linalg.norm(shift) + 1e-12)  # uniform in the ball
    pos = centre + s * (pos - centre) @ R.T + shift
    if aug.noise_m > 0:
        pos = pos + sensor_noise(pos.shape, rng, aug.noise_m * rng.uniform(), aug.noise_correlation)
    frames = pos.shape[0]
    dt = float(np.median(np.diff(episode.timestamps))) if episode.frames > 1 else 0.05
    return Episode(positions=pos.astype(np.float32), labels=labels, valid=valid,
                   timestamps=episode.timestamps[0] + dt * np.arange(frames), subject=episode.subject,
                   session=episode.session, kind=episode.kind, source=episode.source + "+aug", meta={})
