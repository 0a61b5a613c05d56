"""The online pipeline: one object that consumes wrist frames and says what the person is doing.

Each frame :meth:`OnlinePipeline.step`

1. scores the prediction made ``horizon`` frames ago (its whole future is now observed);
2. predicts the next ``horizon`` positions and the intention from the last ``n_history`` frames;
3. adapts the network with the window that ended ``k`` frames ago and the ``k`` frames observed
   since (NRLS-PAA by default): that window's prediction was made, and scored, before this update;
4. decodes the intention against the task graph (:class:`taskgraph.GraphDecoder`) and feeds
   each newly decoded action to a streaming :class:`taskgraph.ProgressTracker`.

The order predict-then-update matches :func:`predictor.adapt.stream.run_stream`, so the two give
the same errors on the same stream, as long as it has no frame the pipeline takes for a tracker's
fault: only the pipeline, which faces a live tracker, treats a jump (``max_jump_m``), a position of
exactly (0, 0, 0) or one beyond ``MAX_REACH_M`` as a lost frame (both adaptors skip an update on a
window with the last).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .adapt.base import MAX_REACH_M
from .errors import DataError, check_predictor

DEFAULT_FPS = 20.0  # the public recordings' rate, for a model without one in its file
COAST_SECONDS = 10.0  # the default coast_frames, in seconds: a loss longer than this holds the task
#: what the options' refusal shows as an example
EXAMPLE_OPTIONS = {"adapt_options": '{"block": "neuron"}', "decoder_options": '{"duration": header["action_frames"]}'}

__all__ = ["OnlinePipeline", "FrameOutput", "EpisodeTrace", "action_frames"]

CM2_PER_M2 = 1e4


@dataclass(frozen=True)
class FrameOutput:
    """What the pipeline knows after one frame. Class indices are in ``graph.actions`` order.

    ``trajectory`` is None until the history holds ``min_history`` valid frames: at the start, and
    after a frame without a position (``valid=False``, a non-finite or masked one, exactly (0, 0, 0),
    one further than :data:`~predictor.adapt.base.MAX_REACH_M` from the sensor on an axis, or a
    jump: see ``max_jump_m``), where the next frames start again like a new stream
    (:mod:`predictor.data`; the windows :func:`~predictor.adapt.stream.run_stream` scores). When it
    is set, ``raw`` is the classifier's distribution, otherwise uniform. ``error_cm2`` scores the
    prediction made ``horizon`` frames ago (None when there was none). ``lost`` says the frame's
    position was not accepted. A frame without a prediction (``trajectory`` None) gives the decoder
    no evidence: the decoded intention, the posterior and the progress are the last frame's (they
    hold through a loss of tracking, and do not drift on the task's timing alone), ``raw`` is
    uniform and ``raw_intention`` 0.

    ``progress`` counts the actions the person has left: the last action of an execution counts once
    the person leaves it, so on a single execution it stays below 1 while the last action goes on.
    ``progress_with_current`` counts the current action too, and reaches 1 while the last action is
    performed, as the tracker (which counts an action at its start) and the environments report.
    """

    frame: int
    trajectory: np.ndarray | None  # (H, 3) metres
    raw: np.ndarray  # (K,)
    masked: np.ndarray  # (K,)
    posterior: np.ndarray  # (K,) filtered
    raw_intention: int
    masked_intention: int
    intention: int  # filtered, decoded against the graph
    progress: float  # expected progress of the completed actions
    error_cm2: float | None
    updated: bool
    ms: float
    lost: bool = False  # no position accepted this frame (see the class docstring)
    progress_with_current: float = 0.0  # expected progress counting the current action as done too


@dataclass
class EpisodeTrace:
    """Per-frame outputs of one episode, as arrays, with the truth beside them."""

    truth: np.ndarray  # (T,) class indices
    raw: np.ndarray
    masked: np.ndarray
    filtered: np.ndarray
    progress: np.ndarray  # (T,) expected progress
    true_progress: np.ndarray  # (T,)
    error_cm2: np.ndarray  # (T,) error of the prediction scored at each frame, NaN where none
    ms: np.ndarray  # (T,)
    meta: dict = field(default_factory=dict)
    predicted: np.ndarray | None = None  # (T,) bool: the frame had a prediction (None: every frame had)

    def scored(self) -> np.ndarray:
        """Boolean (T,): the frames whose intentions are scored, those with a prediction. On the
        others ``raw`` is 0 by convention, and scoring it would credit the task's action 0."""
        return np.ones(len(self.truth), dtype=bool) if self.predicted is None else np.asarray(self.predicted, bool)


