r"""Graph-aware intention decoding: an online forward filter over the task's states.

A classifier says, frame by frame, which action the person seems to be doing; the task graph
says which actions are possible given what has been done. :class:`GraphDecoder` combines them
in a hidden Markov model whose hidden state is

.. math:: s_t = (j_t, D_t, c_t), \qquad j_t \in \{0..n-1\},\; D_t \in \mathcal{L},\; c_t \in \{0..K-1\}

where :math:`c_t` is the action performed at frame :math:`t` (a class index in ``graph.actions``
order), :math:`D_t` the set of non-recurring actions *completed* before it and :math:`j_t` the
phase of :math:`c_t` (``phases`` :math:`= n`, see below). :math:`\mathcal{L}` is the set of done
sets that graph-valid executions reach: 124 for ``tasks/card_making.aog``, so 124 x 12 = 1488
(done set, action) pairs and, with the default 8 phases, 11904 states.

When an action counts as completed
----------------------------------
An action is completed when the person *leaves* it (the first frame of the next action). On
leaving :math:`c`, the done set becomes :math:`D' = D \cup \{c\}` when :math:`c` is a
non-recurring action that the graph allows after :math:`D` (equivalently: :math:`D \cup \{c\}
\in \mathcal{L}`); otherwise :math:`D' = D`. So a recurring action, a repeat, or an off-graph
action entered by an escape (say, one whose precondition is missing) does not count: it is
treated as an interruption, the done set stays one the task can reach, and a later in-order
occurrence of the same action counts normally. (The streaming :class:`~taskgraph.ProgressTracker`
counts an off-graph action as done; the two agree on every graph-valid execution.)

Transitions
-----------
An action is a chain of :math:`n` phases: each frame the person stays in the current phase with
probability :math:`\sigma_c` (``stay``) or moves on; moving on from the last phase leaves the
action. The dwell time is then a sum of :math:`n` geometric times, of mean :math:`n/(1-\sigma_c)`
frames (``duration``) and at least :math:`n` frames, so an action that has just started is
unlikely to end (:math:`n = 1` is the plain geometric dwell).

A person leaving :math:`(D, c)` is at the *hand-off* :math:`h = (D', o)`, where :math:`o` is the
recurring action owed when :math:`c` is one of its triggers. The graph allows next :math:`A(h)`
= ``allowed_next(graph, D', last=c)``: the owed recurring action alone, or every allowed
non-recurring action. The next action, entered in its first phase, is drawn as

.. math:: P(a \mid h) = (1 - \varepsilon)\,\frac{[a \in A(h)]}{|A(h)|} + \frac{\varepsilon}{K}

with :math:`\varepsilon` the ``escape`` probability: a move the graph does not allow (any action,
uniformly), so that the filter recovers when the person deviates or the classifier misled it.
With ``escape=0`` no state the graph forbids ever gets probability mass. When :math:`A(h)` is
empty (the task is complete after :math:`c`) the graph's share :math:`1-\varepsilon` of the move
stays in :math:`c`, unless the person does the task again (``repeat``): then leaving a complete
execution's last action is the hand-off :math:`(\emptyset, \text{none})`, the start of the next
execution, and the done set and the progress start again from nothing. The first frame is drawn
from the hand-off :math:`(\emptyset, \text{none})`.

Emissions
---------
The classifier's vector ``probs`` over ``graph.actions`` is read as a scaled likelihood
(:math:`p(x \mid a) \propto p(a \mid x) / \pi_a`), tempered by an exponent :math:`\beta`:

.. math:: e_a = \Bigl(\frac{p_a / \sum_b p_b + \text{floor}}{\pi_a}\Bigr)^{\beta}

with :math:`\pi` the class prior the classifier was trained with (``prior``; uniform by default,
which uses the probabilities as they are) and :math:`\beta` = ``weight`` (default 0.3: a
classifier's frames are not independent, its errors come in runs of whole segments, and at face
value a run of wrong frames would drag the done set along with it). ``floor`` keeps an action that
the classifier rules out entirely (a float32 softmax underflows to 0) from being ruled out for ever.

Filtering is the scaled forward recursion :math:`\alpha_t \propto e_t \odot T(\alpha_{t-1})`,
normalised every frame (the normalisation keeps it in range, so no logarithms are needed).
:math:`T` factors through the hand-offs, so a step is one ``bincount`` over the (done set,
action) pairs, one product over the hand-offs and a few element-wise operations: about 0.1 ms
per frame for the card task with 8 phases (``bench/decoder_speed.py``).

The decision
------------
The decoded intention weighs the current frame more than the recursion does. With
:math:`\pi_t(a) = \sum_{s:\,c_s = a} T(\alpha_{t-1})(s)` the filter's one-step prediction of the
current action (what the graph and the past frames say about frame :math:`t` before seeing it),

.. math:: d_t(a) \propto \pi_t(a)\, e_{t,a}^{\beta_d / \beta}, \qquad
          \hat c_t = \arg\max_a d_t(a)

with :math:`\beta_d` = ``decision_weight`` (default 2). For :math:`\beta_d = \beta` this is the
filtered posterior of the current action itself. A small :math:`\beta` keeps the *state* (done
set, progress) from following runs of wrong frames; a larger :math:`\beta_d` lets the *decision*
follow the classifier at once where the graph allows the move (the prediction still rules out the
actions the graph forbids, which get at most the escape's mass): on real classifier outputs
(``bench/decoder_real.py``) deciding with the posterior itself lags 1-2 frames behind each switch
of the classifier, which costs more per-frame accuracy than the filter saves.

Outputs
-------
Each :meth:`GraphDecoder.step` returns a :class:`DecodeResult`: the raw classifier output, the
*masked* distribution (the hard mask of :func:`~taskgraph.restrict_distribution`: the allowed
next actions plus the current one, renormalised, given a tracker that follows either the masked
argmax itself or the filter, see ``mask``), the filtered posterior over the current action, the
decision distribution :math:`d_t` and its argmax (the decoded intention), the expected progress,
and the done set of the most probable (done set, action) pair.

Expected progress is :math:`\sum_s \alpha_t(s)\,\mathrm{progress}(D_s)`, counting only completed
actions (the current one is not done yet); ``progress_with_current`` counts the current action as
done too (:math:`D'` above), which is what a tracker fed with each action at its start reports.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from . import algorithms as alg
from .errors import TaskGraphError
from .model import AndOrGraph
from .tracker import real_array

__all__ = [
    "DEFAULT_PHASES",
    "MAX_STATES",
    "DecodeResult",
    "DecodeTrace",
    "DecoderTables",
    "GraphDecoder",
    "decoder_tables",
    "frame_labels",
    "simulate_classifier",
    "stay_from_durations",
]

#: Below this total evidence, a frame's normalisation divides the states' evidence, not the emission,
#: by the total (slower; 1 / TINY is still finite).
TINY = 1e-300

#: phases x done sets x actions. A step costs about 10 ms per million states on 2 cores (the card task's
#: 11904: 0.12 ms), so the default keeps a frame's decoding within about 20 ms of the 50 ms at 20 Hz.
MAX_STATES = 2_000_000
DEFAULT_PHASES = 8


# ---------------------------------------------------------------------------------------------
# Tables: built once per graph and cached on it
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DecoderTables:
    """The reachable state space of a task and its transition structure, shared by all decoders.

    ``L`` is the number of reachable done sets, ``K = len(graph.actions)`` and ``O = 1 + R``
    hand-off kinds (nothing owed, or one of the ``R`` recurring actions owed).

    Attributes
    ----------
    done_sets : tuple of frozenset, length L
        The reachable done sets, in breadth-first order; ``done_sets[0]`` is the empty set.
    progress : ndarray, shape (L,)
        ``taskgraph.progress`` of each done set.
    next_done : ndarray of int, shape (L, K)
        Index of the done set after leaving action ``c`` from done set ``l``.
    owed : ndarray of int, shape (K,)
        Hand-off kind after leaving each action: 0, or ``1 + j`` when it triggers ``graph.recurring[j]``.
    allowed : ndarray of bool, shape (O, L, K)
        ``allowed_next`` at each hand-off.
    handoff : ndarray of int, shape (L * K,)
        Flat hand-off index ``owed[c] * L + next_done[l, c]`` of each flat state ``l * K + c``.
    """

    done_sets: tuple[frozenset[str], ...]
    progress: np.ndarray
    next_done: np.ndarray
    owed: np.ndarray
    allowed: np.ndarray
    handoff: np.ndarray

    @property
    def n_states(self) -> int:
        return self.next_done.size


def _build_tables(graph: AndOrGraph, max_states: int) -> DecoderTables:
    k = len(graph.actions)
    steps = set(graph.steps)
    # Breadth-first over done sets with the graph's own allowed_next (public semantics only).
    done_sets: list[frozenset[str]] = [frozenset()]
    index: dict[frozenset[str], int] = {frozenset(): 0}
    allowed_after: list[list[str]] = []
    head = 0
    while head < len(done_sets):
        done = done_sets[head]
        nxt = alg.allowed_next(graph, done)
        allowed_after.append(nxt)
        for a in nxt:
            grown = done | {a}
            if grown not in index:
                index[grown] = len(done_sets)
                done_sets.append(grown)
                if len(done_sets) * k > max_states:
                    raise TaskGraphError(
                        f"task {graph.name!r} has at least {len(done_sets)} reachable done sets: the decoder's "
                        f"state space would exceed {max_states} states; group independent actions into fewer "
                        f"(or give GraphDecoder a larger max_states)"
                    )
        head += 1
    n = len(done_sets)
    recurring = list(graph.recurring)
    owed = np.array(
        [1 + recurring.index(graph.recur_after[a]) if a in graph.recur_after else 0 for a in graph.actions],
        dtype=np.intp,
    )
    next_done = np.empty((n, k), dtype=np.intp)
    for l, done in enumerate(done_sets):
        ok = set(allowed_after[l])
        for c, a in enumerate(graph.actions):
            next_done[l, c] = index[done | {a}] if (a in steps and a in ok) else l
    allowed = np.zeros((1 + len(recurring), n, k), dtype=bool)
    for l in range(n):
        for a in allowed_after[l]:
            allowed[0, l, graph.index[a]] = True
    for j, r in enumerate(recurring):
        allowed[1 + j, :, graph.index[r]] = True  # a trigger was just left: its recurring action alone
    handoff = (owed[None, :] * n + next_done).ravel()
    progress = alg.progress_of(graph, done_sets)
    for arr in (progress, next_done, owed, allowed, handoff):
        arr.setflags(write=False)
    return DecoderTables(tuple(done_sets), progress, next_done, owed, allowed, handoff)


def decoder_tables(graph: AndOrGraph, max_states: int = MAX_STATES) -> DecoderTables:
    """The :class:`DecoderTables` of ``graph``, built on first use and cached on the graph object.

    Raises :class:`TaskGraphError` when the number of (done set, action) pairs exceeds
    ``max_states`` (cached tables are checked too).
    """
    cached = graph.__dict__.get("_decoder_tables")
    if cached is None:
        cached = graph.__dict__["_decoder_tables"] = _build_tables(graph, max_states)
    elif cached.n_states > max_states:
        raise TaskGraphError(f"task {graph.name!r} has {cached.n_states} (done set, action) pairs, more than "
                             f"max_states={max_states}")
    return cached


def _number(value, name: str, *, low: float, high: float = np.inf, strict_low: bool = False, what: str) -> float:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    ok = ok and np.isfinite(value) and (value > low if strict_low else value >= low) and value < high
    if not ok:
        raise TaskGraphError(f"{name} must be {what}; got {value!r}")
    return float(value)


def _count(value, name: str, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise TaskGraphError(f"{name} must be {what}; got {value!r}")
    return int(value)


def stay_from_durations(mean_frames, phases: int = 1) -> np.ndarray | float:
    r"""Per-phase stay probability :math:`\sigma = 1 - n/d` for a mean dwell of ``d`` frames in ``n`` phases.

    Each of the ``n`` phases lasts a geometric time of mean :math:`1/(1-\sigma) = d/n` frames.
    ``mean_frames`` is a number or an array (e.g. one mean per action); every mean must exceed ``n``.
    """
    n = _count(phases, "phases", "a whole number >= 1")
    d = np.asarray(mean_frames, dtype=np.float64)
    if not np.all(np.isfinite(d)) or np.any(d <= n):
        raise TaskGraphError(f"mean action durations must be finite numbers of frames > {n}; got {mean_frames!r}")
    out = 1.0 - n / d
    return float(out) if out.ndim == 0 else out


# ---------------------------------------------------------------------------------------------
# The decoder
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DecodeResult:
    """What :meth:`GraphDecoder.step` knows after one frame. Vectors are over ``graph.actions`` (K,).

    Attributes
    ----------
    intention : int
        Decoded intention: argmax of ``decision`` (a class index).
    action : str
        Its name.
    posterior : ndarray, shape (K,)
        Filtered marginal posterior of the current action; sums to 1.
    progress : float
        Expected progress of the completed actions (the current one excluded), in [0, 1].
    masked : ndarray, shape (K,)
        Hard-masked classifier output (allowed next or current action, renormalised).
    raw : ndarray, shape (K,)
        The classifier output, normalised to sum to 1.
    masked_intention, raw_intention : int
        Argmax of ``masked`` and of ``raw``.
    progress_with_current : float
        Expected progress counting the current action as done, in [0, 1].
    done : frozenset of str
        Completed actions of the most probable state.
    decision : ndarray, shape (K,)
        The decision distribution :math:`d_t` (sums to 1): the filter's one-step prediction times
        the emissions raised to ``decision_weight``; equal to ``posterior`` when
        ``decision_weight == weight``.
    """

    intention: int
    action: str
    posterior: np.ndarray
    progress: float
    masked: np.ndarray
    raw: np.ndarray
    masked_intention: int
    raw_intention: int
    progress_with_current: float
    done: frozenset[str]
    decision: np.ndarray


@dataclass(frozen=True)
class DecodeTrace:
    """Per-frame outputs of :meth:`GraphDecoder.decode` over T frames."""

    raw: np.ndarray  # (T,) argmax of the classifier output
    masked: np.ndarray  # (T,) argmax of the hard-masked output
    filtered: np.ndarray  # (T,) decoded intention, argmax of the decision distribution
    posterior: np.ndarray  # (T, K) filtered posterior of the current action
    progress: np.ndarray  # (T,)
    progress_with_current: np.ndarray  # (T,)


def _vector(value, k: int, what: str, *, low: float, high: float, closed_high: bool = False) -> np.ndarray:
    """A scalar or a (K,) vector of numbers in [low, high) (or [low, high]), as a float64 (K,) array."""
    arr = real_array(value)
    if arr is None:
        raise TaskGraphError(f"{what} must be a number or a vector of {k} numbers; got {value!r:.80}")
    if arr.ndim == 0:
        arr = np.full(k, float(arr))
    if arr.shape != (k,):
        raise TaskGraphError(f"{what} must be a number or a vector of shape ({k},); got shape {arr.shape}")
    top_ok = arr <= high if closed_high else arr < high
    if not np.all(np.isfinite(arr)) or np.any(arr < low) or not np.all(top_ok):
        bracket = "]" if closed_high else ")"
        raise TaskGraphError(f"{what} must be in [{low:g}, {high:g}{bracket}; got {value!r}")
    return arr


class GraphDecoder:
    r"""Online forward filter of the person's current action and done set, constrained by a task graph.

    See the module docstring for the model (states, when an action counts as completed,
    transitions, emissions, outputs).

    Parameters
    ----------
    graph : AndOrGraph
        The task. Its tables (reachable done sets, transitions) are built once and cached on it.
    escape : float in [0, 1); default 1e-5
        Probability that a move is drawn uniformly over all K actions instead of the allowed next
        ones. 0 means the decoder can never decode a forbidden action.
    duration : float or array, shape (K,); default 33
        Mean duration of each action in frames (> ``phases``). 33 frames (1.7 s at 20 Hz) is near
        the median clip of the public Kinect recordings (34 frames). Per-action means measured on
        the demonstrations (e.g. 135 frames for ``cut_baymax``, 24 for ``bring_back``) fit the
        person who recorded them; on a new person, whose pace may differ by half, they decoded no
        better than 33 (``bench/decoder_real.py``).
    stay : None, float in [0, 1) or array, shape (K,)
        Per-frame probability of staying in the current phase, instead of ``duration``
        (``stay = 1 - phases / duration``); give one of the two.
    phases : int >= 1
        Phases per action: the dwell time is a sum of ``phases`` geometric times (an Erlang-like
        law), so an action that has just started is unlikely to end. 1 gives a plain geometric
        dwell; each phase multiplies the state space and the cost of a step.
    weight : float > 0
        Exponent :math:`\beta` of the emissions in the recursion. Below 1 it tempers a classifier
        whose frames are not independent (its errors come in runs), so that a run of wrong frames
        does not drag the done set along; 1 takes the probabilities at face value.
    decision_weight : float > 0 or None
        Exponent :math:`\beta_d` of the emissions in the decision (see the module docstring):
        the decoded intention is the argmax of the one-step prediction of the action times
        ``((probs + floor) / prior) ** decision_weight``. ``None`` uses ``weight``: the argmax of
        the filtered posterior (the behaviour before 2 was the default).
    prior : None or array, shape (K,)
        Class prior of the classifier's training data; the emissions are ``probs / prior``.
        ``None`` uses the probabilities as they are (a uniform prior).
    floor : float >= 0
        Added to the normalised probabilities before the prior division.
    mask : "own" or "filter"
        What drives the hard mask of :attr:`DecodeResult.masked`: ``"own"``, a tracker of its own
        that follows the masked argmax (a baseline that needs no filter) and observes a new action
        once the masked argmax has named it for ``confirm`` informative frames in a row (a frame
        whose largest masked probability is tied, such as a uniform one, is skipped; with ``repeat``
        it starts again, and comes back, with the filter's :attr:`executions`: a tracker of its own
        that missed an action would otherwise never see the task complete); ``"filter"``, the
        filter's most probable state at the previous frame.
    confirm : int >= 1
        Frames of agreement before the ``"own"`` mask's tracker takes a new action.
    repeat : bool
        Whether the person starts the task again once it is complete (a stream of executions with
        no reset between them, as at a workstation where the task is done over and over): leaving
        the last action of a complete execution starts a new one from nothing done. Off (default),
        the task ends there: only an escape leaves its last action, and the done set stays
        complete, so a second execution would be decoded against a finished task.
    max_states : int
        Refuse more states (phases x reachable done sets x actions) than this (default
        :data:`MAX_STATES`, 2 million: a step costs about 10 ms per million states on 2 cores).

    Attributes
    ----------
    executions : int
        With ``repeat``: how many times the most probable state has gone from the last action of a
        complete execution to the start of a new one since :meth:`reset`, less the times it went
        back (the filter revised a start it had taken too early).

    Notes
    -----
    Per frame: O(n L K) for the L reachable done sets. When a frame's evidence is zero on every
    state with mass (with ``floor=0``, or a ``weight`` so large that the floor's power underflows), the
    frame's evidence is ignored and
    :attr:`skipped` counts it.
    """

    def __init__(self, graph: AndOrGraph, *, escape: float = 1e-5, duration=None, stay=None,
                 phases: int = DEFAULT_PHASES,
                 weight: float = 0.3, decision_weight: float | None = 2.0, prior=None, floor: float = 1e-6,
                 mask: str = "own", confirm: int = 5, repeat: bool = False, max_states: int = MAX_STATES):
        if not isinstance(graph, AndOrGraph):
            raise TaskGraphError(f"GraphDecoder needs a task graph (taskgraph.load('task.aog')); got {graph!r:.60}")
        self.graph = graph
        k = self.num_actions = len(graph.actions)
        self.escape = _number(escape, "escape", low=0.0, high=1.0, what="a probability in [0, 1)")
        self.floor = _number(floor, "floor", low=0.0, what="a finite number >= 0")
        self.weight = _number(weight, "weight (the exponent of the emissions)", low=0.0, strict_low=True,
                              what="a finite number > 0")
        if decision_weight is None:
            decision_weight = self.weight
        self.decision_weight = _number(decision_weight, "decision_weight (the exponent of the emissions in the "
                                       "decision)", low=0.0, strict_low=True, what="a finite number > 0 or None")
        self.phases = _count(phases, "phases", "a whole number >= 1")
        self.confirm = _count(confirm, "confirm", "a whole number of frames >= 1")
        if mask not in ("own", "filter"):
            raise TaskGraphError(f"mask must be 'own' or 'filter'; got {mask!r}")
        self.mask = mask
        if not isinstance(repeat, (bool, np.bool_)):
            raise TaskGraphError(f"repeat must be True or False; got {repeat!r}")
        self.repeat = bool(repeat)
        if stay is not None and duration is not None:
            raise TaskGraphError("give either stay or duration, not both (stay = 1 - phases / duration)")
        if stay is None:
            durations = _vector(33.0 if duration is None else duration, k, "duration", low=0.0, high=np.inf)
            if np.any(durations <= self.phases):
                raise TaskGraphError(
                    f"duration must exceed phases={self.phases} frames for every action; got {duration!r}"
                )
            stay = stay_from_durations(durations, self.phases)
        self.stay = _vector(stay, k, "stay", low=0.0, high=1.0)
        if prior is None:
            self.prior = np.full(k, 1.0 / k)
        else:
            self.prior = _vector(prior, k, "prior", low=0.0, high=1.0, closed_high=True)
            if np.any(self.prior <= 0.0):
                raise TaskGraphError(f"prior must be positive for every action; got {prior!r}")
        self._inv_prior = self.prior.min() / self.prior  # 1 / prior up to a constant (it cancels), never inf
        self.tables = t = decoder_tables(graph, max_states)
        if self.phases * t.n_states > max_states:
            raise TaskGraphError(
                f"task {graph.name!r}: the decoder would have {self.phases * t.n_states} states ({self.phases} phases "
                f"x {len(t.done_sets)} reachable done sets x {k} actions), more than max_states={max_states}: a "
                f"frame would take about {self.phases * t.n_states / 1e5:.0f} ms. Use fewer phases (at most "
                f"{max_states // t.n_states}), or group independent actions into fewer"
            )
        n_done = len(t.done_sets)
        n_allowed = t.allowed.sum(axis=2)  # (O, L)
        empty = n_allowed == 0  # (O, L): nothing allowed after the hand-off (task complete)
        # move[o, l, a] = P(next action a | hand-off (l, o)): graph share plus uniform escape.
        graph_share = np.divide(t.allowed, np.maximum(n_allowed, 1)[..., None])  # (O, L, K)
        self._move = (1.0 - self.escape) * graph_share + self.escape / k  # (O, L, K)
        self._advance = 1.0 - self.stay  # (K,): leave the phase (the action, from the last phase)
        state_empty = empty.ravel()[t.handoff].reshape(n_done, k)  # (L, K)
        self._completes = state_empty.ravel()  # (L*K,): leaving this state completes the task
        if self.repeat:  # leaving a complete execution is the start of the next: hand-off 0, (empty set, none)
            self._handoff = np.where(self._completes, 0, t.handoff)
            self._stay_back = np.zeros((n_done, k))
        else:  # the graph's share of a move that has nowhere to go stays in the last phase
            self._handoff = t.handoff
            self._stay_back = self._advance[None, :] * (1.0 - self.escape) * state_empty  # (L, K)
        self._n_handoffs = t.allowed.shape[0] * n_done
        self._initial = np.zeros((self.phases, n_done, k))  # (n, L, K)
        self._initial[0, 0] = self._move[0, 0]  # hand-off (empty set, nothing owed), first phase
        self._progress_next = t.progress[t.next_done]  # (L, K): progress counting the current action
        # Tables of the frame's hot path, which runs beside the adaptor's memory traffic with cold
        # caches, where each numpy call costs tens of microseconds: as few calls as possible.
        self._advance_full = np.broadcast_to(self._advance, (self.phases, n_done, k)).copy()  # (n, L, K)
        self._stay_full = np.broadcast_to(self.stay, (self.phases, n_done, k)).copy()  # (n, L, K)
        self._stay_full[-1] += self._stay_back  # the last phase also keeps what cannot leave
        self._move_by_set = np.ascontiguousarray(self._move.transpose(1, 0, 2))  # (L, O, K) for one matmul
        self._progress_tables = np.stack([np.broadcast_to(t.progress[:, None], (n_done, k)).ravel(),
                                          self._progress_next.ravel()], axis=1)  # (L*K, 2)
        self._allow_cache: dict = {}  # mask state -> allowed (K,) as 0/1 floats
        self.reset()

    @property
    def n_states(self) -> int:
        """Number of hidden states: phases x done sets x actions."""
        return self.phases * self.tables.n_states

    def reset(self) -> None:
        """Forget the stream: the next frame is the first of a new execution."""
        self._alpha: np.ndarray | None = None  # (n, L, K) filtered posterior of the last frame
        self._best: tuple[int, int] | None = None  # (done-set index, action) of the most probable state
        self._masked_state: tuple[int, int] | None = None  # (done-set index, current action) of the mask
        self._masked_left: tuple[int, int] | None = None  # its state in the execution before (repeat)
        self._masked_candidate, self._masked_votes = -1, 0  # a new masked argmax, and for how many frames
        self.frames = 0
        self.skipped = 0
        self.executions = 0

    @property
    def state_posterior(self) -> np.ndarray | None:
        """Filtered posterior over (done set, action), shape (L, K), phases summed; None before a frame.

        Rows follow ``tables.done_sets``.
        """
        return None if self._alpha is None else self._alpha.sum(axis=0)

    def _check(self, probs) -> np.ndarray:
        k = self.num_actions
        p = real_array(probs)
        if p is None:
            raise TaskGraphError(f"probabilities must be a numeric vector of shape ({k},); got {probs!r:.80}")
        if p.shape != (k,):
            raise TaskGraphError(
                f"probabilities must have shape ({k},), one per action of task {self.graph.name!r} in label "
                f"order; got shape {p.shape}"
            )
        low, top = p.min(), p.max()  # NaN in p makes both NaN
        if not (low >= 0.0 and 0.0 < top < np.inf):
            if not np.all(np.isfinite(p)):
                raise TaskGraphError(f"probabilities must be finite; got NaN or inf at frame {self.frames}: {p}")
            if low < 0.0:
                raise TaskGraphError(f"probabilities must be non-negative; got {low:g} at frame {self.frames}")
            raise TaskGraphError(f"probabilities must not all be zero (frame {self.frames})")
        p /= top  # first: a sum of huge values would overflow (p is real_array's own copy)
        p /= p.sum()
        return p

    def _predict(self, alpha: np.ndarray) -> np.ndarray:
        """One transition :math:`T(\\alpha)`: (n, L, K) -> (n, L, K), summing to 1 when alpha does."""
        n_done = alpha.shape[1]
        moving = alpha * self._advance_full  # (n, L, K): leaving each phase
        leaving = np.bincount(self._handoff, weights=moving[-1].ravel(),  # only the last phase leaves the action
                              minlength=self._n_handoffs)  # (O*L,) mass arriving at each hand-off
        pred = alpha * self._stay_full  # (n, L, K); the last phase keeps what has nowhere to go
        pred[1:] += moving[:-1]  # next phase of the same action
        # first phase of the next action: pred[0, l, k] += sum_o leaving[o, l] * move[o, l, k]
        pred[0] += np.matmul(leaving.reshape(-1, 1, n_done).T, self._move_by_set)[:, 0]
        return pred

    def _allowed_after(self, state: tuple[int, int] | None) -> np.ndarray:
        """Boolean (K,): allowed next after the state ``(done-set index, current action)``, or current."""
        t = self.tables
        if state is None:
            return t.allowed[0, 0].copy()
        l, c = state
        h = self._handoff[l * self.num_actions + c]  # flat hand-off (kind, done set) after leaving c
        allow = t.allowed.reshape(-1, self.num_actions)[h].copy()
        allow[c] = True  # the action being performed stays possible
        return allow

    def _masked(self, p: np.ndarray) -> tuple[np.ndarray, int]:
        """The hard mask of ``restrict_distribution`` (``keep`` = the current action) and its argmax."""
        state = self._best if self.mask == "filter" else self._masked_state
        allow = self._allow_cache.get(state)
        if allow is None:
            allow = self._allow_cache[state] = self._allowed_after(state).astype(np.float64)
        inside = p * allow
        total = inside.sum()
        masked = inside / total if total > 0 else allow / allow.sum()
        m = int(masked.argmax())
        # A frame whose largest masked probability is shared (e.g. the uniform output a pipeline
        # gives before its history window fills) names no action: it neither votes nor breaks a run.
        values = masked.tolist()
        informative = values.count(values[m]) == 1
        if self.mask == "own" and informative:
            current = None if state is None else state[1]
            if m == current:
                self._masked_votes = 0
            else:
                self._masked_votes = self._masked_votes + 1 if m == self._masked_candidate else 1
                self._masked_candidate = m
                if self._masked_votes >= self.confirm:  # the mask's tracker observes the new action
                    done = 0 if state is None else self._done_after(state)
                    self._masked_state = (done, m)
                    self._masked_votes = 0
        return masked, m

    def _count_executions(self, before: int, now: int) -> None:
        """Follow the most probable state (flat indices) across the hand-off between executions, both ways."""
        k = self.num_actions
        if now == before:
            return
        if now < k and self._completes[before]:  # from a last action to a new start
            self.executions += 1
            self._masked_left, self._masked_state = self._masked_state, None  # the own mask starts again too
            self._masked_votes = 0
        elif (before < k and self._completes[now] and self.executions
              and now // k != self._done_after(divmod(before, k))):  # not a move of this execution: a revision
            self.executions -= 1  # from a start back to a last action
            self._masked_state, self._masked_votes = self._masked_left, 0

    def _done_after(self, state: tuple[int, int]) -> int:
        """Index of the done set after leaving ``state`` = (done-set index, action): empty again when
        ``repeat`` and the execution is complete."""
        l, c = state
        return int(self._handoff[l * self.num_actions + c] % len(self.tables.done_sets))

    def step(self, probs) -> DecodeResult:
        """Consume one frame's classifier output (K,) and return the decoded state.

        Raises :class:`TaskGraphError` for a vector of the wrong shape, with NaN/inf, negative
        entries or an all-zero sum.
        """
        p = self._check(probs)
        masked, masked_intention = self._masked(p)  # before the update: the mask knows only past frames
        likelihood = (p + self.floor) * self._inv_prior  # (K,) scaled likelihood, before tempering
        # its scale cancels: largest entry 1, so that no power of it overflows (a 1e-200 prior) or
        # underflows everywhere (a flat frame ** a large weight)
        likelihood /= likelihood.max()
        emission = likelihood if self.weight == 1.0 else likelihood**self.weight
        pred = self._initial if self._alpha is None else self._predict(self._alpha)  # (n, L, K)
        predicted = pred.reshape(-1, self.num_actions).sum(axis=0)  # (K,) one-step prediction of the action
        evidence = predicted * emission  # (K,) the new posterior of each action, before normalising
        total = evidence.sum()  # = (pred * emission).sum(), without the (n, L, K) sum
        if total > TINY:
            alpha = pred * (emission / total)  # (n, L, K); emission <= 1, so emission / total is finite
        elif total > 0.0:  # tiny: emission / total could overflow (0 * inf is NaN for good), and
            # pred * emission could underflow to all zeros: each state's share of its action's prediction, times
            # that action's posterior (the same in exact arithmetic, and every factor is at most 1)
            share = np.divide(pred, predicted, out=np.zeros_like(pred), where=predicted > 0.0)  # (n, L, K)
            alpha = share * (evidence / total)
        else:  # no state explains the frame: keep the prediction
            self.skipped += 1
            total = predicted.sum()
            evidence, alpha = predicted, pred / total
        self._alpha = alpha
        self.frames += 1
        joint = alpha.sum(axis=0) if self.phases > 1 else alpha[0]  # (L, K)
        posterior = evidence / total  # (K,) = joint.sum(axis=0)
        decision = self._decision(predicted, likelihood, posterior)
        intention = int(decision.argmax())
        best = int(joint.argmax())
        if self.repeat and self._best is not None:
            self._count_executions(self._best[0] * self.num_actions + self._best[1], best)
        self._best = divmod(best, self.num_actions)
        progress, with_current = (min(max(v, 0.0), 1.0) for v in (joint.ravel() @ self._progress_tables).tolist())
        return DecodeResult(
            intention=intention,
            action=self.graph.actions[intention],
            posterior=posterior,
            progress=progress,
            masked=masked,
            raw=p,
            masked_intention=masked_intention,
            raw_intention=int(p.argmax()),
            progress_with_current=with_current,
            done=self.tables.done_sets[self._best[0]],
            decision=decision,
        )

    def _decision(self, predicted: np.ndarray, likelihood: np.ndarray, posterior: np.ndarray) -> np.ndarray:
        """The decision distribution (K,): ``predicted``, the one-step prediction of the action before this
        frame, times ``likelihood ** decision_weight``."""
        if self.decision_weight == self.weight:
            return posterior
        decision = predicted * likelihood**self.decision_weight  # likelihood's largest entry is 1 (see step)
        total = decision.sum()
        if not (total > 0.0 and np.isfinite(total)):  # nothing predicted has any evidence: the posterior decides
            return posterior
        return decision / total

    def decode(self, probs_seq, *, reset: bool = True) -> DecodeTrace:
        """Run :meth:`step` over a (T, K) sequence (from a fresh stream unless ``reset=False``)."""
        seq = real_array(probs_seq)
        if seq is None:
            raise TaskGraphError(f"a probability sequence must be (T, {self.num_actions}) numbers; got "
                                 f"{probs_seq!r:.60}")
        if seq.ndim != 2 or seq.shape[1] != self.num_actions:
            raise TaskGraphError(f"a probability sequence must have shape (T, {self.num_actions}); got {seq.shape}")
        if reset:
            self.reset()
        n = len(seq)
        raw, masked, filtered = (np.empty(n, dtype=np.intp) for _ in range(3))
        posterior = np.empty((n, self.num_actions))
        progress, with_current = np.empty(n), np.empty(n)
        for i, p in enumerate(seq):
            r = self.step(p)
            raw[i], masked[i], filtered[i] = r.raw_intention, r.masked_intention, r.intention
            posterior[i], progress[i], with_current[i] = r.posterior, r.progress, r.progress_with_current
        return DecodeTrace(raw, masked, filtered, posterior, progress, with_current)


# ---------------------------------------------------------------------------------------------
# Simulation: noisy classifier outputs for an execution, for tests and benchmarks
# ---------------------------------------------------------------------------------------------
def frame_labels(graph: AndOrGraph, execution: Sequence[str | int], durations) -> np.ndarray:
    """Per-frame class indices of ``execution`` (action names or labels), each lasting its duration.

    ``durations`` is one int for every action, a mapping action (name or label) -> frames, or a
    sequence with one int per step of the execution. Every duration must be >= 1.
    """
    names = [graph.resolve(a) for a in execution]
    if isinstance(durations, Mapping):
        by_name = {graph.resolve(a): v for a, v in durations.items()}
        missing = [a for a in dict.fromkeys(names) if a not in by_name]
        if missing:
            raise TaskGraphError(f"durations give no number of frames for: {', '.join(missing)}")
        lengths = [by_name[a] for a in names]
    elif np.ndim(durations) == 0:
        lengths = [durations] * len(names)
    else:
        lengths = list(durations)
        if len(lengths) != len(names):
            raise TaskGraphError(
                f"durations must give one length per step of the execution ({len(names)}); got {len(lengths)}"
            )
    out = []
    for name, n in zip(names, lengths):
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise TaskGraphError(f"duration of {name!r} must be a whole number of frames >= 1; got {n!r}")
        out.append(np.full(int(n), graph.index[name], dtype=np.intp))
    return np.concatenate(out) if out else np.empty(0, dtype=np.intp)


def simulate_classifier(
    graph: AndOrGraph,
    labels,
    rng: np.random.Generator | int | None = None,
    *,
    accuracy: float = 0.75,
    burst: float = 4.0,
    lag: int = 2,
    margin: float = 3.0,
    noise: float = 1.0,
    confusion=None,
) -> np.ndarray:
    r"""Noisy per-frame classifier outputs (T, K) for true per-frame class indices ``labels`` (T,).

    A confusion-style model with temporally correlated errors, roughly what a windowed classifier
    does:

    - In the first ``lag`` frames of each action but the first, the classifier still sees the
      previous action (its history window has not caught up).
    - Elsewhere a two-state Markov chain switches between *right* and *wrong* runs: wrong runs
      last ``burst`` frames on average and take a fraction ``1 - accuracy`` of the frames. A wrong
      run believes one action drawn from row ``y`` of ``confusion`` (K, K) (default: uniform over
      the other actions), redrawn when the true action changes.
    - The output is ``softmax(noise * N(0, I) + margin * onehot(believed))``.

    The realised argmax accuracy is lower than ``accuracy`` (lag frames, noise flips): measure it.
    """
    y = np.asarray(labels)
    k = len(graph.actions)
    if y.ndim != 1 or (y.size and (y.dtype.kind not in "iu" or y.min() < 0 or y.max() >= k)):
        raise TaskGraphError(f"labels must be a (T,) vector of class indices in [0, {k}); got {labels!r}")
    if not 0.0 < accuracy <= 1.0:
        raise TaskGraphError(f"accuracy must be in (0, 1]; got {accuracy!r}")
    if not burst >= 1.0:
        raise TaskGraphError(f"burst (mean length of a run of errors, in frames) must be >= 1; got {burst!r}")
    if isinstance(lag, bool) or int(lag) != lag or lag < 0:
        raise TaskGraphError(f"lag must be a whole number of frames >= 0; got {lag!r}")
    if confusion is None:
        conf = (np.ones((k, k)) - np.eye(k)) / max(k - 1, 1)
    else:
        conf = np.array(confusion, dtype=np.float64)
        ok = conf.shape == (k, k) and np.all(np.isfinite(conf)) and np.all(conf >= 0)
        if ok:
            np.fill_diagonal(conf, 0.0)
            ok = bool(np.all(conf.sum(axis=1) > 0))
        if not ok:
            raise TaskGraphError(
                f"confusion must be a non-negative ({k}, {k}) matrix with mass off the diagonal in every row"
            )
        conf /= conf.sum(axis=1, keepdims=True)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    error_rate = 1.0 - accuracy
    leave_wrong = 1.0 / burst  # P(wrong -> right); P(right -> wrong) keeps the stationary error rate
    enter_wrong = min(1.0, error_rate * leave_wrong / accuracy) if k > 1 else 0.0  # 1 action: nothing to mistake
    believed = np.empty(len(y), dtype=np.intp)
    wrong, wrong_as, start = False, -1, 0
    for t, label in enumerate(y):
        if t > 0 and label != y[t - 1]:
            start, wrong_as = t, -1  # a new action starts
        if start > 0 and t - start < lag:
            believed[t] = y[start - 1]  # still seeing the previous action
        else:
            wrong = rng.random() < (1.0 - leave_wrong if wrong else enter_wrong)
            if wrong and wrong_as < 0:
                wrong_as = int(rng.choice(k, p=conf[label]))
            if not wrong:
                wrong_as = -1
            believed[t] = wrong_as if wrong else label
    logits = noise * rng.standard_normal((len(y), k))  # (T, K)
    logits[np.arange(len(y)), believed] += margin
    logits -= logits.max(axis=1, keepdims=True)  # log-sum-exp shift: exp cannot overflow
    probs = np.exp(logits)
    return probs / probs.sum(axis=1, keepdims=True)