def action_frames(episodes, graph, *, at_least: float = 9.0) -> np.ndarray:
    """Mean frames per action segment in ``episodes`` (K,), in ``graph.actions`` order.

    The graph decoder's dwell times (``decoder_options={"duration": ...}``); an action absent from
    the episodes gets the overall mean, and one shorter than ``at_least`` frames on average counts
    as ``at_least`` (the decoder's 8 phases need more than 8 frames). They fit the person who
    recorded the demonstrations; on a new person they decode about as well as the decoder's
    default of 33 frames (``bench/decoder_real.py``).
    """
    sums, counts = np.zeros(len(graph.actions)), np.zeros(len(graph.actions))
    lookup = {graph.labels[a]: i for i, a in enumerate(graph.actions)}
    for ep in episodes:
        for label, a, b in ep.segments():
            if label in lookup:
                sums[lookup[label]] += b - a
                counts[lookup[label]] += 1
    if not counts.any():
        raise DataError("no action segments to measure durations from")
    mean = np.where(counts > 0, sums / np.maximum(counts, 1), sums.sum() / counts.sum())
    return np.maximum(mean, at_least)


class OnlinePipeline:
    """Prediction, adaptation, graph decoding and progress tracking for one person's stream.

    Parameters
    ----------
    model : MultiTaskPredictor
        A trained predictor for ``graph`` (it is not changed: the adaptor works on a copy).
    graph : taskgraph.AndOrGraph
    adapt : str, Adaptor or None
        ``"nrls"`` (default), ``"rls"``, ``"sgd"``, ``"adam"``, ``"none"``/None, or a built adaptor.
    k : int
        Steps stacked per update.
    adapt_options : dict
        Options of the adaptor (e.g. ``{"block": "neuron"}``).
    decoder_options : dict
        Options of :class:`taskgraph.GraphDecoder` (e.g. ``{"duration": action_frames(...)}``).
    intention : {"trained", "adapted"}
        When the pipeline builds the adaptor: whether the intention comes from the trained weights
        (default) or from the adapted ones (the paper's choice). Adaptation fits the trajectory
        error only; on a new synthetic person the adapted classifier was a little less accurate
        (lefty, 8 episodes, neuron-block NRLS-PAA at k=5: 0.783 against 0.795 unadapted; without
        the variance bound 0.700), while the trajectory is the same either way. A built ``adapt``
        keeps its own setting.
    max_jump_m : float > 0 or None
        A position further than this from the last accepted one (default 0.3 m: 6 m/s at 20 Hz;
        the public recordings move at most 4.5 cm a frame, the synthetic subjects 5.8 cm) is a
        tracker's jump (a joint swap, a reflection) and is treated as a lost frame; fitted, a single
        1 m jump raised NRLS-PAA's later error by 15-40 %. After ``relock`` such frames in a row
        that agree with each other (within ``max_jump_m`` of the one before), the wrist has truly
        moved (after a long loss of tracking, or the first frame was the glitch): the stream takes
        up from there. None accepts every finite frame.
    relock : int >= 1
        Consecutive frames that move the track.
    coast_frames : int >= 0
        A frame without a prediction (tracking lost, or the history refilling after it) is no
        evidence: the decoded intention and the progress hold. When predictions come back, the task
        is taken to have gone on through the frames missed, up to this many (default: 10 s, 200
        frames at 20 Hz), and held for the rest: the person may have stepped away (0 holds always).
        Before the stream's first prediction nothing goes on: nobody has started.
    fps : float > 0
        The model's frame rate, for :meth:`feed` and the default ``coast_frames``. Default: the
        rate :func:`~predictor.io.load_model` read from the model file (``header["fps"]``), else 20.
    fill_frames : int >= 0
        :meth:`feed` interpolates across a gap of at most this many frames between sensor frames
        (default 2: 0.1 s at 20 Hz, a dropped USB frame or two); a longer gap is lost frames.
    threads : int >= 1 or None
        Torch threads for a frame's work (default 1; the caller's setting is restored after each
        frame). A frame is a chain of tiny operations. On an idle 2-core machine two threads were
        15-20 % faster (``aog bench online``: 5.8-7.3 against 7.1-9.2 ms a frame), but with two, a
        core taken by something else stalls every operation: with a test run on the other core, 99
        ms a frame against 5.4 on one thread. Pass 2 on a machine kept for the pipeline; None leaves
        torch's setting.
    repeat : bool
        Whether the person does the task again once it is complete, with no :meth:`reset` between
        (a live stream at a workstation where the task is done over and over): the decoder starts a
        new execution when the last action of a complete one ends (``GraphDecoder(repeat=True)``),
        and a new tracker starts when the decoder's most probable state does (read ``pipe.tracker``
        each frame: it is replaced, and given back if the decoder revises the start). Off
        (default), a stream is one execution; a second one would be decoded against a finished task.

    Attributes
    ----------
    out_of_reach : int
        Frames refused so far because a coordinate lay beyond ``MAX_REACH_M`` (10 m): a
        tracker's glitch or "no reading" value (say 3.4e38), or a stream in centimetres. They are
        treated as lost frames, and the first one of a pipeline raises a ``UserWarning``.
    at_origin : int
        Frames refused so far because the position was exactly (0, 0, 0), the sensor's own place:
        what trackers report for a joint they do not see.
    jumps : int
        Frames refused so far as jumps (``max_jump_m``).
    dropped : int
        Readings :meth:`feed` returned None for (no frame stepped).
    interpolated : int
        Frames :meth:`feed` interpolated so far, between readings.
    out_of_order : int
        Readings :meth:`feed` dropped for a stamp before the one fed last.
    executions : int
        Executions completed and left since the last :meth:`reset` (``repeat``; the decoder's
        ``executions``).
    """

    def __init__(self, model, graph, *, adapt="nrls", k: int = 5, adapt_options: dict | None = None,
                 decoder_options: dict | None = None, intention: str = "trained", max_jump_m: float | None = 0.3,
                 relock: int = 3, repeat: bool = False, coast_frames: int | None = None,
                 fps: float | None = None, fill_frames: int = 2, threads: int | None = 1):
        import taskgraph as tg

        from .adapt import Adaptor, make_adaptor

        if not isinstance(graph, tg.AndOrGraph):
            raise DataError(f"graph must be a task graph (taskgraph.load('task.aog')); got {graph!r:.60}")
        check_predictor(model, "OnlinePipeline")
        cfg = model.config
        if getattr(model, "num_actions", len(graph.actions)) != len(graph.actions):
            raise DataError(f"the model predicts {model.num_actions} actions but task {graph.name!r} has "
                            f"{len(graph.actions)}: load the model with the graph it was trained for "
                            "(predictor.io.load_model checks it)")
        self.graph = graph
        self.n, self.horizon, self.min_history = int(cfg.n_history), int(cfg.horizon), int(cfg.min_history)
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= self.horizon:
            raise DataError(f"k must be an integer in 1..{self.horizon} (the horizon); got {k!r}")
        self.k = k = int(k)
        for name, options in (("adapt_options", adapt_options), ("decoder_options", decoder_options)):
            if options is not None and not isinstance(options, Mapping):
                raise DataError(f"{name} must be a dict of options (e.g. {EXAMPLE_OPTIONS[name]}); got "
                                f"{type(options).__name__} {options!r:.60}")
        if isinstance(adapt, Adaptor):
            if adapt_options:
                raise DataError("adapt_options apply to an adaptor the pipeline builds; a built adaptor keeps its own "
                                "options: give them to make_adaptor")
            theirs = getattr(adapt.model, "config", None)
            mine = (self.n, self.horizon, model.num_actions)
            if (getattr(theirs, "n_history", None), getattr(theirs, "horizon", None),
                    getattr(adapt.model, "num_actions", None)) != mine:
                raise DataError(f"the adaptor adapts another model than this pipeline's (history, horizon, actions "
                                f"{mine}): build it from the same model, make_adaptor(method, model)")
            self.adaptor = adapt
        else:
            self.adaptor = make_adaptor(adapt or "none", model, **{"intention": intention, **(adapt_options or {})})
        if not isinstance(repeat, (bool, np.bool_)):
            raise DataError(f"repeat must be True or False; got {repeat!r}")
        self.repeat = bool(repeat)
        if "repeat" in (decoder_options or {}):
            raise DataError("give repeat to OnlinePipeline, not in decoder_options: the tracker follows it too")
        try:
            self.decoder = tg.GraphDecoder(graph, repeat=self.repeat, **(decoder_options or {}))
        except TypeError as exc:  # an option GraphDecoder does not take
            if "unexpected keyword argument" not in str(exc):
                raise
            raise DataError(f"unknown decoder option: {str(exc).split('argument ', 1)[-1]} (see taskgraph.GraphDecoder "
                            "for the options)") from None
        self.tracker = tg.ProgressTracker(graph, strict=False)
        self._uniform = np.full(len(graph.actions), 1.0 / len(graph.actions))
        if max_jump_m is not None and not (isinstance(max_jump_m, (int, float)) and not isinstance(max_jump_m, bool)
                                           and 0 < max_jump_m < np.inf):
            raise DataError(f"max_jump_m must be a number of metres > 0, or None; got {max_jump_m!r}")
        if isinstance(relock, bool) or not isinstance(relock, (int, np.integer)) or relock < 1:
            raise DataError(f"relock must be an integer >= 1; got {relock!r}")
        self.max_jump_m, self.relock = max_jump_m, int(relock)
        if fps is None:
            fps = getattr(model, "frame_rate", None) or DEFAULT_FPS
        if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) or not 0 < fps < np.inf:
            raise DataError(f"fps must be a frame rate > 0 (the model's: header['fps']); got {fps!r}")
        if coast_frames is None:
            coast_frames = round(COAST_SECONDS * fps)
        if isinstance(coast_frames, bool) or not isinstance(coast_frames, (int, np.integer)) or coast_frames < 0:
            raise DataError(f"coast_frames must be an integer >= 0; got {coast_frames!r}")
        self.coast_frames = int(coast_frames)
        if isinstance(fill_frames, bool) or not isinstance(fill_frames, (int, np.integer)) or fill_frames < 0:
            raise DataError(f"fill_frames must be an integer >= 0; got {fill_frames!r}")
        self.fps, self.fill_frames = float(fps), int(fill_frames)
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, (int, np.integer))
                                    or threads < 1):
            raise DataError(f"threads must be an integer >= 1 (torch threads for a frame's work), or None; got "
                            f"{threads!r}")
        self.threads = None if threads is None else int(threads)
        self.dropped = 0
        self.interpolated = 0
        self.out_of_order = 0
        self._origin = np.zeros(3)
        self.out_of_reach = 0
        self.at_origin = 0
        self.jumps = 0
        self.reset()

    def reset(self, *, adaptor: bool = False) -> None:
        """Start a new episode: clear the history, the decoder and the tracker.

        The adaptation carries over (the same person) unless ``adaptor=True``.
        """
        # the update's window needs the frame before its first; scoring needs the last H frames
        keep = max(self.n + self.k + 1, self.horizon + 1)
        self._pos = np.zeros((keep, 3))
        self._ok = np.zeros(keep, dtype=bool)
        self._t = -1
        self._predictions: dict[int, np.ndarray] = {}
        self._decoded: int | None = None
        self._held = None  # the decoder's last result, held over frames without a prediction
        self._seen = False  # whether the stream has had a prediction yet (before one, no task time passes)
        self._missed = 0  # frames without a prediction since the last one
        self._anchor: np.ndarray | None = None  # the position of the last accepted frame
        self._clock: _Clock | None = None  # feed()'s
        self._mode: str | None = None  # "step" or "feed", whichever this stream uses
        self._suspects: list[np.ndarray] = []  # the jumps in a row since it
        self.executions = 0
        self._previous_tracker = self.tracker  # the tracker of the execution before the current one (repeat)
        self.decoder.reset()
        self.tracker.reset()
        if adaptor:
            self.adaptor.reset()

    # ------------------------------------------------------------------ one frame
    def _ordered(self) -> tuple[np.ndarray, np.ndarray]:
        """The buffered positions (L, 3) and validity (L,) in time order; the last row is the newest frame."""
        keep = self._pos.shape[0]
        frames = np.arange(max(0, self._t - keep + 1), self._t + 1) % keep
        return self._pos[frames], self._ok[frames]

    def _window(self, local: np.ndarray, ok: np.ndarray, j: int):
        """History (n, 6) and mask (n,) ending at row ``j`` of the buffer, or None without enough valid frames.

        The buffer holds at least n + 1 frames before row ``j`` once it is full, so a run that started
        before the buffer's first row reaches back past the window and the frame its velocity reads.
        """
        from .data import history_window

        if not ok[j]:
            return None
        hist, mask = history_window(local, j, self.n, valid=ok)
        return (hist, mask) if mask.sum() >= self.min_history else None

    def feed(self, position, stamp, valid: bool = True) -> FrameOutput | None:
        """Consume a sensor reading taken at ``stamp`` (seconds, from any origin), at the sensor's own rate.

        The model counts time in frames of ``fps``: frame ``f`` is due ``f / fps`` after the first
        reading fed since the last :meth:`reset`. A reading within a tenth of a period of a due frame
        is that frame; a due frame between two readings with positions is interpolated between them
        (linearly: a faster or jittering sensor, or up to ``fill_frames`` frames dropped), so it comes
        about one sensor period late. Readings without a position (``valid=False``, NaN, exactly
        (0, 0, 0), beyond reach) are left out like readings never sent, and a reading further than
        ``max_jump_m`` from the track is never interpolated towards (it is stepped only where it
        falls on a frame, where the jump rule decides). A frame that no pair of readings can bridge
        is a lost frame. Each due frame is stepped; the output is the last one's (its ``frame`` says
        which), or None when no frame was stepped: none fell due (a faster sensor), or it waits for
        the next reading (``dropped`` counts these readings, ``interpolated`` the frames interpolated).

        A reading stamped before the one fed last is dropped (``out_of_order``; a warning the first
        time); three in a row, and the clock is taken to have been set back: the frames go on from
        the newest stamp. A warning also says when the stamps stop advancing, or come too far apart
        to interpolate (stamps in milliseconds, or a sensor slower than ``fps / (fill_frames + 1)``).
        Use either :meth:`feed` or :meth:`step` after a reset.
        """
        if self._mode == "step":
            raise DataError("feed() after step() in one stream: the frames stepped have no times; reset() first")
        self._mode = "feed"
        position, valid = _frame(position, valid)
        now = _stamp(stamp)
        has = self._screen(position, valid, self._t + 1)  # a position (not yet the jump rule's verdict)
        clock, period = self._clock, 1.0 / self.fps
        if clock is None:
            out = self._advance(position, has)
            self._clock = _Clock(first=now, last=now, before=None if out.lost else (now, position))
            return out
        if now < clock.last:
            self.out_of_order += 1
            clock.behind += 1
            if self.out_of_order == 1:
                warnings.warn(f"a reading stamped {now!r} s came after one stamped {clock.last!r} s: it is dropped, as "
                              "are later ones out of order, until three in a row show the clock was set back",
                              stacklevel=2)
            if clock.behind < 3:
                return None
            clock.first, clock.before = now - self._t * period, None  # set back: frame _t is now
        clock.behind = 0
        clock.same = clock.same + 1 if now == clock.last else 0
        if clock.same == 10 and clock.warn("same"):
            warnings.warn(f"10 readings in a row stamped {now!r} s: the stamps do not advance (float32 seconds since "
                          "1970 step by 128 s: pass float64 stamps)", stacklevel=2)
        frame, snap = self._t, 0.1 * period
        due = int(np.floor((now + snap - clock.first) * self.fps))  # the last frame due by now
        snapped = due > frame and clock.first + due * period >= now - snap  # this reading is frame `due`
        between = due - frame - int(snapped)  # frames due before this reading, not yet stepped
        reach = (self.fill_frames + 1.1) * period
        bridgeable = clock.before is not None and now - clock.before[0] <= reach
        near = has and not self._off_track(position)
        out = None
        if near:
            if between and bridgeable:
                t0, p0 = clock.before
                for f in range(frame + 1, frame + 1 + between):
                    w = min(max((clock.first + f * period - t0) / (now - t0), 0.0), 1.0)
                    out = self._advance(p0 + (position - p0) * w, True)
                    self.interpolated += 1
            elif between:
                out = self._lose(between)
            clock.apart = clock.apart + 1 if clock.before is not None and not bridgeable else 0
            if clock.apart == 10 and clock.warn("apart"):
                gap = now - clock.before[0]
                warnings.warn(f"10 readings in a row came more than {self.fill_frames + 1} frames of {self.fps:g} Hz "
                              f"apart (the last {gap:.3g} s): the frames between them are lost, so nothing is "
                              f"predicted. Are the stamps in seconds? A sensor this slow needs fill_frames >= "
                              f"{int(np.ceil(gap * self.fps)) - 1}", stacklevel=2)
            if snapped:
                out = self._advance(position, True)
            clock.before = (now, position)
        elif has and snapped:  # off the track: lost frames up to it, then the jump rule decides
            if between:
                self._lose(between)
            out = self._advance(position, True)
            if not out.lost:  # the track moved there
                clock.before = (now, position)
        elif not has and not bridgeable and between + snapped:  # no later reading can bridge these
            out = self._lose(between + int(snapped))
        if out is None:
            self.dropped += 1
        clock.last = now
        return out

    def _lose(self, frames: int) -> FrameOutput:
        """Step ``frames`` >= 1 lost frames; the last one's output. After the buffer's length of them (and
        the horizon) nothing but the frame count and the frames missed changes, so the rest are counted,
        not stepped."""
        settle = max(self._pos.shape[0], self.horizon + 1)
        for _ in range(min(frames - 1, settle)):
            self._advance(self._origin, False)
        rest = frames - 1 - min(frames - 1, settle)
        self._t += rest
        if self._seen:
            self._missed += rest
        return self._advance(self._origin, False)

    def step(self, position, valid: bool = True) -> FrameOutput:
        """Consume the wrist position (3,) in metres of the next frame (``valid=False``, or None: none this frame)."""
        if self._mode == "feed":
            raise DataError("step() after feed() in one stream: feed() counts frames by their times; reset() first")
        self._mode = "step"
        position, valid = _frame(position, valid)
        return self._advance(position, self._screen(position, valid, self._t + 1))

    def _screen(self, position: np.ndarray, valid: bool, t: int) -> bool:
        """Whether a frame has a position: not exactly the sensor's origin, nor beyond reach (counted)."""
        if valid and not position.any():
            valid = False  # exactly the sensor's origin: how trackers report a joint they do not see
            self.at_origin += 1
        if valid and np.abs(position).max() > MAX_REACH_M:
            valid = False
            self.out_of_reach += 1
            if self.out_of_reach == 1:
                warnings.warn(f"frame {t}: wrist position {np.array2string(position, precision=3)} lies more than "
                              f"{MAX_REACH_M:g} m from the sensor on an axis; it is treated as a lost frame, as "
                              "are any later ones (positions are in metres: is the stream in cm?)", stacklevel=3)
        return valid

    def _advance(self, position: np.ndarray, valid: bool) -> FrameOutput:
        """One frame of a screened position (3,), on ``threads`` torch threads (the caller's setting restored)."""
        import torch

        before = torch.get_num_threads()
        if self.threads is None or before == self.threads:
            return self._frame(position, valid)
        torch.set_num_threads(self.threads)  # a few microseconds
        try:
            return self._frame(position, valid)
        finally:
            torch.set_num_threads(before)

    def _frame(self, position: np.ndarray, valid: bool) -> FrameOutput:
        """The jump rule, then prediction, adaptation and decoding."""
        import torch

        start = time.perf_counter()
        t = self._t = self._t + 1
        if valid and self.max_jump_m is not None:
            valid = self._no_jump(position)
        elif not valid:
            self._suspects = []  # a lost frame breaks a run of jumped frames: they must agree in a row
        keep = self._pos.shape[0]
        self._pos[t % keep] = position if valid else self._pos[(t - 1) % keep]
        self._ok[t % keep] = valid
        local, ok = self._ordered()  # gathered once: nothing below changes the buffer
        i = len(local) - 1  # the row of frame t

        # 1. score the prediction whose future is now complete
        error = None
        made = t - self.horizon
        if made in self._predictions:
            predicted = self._predictions.pop(made)
            if ok[i - self.horizon + 1 : i + 1].all():
                diff = predicted - local[i - self.horizon + 1 : i + 1]  # (H, 3)
                error = float((diff**2).sum(-1).mean() * CM2_PER_M2)

        # 2. predict
        trajectory, raw = None, self._uniform
        window = self._window(local, ok, i) if valid else None
        if window is not None:
            hist, mask = window
            trajectory, raw = self.adaptor.predict_window(hist, None if mask.all() else mask)  # (H, 3), (K,)
            trajectory, raw = trajectory.astype(np.float64), raw.astype(np.float64)
            self._predictions[t] = trajectory.copy()  # scored later: the caller may change the one returned

        # 3. adapt with the window that ended k frames ago and the k frames seen since
        updated = False
        j = i - self.k  # the row of frame t - k
        if j >= 0 and not self.adaptor.is_static and ok[j + 1 : i + 1].all():
            past = self._window(local, ok, j)
            if past is not None:
                observed = local[j + 1 : i + 1].astype(np.float32)  # (k, 3)
                updated = bool(self.adaptor.update(torch.from_numpy(past[0]), torch.from_numpy(observed),
                                                   torch.from_numpy(past[1])))

        # 4. decode against the graph, track the decoded actions. A frame without a prediction (lost, or
        # the history not yet full) is no evidence: the outputs hold. When evidence comes back, the
        # decoder first lets the task go on through the frames missed (at most coast_frames of them).
        if window is None and self._held is not None:
            decoded = self._held
            if self._seen:  # before the first prediction nobody has started: no task time to make up
                self._missed += 1
        else:
            for _ in range(min(self._missed, self.coast_frames)):
                self.decoder.step(self._uniform)
            decoded = self._held = self.decoder.step(raw)
            self._missed, self._seen = 0, window is not None
        if self.decoder.executions != self.executions:  # (repeat) the decoder began a new execution, or went back
            self._next_execution(self.decoder.executions > self.executions)
        if window is not None and decoded.intention != self._decoded:  # an intention decoded from evidence
            self._decoded = decoded.intention
            self.tracker.observe(self.graph.actions[decoded.intention])
        held = window is None
        return FrameOutput(
            frame=t, trajectory=trajectory, raw=self._uniform if held else decoded.raw, masked=decoded.masked,
            posterior=decoded.posterior, raw_intention=0 if held else decoded.raw_intention,
            masked_intention=decoded.masked_intention,
            intention=decoded.intention, progress=decoded.progress, error_cm2=error, updated=updated,
            ms=(time.perf_counter() - start) * 1e3, lost=not valid,
            progress_with_current=decoded.progress_with_current,
        )

    def _next_execution(self, forward: bool) -> None:
        """Start the tracker again for a new execution, or give back the one it left (the decoder went back)."""
        import taskgraph as tg

        if forward:
            self._previous_tracker = self.tracker
            self.tracker = tg.ProgressTracker(self.graph, strict=False)
            self._decoded = None
        else:
            self.tracker = self._previous_tracker
            self._decoded = self.graph.index[self.tracker.history[-1]] if self.tracker.history else None
        self.executions = self.decoder.executions

    def _off_track(self, position: np.ndarray) -> bool:
        """Whether a position lies further than ``max_jump_m`` from the last accepted one."""
        return (self.max_jump_m is not None and self._anchor is not None
                and bool(np.linalg.norm(position - self._anchor) > self.max_jump_m))

    def _no_jump(self, position: np.ndarray) -> bool:
        """Whether a valid frame continues the track (see ``max_jump_m``); moves the anchor if so."""
        if self._off_track(position):
            agrees = self._suspects and np.linalg.norm(position - self._suspects[-1]) <= self.max_jump_m
            self._suspects = [*self._suspects, position] if agrees else [position]
            if len(self._suspects) < self.relock:
                self.jumps += 1
                return False
        self._suspects = []
        self._anchor = position
        return True

    # ------------------------------------------------------------------ a whole episode
    def run_episode(self, episode, *, joint: int = 0, on_frame=None, reset: bool = True) -> EpisodeTrace:
        """Stream one episode (the adaptation carries over from earlier ones); ``on_frame(out, t)`` sees each frame.

        ``reset=False`` continues the stream instead of starting a new one (the history, the decoder
        and the tracker carry over): with ``repeat``, a person doing the task again and again.
        """
        from taskgraph.algorithms import progress

        if not hasattr(episode, "positions") or not hasattr(episode, "segments"):
            raise DataError(f"run_episode streams one episode (envs.episode.Episode, e.g. from "
                            f"envs.dataset.load_dataset(...).episodes); got {type(episode).__name__}: call it once "
                            "per episode, or step() each frame")
        joints = episode.positions.shape[1]
        if isinstance(joint, bool) or not isinstance(joint, (int, np.integer)) or not 0 <= joint < joints:
            raise DataError(f"joint must be an index in 0..{joints - 1} (the episode's joints); got {joint!r}")
        if reset:
            self.reset()
        lookup = {self.graph.labels[a]: i for i, a in enumerate(self.graph.actions)}
        unknown = sorted(set(np.unique(episode.labels).tolist()) - set(lookup))
        if unknown:
            raise DataError(f"episode {episode.source or episode.subject}: label(s) {unknown} are not actions of "
                            f"task {self.graph.name!r}")
        outs = []
        for t in range(episode.frames):
            out = self.step(episode.positions[t, joint], bool(episode.valid[t]))
            outs.append(out)
            if on_frame is not None:
                on_frame(out, t)
        truth = np.array([lookup[int(label)] for label in episode.labels], dtype=np.int64)
        true_progress = np.array([progress(self.graph, done) for done in completed_sets(self.graph, episode)])
        return EpisodeTrace(
            truth=truth,
            raw=np.array([o.raw_intention for o in outs]),
            masked=np.array([o.masked_intention for o in outs]),
            filtered=np.array([o.intention for o in outs]),
            progress=np.array([o.progress for o in outs]),
            true_progress=true_progress,
            error_cm2=np.array([np.nan if o.error_cm2 is None else o.error_cm2 for o in outs]),
            ms=np.array([o.ms for o in outs]),
            meta=dict(episode.meta),
            predicted=np.array([o.trajectory is not None for o in outs], dtype=bool),
        )


@dataclass
class _Clock:
    """What :meth:`OnlinePipeline.feed` knows of the sensor's clock."""

    first: float  # the time of frame 0
    last: float  # the newest stamp fed
    before: tuple[float, np.ndarray] | None  # the last reading on the track, to interpolate from
    behind: int = 0  # readings in a row stamped before `last`
    same: int = 0  # readings in a row stamped as `last`
    apart: int = 0  # readings on the track in a row too far from the one before to interpolate
    warned: set = field(default_factory=set)  # the warnings given (once a stream each)

    def warn(self, what: str) -> bool:
        """Whether the warning ``what`` is still to be given in this stream (and note that it is)."""
        first = what not in self.warned
        self.warned.add(what)
        return first


def _stamp(stamp) -> float:
    """A reading's time stamp as a float (seconds); a DataError for anything but one finite real number."""
    try:
        value = None if isinstance(stamp, (bool, np.bool_)) else np.asarray(stamp)
    except (TypeError, ValueError, RuntimeError):
        value = None
    if value is None or value.ndim != 0 or value.dtype.kind not in "iuf" or not np.isfinite(value):
        raise DataError(f"the time stamp must be a finite number of seconds; got {stamp!r:.60}")
    return float(value)


def _frame(position, valid) -> tuple[np.ndarray, bool]:
    """A frame's position as float64 (3,), and whether it has one (``valid``, finite, nothing masked).

    Raises :class:`DataError` for what is not a frame: another shape, not real numbers, a ``valid``
    that is not True or False. A frame without a position may be None.
    """
    if isinstance(valid, (bool, np.bool_)) or (isinstance(valid, (int, np.integer)) and valid in (0, 1)):
        valid = bool(valid)
    else:
        raise DataError(f"valid must be True or False (whether the frame has a position); got {valid!r:.60}")
    if position is None:
        if valid:
            raise DataError("a frame is one wrist position (3,) in metres; got None (a frame without one: "
                            "valid=False)")
        return np.zeros(3), False
    if np.ma.isMaskedArray(position):  # a masked coordinate is no reading
        valid = valid and not np.ma.getmaskarray(position).any()
        position = np.ma.getdata(position)
    try:
        position = np.asarray(position)
    except (TypeError, ValueError, RuntimeError) as exc:  # e.g. a torch tensor that requires grad
        raise DataError(f"a frame is one wrist position (3,) in metres: {exc}") from None
    if position.dtype.kind not in "iuf":
        raise DataError(f"a frame is one wrist position (3,) in metres, real numbers; got {position.dtype} "
                        f"{position.tolist()!r:.60}")
    position = position.astype(np.float64)
    if position.shape != (3,):
        raise DataError(f"a frame is one wrist position (3,) in metres; got shape {position.shape}")
    return position, valid and bool(np.isfinite(position).all())


def completed_sets(graph, episode) -> list[frozenset]:
    """The true set of completed actions at each frame: an action completes when the person
    leaves it, if the graph allows it then (the decoder's rule; off-graph actions never count)."""
    import taskgraph as tg

    done: set[str] = set()
    out: list[frozenset] = []
    for label, a, b in episode.segments():
        out.extend([frozenset(done)] * (b - a))
        name = graph.resolve(label)
        if name in graph.steps and name not in done and name in tg.allowed_next(graph, done):
            done.add(name)
    return out
