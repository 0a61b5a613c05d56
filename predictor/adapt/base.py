"""The adaptor interface shared by NRLS-PAA and its baselines, and the network Jacobian they use.

An adaptor owns a private copy of a trained predictor and changes some of its weights online:

* :meth:`Adaptor.predict` ``(history) -> PredictorOutput`` with the current weights;
* :meth:`Adaptor.update` ``(history_window, observed_future_k) -> bool``: the window whose
  prediction was made k frames ago and the k positions observed since then (metres); returns
  False when the update was skipped because it would have produced a non-finite value, or because
  a position lies more than :data:`MAX_REACH_M` from the origin on an axis (a glitch, or a stream in cm);
* :meth:`Adaptor.reset` restores the trained weights (and the adaptor's state);
* :meth:`Adaptor.state` / :meth:`Adaptor.resume`: where a stream left the adaptor (its weights,
  NRLS-PAA's P, Adam's moments), to carry on from there in a later session;
* :attr:`Adaptor.skipped` counts skipped updates, :attr:`Adaptor.updates` accepted ones.

Errors are measured in centimetres (``output_scale = 100`` times the model's metres): the paper
adapted on the public dataset, whose positions are in cm, and its ``r = 0.95`` (the variance of
the approximation error) only has its meaning in that unit.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from ..errors import PredictorError, ShapeError, load_model_pair_hint

__all__ = [
    "ADAPTORS",
    "CM_PER_M",
    "MAX_REACH_M",
    "Adaptor",
    "AdaptorError",
    "AdaptorState",
    "NoAdaptor",
    "StateLayoutError",
    "TrajectoryJacobian",
    "make_adaptor",
    "out_of_reach",
    "trajectory_parameters",
]

CM_PER_M = 100.0


class AdaptorError(PredictorError, ValueError):
    """An adaptor was configured with an invalid value (unknown parameter pattern, block mode, ...)."""


class StateLayoutError(AdaptorError):
    """A state left by another method, weights or covariance blocks than the adaptor asked to resume it."""


@dataclasses.dataclass
class AdaptorState:
    """Where a stream left an adaptor (:meth:`Adaptor.state`), to carry on from there (:meth:`Adaptor.resume`).

    ``layout`` says what it fits (method, weights, covariance blocks); ``weights`` the adapted weights
    as the stream left them; ``tensors`` and ``counters`` the method's own state (NRLS-PAA's P and
    trace, RLS-PAA's P, Adam's moments and step); ``sums`` and ``summed`` the running sums behind
    :meth:`Adaptor.averaged`, so a person's mean weights span all their sessions.
    """

    layout: dict
    weights: dict
    tensors: dict
    counters: dict
    sums: dict
    summed: int


def _check_positive(name: str, value, *, allow_zero: bool = False, upper: float | None = None) -> float:
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    ok = ok and np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    ok = ok and (upper is None or value <= upper)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        if upper is not None:
            bound += f" and <= {upper}"
        raise AdaptorError(f"{name} must be a finite number {bound}; got {value!r}")
    return float(value)


def _model_dtype(model):
    import torch

    for p in model.parameters():
        return p.dtype
    return torch.get_default_dtype()


def as_window(history, mask=None, *, dtype=None):
    """``history`` (T, F) or (1, T, F), ``mask`` (T,) / (1, T) / None -> tensors (1, T, F) and (1, T) or None."""
    import torch

    x = torch.as_tensor(np.asarray(history) if not isinstance(history, torch.Tensor) else history)
    if x.ndim == 2:
        x = x.unsqueeze(0)  # (1, T, F)
    if x.ndim != 3 or x.shape[0] != 1:
        raise ShapeError(f"an adaptation window must be (T, F) or (1, T, F); got {tuple(x.shape)}")
    if dtype is not None:
        x = x.to(dtype)
    m = None
    if mask is not None:
        m = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask).to(torch.bool)
        if m.ndim == 1:
            m = m.unsqueeze(0)  # (1, T)
        if tuple(m.shape) != (1, x.shape[1]):
            raise ShapeError(f"mask must be (T,) = ({x.shape[1]},) matching the window; got {tuple(m.shape)}")
    return x, m


def as_observed(observed, *, dtype=None):
    """Observed future positions (k, 3) metres -> a float tensor (k, 3)."""
    import torch

    y = torch.as_tensor(np.asarray(observed) if not isinstance(observed, torch.Tensor) else observed)
    if y.ndim == 3 and y.shape[0] == 1:
        y = y[0]
    if y.ndim != 2 or y.shape[1] != 3 or y.shape[0] < 1:
        raise ShapeError(f"observed_future_k must be (k, 3) positions in metres with k >= 1; got {tuple(y.shape)}")
    return y.to(dtype) if dtype is not None else y


#: A wrist position (metres) further than this from the sensor on any axis is not a wrist: a
#: tracker's glitch or "no reading" value, or a stream in centimetres. Fitted, one such frame
#: throws the adapted weights far off, so an update that sees one is skipped. (Online, the data's
#: frame is the sensor's. A dataset may be recorded in a frame whose origin is further away, up to
#: envs.validate.MAX_POSITION_M; adapting on it then skips every update, and says so in ``skipped``.)
MAX_REACH_M = 10.0


def out_of_reach(x, y) -> bool:
    """True when the window ``x`` (1, T, F; positions first) or the observed ``y`` (k, 3) holds a
    position beyond :data:`MAX_REACH_M` (NaN is left to the non-finite guards)."""
    xn, yn = x.detach().numpy(), y.detach().numpy()  # batch-1 tensors: numpy's ops cost a fifth of torch's
    return bool(np.abs(xn[..., :3]).max(initial=0.0) > MAX_REACH_M or np.abs(yn).max(initial=0.0) > MAX_REACH_M)


def _window_arrays(x, mask):
    """A batch-1 window (1, T, F) and mask (1, T) or None as NumPy arrays (T, F), (T,) or None."""
    return x[0].numpy(), None if mask is None else mask[0].numpy()


def _call(model, x, mask):
    return model(x) if mask is None else model(x, mask=mask)


def _trajectory(out):
    return out.trajectory if hasattr(out, "trajectory") else out


def trajectory_parameters(model, names: list[str]) -> list[str]:
    """The parameters of ``names`` that the predicted trajectory depends on (one probe pass).

    Adaptation fits the trajectory error, so a weight off its path (the intention head:
    ``classifier.*``, ``pool_*``) would never change. Those are dropped (so ``"*"`` means every
    weight that matters); none left is an :class:`AdaptorError`. A model without a
    ``config`` giving ``n_history`` and ``n_features`` is not probed: ``names`` come back as they are.
    """
    import torch

    cfg = getattr(model, "config", None)
    if not (isinstance(getattr(cfg, "n_history", None), int) and isinstance(getattr(cfg, "n_features", None), int)):
        return list(names)
    params = dict(model.named_parameters())
    probe = {n: params[n].detach().clone().requires_grad_(True) for n in names}
    x = torch.zeros(1, cfg.n_history, cfg.n_features, dtype=_model_dtype(model))
    with torch.enable_grad():
        trajectory = _trajectory(torch.func.functional_call(model, probe, (x,)))
        grads = (torch.autograd.grad(trajectory.sum(), list(probe.values()), allow_unused=True)
                 if trajectory.requires_grad else [None] * len(probe))
    used = [n for n, g in zip(names, grads) if g is not None]
    if not used:
        if getattr(cfg, "mode", None) == "intention":
            raise AdaptorError("an intention-only model (mode 'intention') predicts no trajectory, and adaptation "
                               "fits the trajectory error: nothing of it can be adapted; stream it without "
                               "adaptation (adapt 'none')")
        raise AdaptorError(f"the predicted trajectory does not depend on {', '.join(names)}: adaptation fits "
                           "the trajectory error, so these weights would never change. Choose weights of the "
                           "encoder, the attention or the decoder (the default is 'encoder.weight_hh').")
    return used


class Adaptor:
    """Base class: holds the adapted copy of the model, the counters, and ``predict``.

    Parameters
    ----------
    model : torch.nn.Module
        A trained predictor (``predictor.model.MultiTaskPredictor`` or any module whose forward
        ``(history (B, T, F)[, mask]) -> output`` has an output with ``.trajectory`` (B, H, 3) in metres).
        It is deep-copied (the caller's model is never changed) and put in eval mode
        (``copy_model=False``, for adaptors that never change weights, uses it as it is).
    output_scale : float
        Multiplies positions before errors are formed: 100 measures them in cm (see the module notes).
    intention : {"adapted", "trained"}
        Which weights give the intention probabilities: the adapted ones (the paper: the adapted
        encoder feeds the classifier too) or the trained ones, kept in a frozen copy (one more
        forward pass per prediction). Adaptation fits the trajectory error only; on synthetic new
        people the adapted classifier was a little less accurate (``bench/adapt_quality.py``).
    """

    name = "base"
    is_static = False

    def __init__(self, model, *, output_scale: float = CM_PER_M, copy_model: bool = True,
                 intention: str = "adapted"):
        import torch

        if not isinstance(model, torch.nn.Module):
            raise AdaptorError(f"model must be a torch.nn.Module (a trained predictor); got {type(model).__name__}"
                               f"{load_model_pair_hint(model)}")
        if intention not in INTENTIONS:
            raise AdaptorError(f"intention must be one of {', '.join(INTENTIONS)}; got {intention!r}")
        self.output_scale = _check_positive("output_scale", output_scale)
        self.intention = intention
        # the trained weights, for the intention (an adaptor that changes no weight needs no copy)
        self._trained = copy.deepcopy(model).eval() if intention == "trained" and copy_model else None
        self._trained_mirror = None
        if copy_model:
            self.model = copy.deepcopy(model).eval()
            for p in self.model.parameters():
                p.requires_grad_(False)  # torch.func differentiates explicitly; no autograd graph on the weights
        else:  # used as it is (NoAdaptor): never changed
            self.model = model
        self._shared = not copy_model  # self.model is the caller's (until start_from copies it)
        self._started: set[str] = set()  # weights set by start_from
        self._sums: dict | None = None  # running sums of the adapted weights over the accepted updates
        self._summed = 0  # updates in those sums (this stream's, and those of the state resumed)
        self.dtype = _model_dtype(self.model)
        self._initial = {n: p.detach().clone() for n, p in self.model.named_parameters()}
        self.skipped = 0
        self.updates = 0
        self._mirror = None  # built on first use by predict_window

    # ------------------------------------------------------------------ interface
    def predict(self, history, mask=None):
        """The model's output for one window (T, F) or a batch (B, T, F), with the current weights."""
        import torch

        x = torch.as_tensor(np.asarray(history) if not isinstance(history, torch.Tensor) else history)
        x = x.to(self.dtype)
        single = x.ndim == 2
        if single:
            x = x.unsqueeze(0)  # (1, T, F)
        m = None
        if mask is not None:
            m = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask).to(torch.bool)
            if m.ndim == 1:
                m = m.unsqueeze(0)  # (1, T)
        with torch.no_grad():
            out = _call(self.model, x, m)
            if self._trained is not None and hasattr(out, "probs"):
                out = out._replace(probs=_call(self._trained, x, m).probs)
            return out

    def predict_window(self, history, mask=None) -> tuple[np.ndarray, np.ndarray]:
        """Trajectory (H, 3) metres and intention probabilities (K,) of one window (T, F), as NumPy arrays.

        The per-frame path of online use: for a ``MultiTaskPredictor`` with a dot or general score
        it runs the NumPy mirror of the network (:mod:`predictor.mirror`, about 5x faster than a
        torch call at batch 1), otherwise :meth:`predict`.
        """
        if self._mirror is None:  # an adaptor's Jacobian may hold one already (one weight cache, not two)
            from ..mirror import NumpyMirror, supports

            mirror = getattr(getattr(self, "jacobian", None), "mirror", None)
            self._mirror = mirror or (NumpyMirror(self.model) if supports(self.model) else False)
        if self._mirror:
            x = history.numpy() if hasattr(history, "numpy") else np.asarray(history)
            m = None if mask is None else (mask.numpy() if hasattr(mask, "numpy") else np.asarray(mask))
            if x.ndim != 2 or x.shape[1] != self._mirror.config.n_features or (m is not None and m.shape != x.shape[:1]):
                raise ShapeError(f"predict_window takes one window (T, {self._mirror.config.n_features}) and a mask (T,); "
                                 f"got {x.shape} and {None if m is None else m.shape}")
            trajectory, probs = self._mirror.predict(x, m)
            if self._trained is not None:
                if self._trained_mirror is None:
                    from ..mirror import NumpyMirror

                    self._trained_mirror = NumpyMirror(self._trained)
                probs = self._trained_mirror.predict(x, m)[1]
            return trajectory, probs
        out = self.predict(history, mask)
        return out.trajectory[0].detach().numpy(), out.probs[0].detach().numpy()

    def update(self, history_window, observed_future_k, mask=None) -> bool:
        """Adapt on one window and its first k observed future positions (k, 3) metres.

        Returns False (and counts it in :attr:`skipped`) when the update was skipped because it
        would have produced a non-finite value, or because a position in the window or the observed
        future lies beyond :data:`MAX_REACH_M` (:func:`out_of_reach`); the weights are then unchanged.
        """
        raise NotImplementedError

    def _accepted(self) -> None:
        """Count an accepted update, and add the adapted weights to their running sum (:meth:`averaged`)."""
        import torch

        self.updates += 1
        self._summed += 1
        if self._sums is None:  # name -> (the parameter, its running sum in float64)
            params = dict(self.model.named_parameters())
            self._sums = {n: (params[n], torch.zeros(params[n].shape, dtype=torch.float64))
                          for n in getattr(self, "names", ())}
        for param, total in self._sums.values():
            total += param.detach()

    def averaged(self) -> dict:
        """The weights this adaptor may have changed (:attr:`changed`), each adapted one as its mean over
        the updates accepted since the start (or :meth:`reset`), and those of the state it resumed: a
        person's weights, less tied to the last minutes of the stream than the current ones. Before any
        update, the current weights."""
        params = dict(self.model.named_parameters())
        out = {n: params[n].detach().clone() for n in sorted(self.changed)}
        if self._summed and self._sums is not None:
            for n, (_, total) in self._sums.items():
                out[n] = (total / self._summed).to(params[n].dtype)
        return out

    # ------------------------------------------------------------------ carrying on in a later session
    def _layout(self) -> dict:
        """What a resumed state must have been made with: the method and the adapted weights (and, in
        subclasses, the covariance's layout)."""
        return {"method": self.name, "params": sorted(getattr(self, "names", ())), "n": getattr(self, "n", 0)}

    def _get_state(self) -> tuple[dict, dict]:
        """The method's own state: ``({key: tensor}, {key: number})``, copies the caller may keep
        (subclasses with a state override it)."""
        return {}, {}

    def _state_template(self) -> tuple[dict, dict]:
        """``({key: shape}, {key: number})``: what :meth:`_get_state` gives, without copying P."""
        tensors, counters = self._get_state()
        return {k: tuple(t.shape) for k, t in tensors.items()}, counters

    def _set_state(self, tensors: dict, counters: dict) -> None:
        """Take the method's own state back, copying the tensors (checked by :meth:`resume` against
        :meth:`_get_state`'s)."""

    def state(self) -> AdaptorState:
        """Where the stream has left this adaptor: carried on by :meth:`resume` (a later session of the
        same person), or saved with ``predictor.io.save_adaptation`` (``aog progress --save-adapted``).

        On 10 later episodes of each of four synthetic people, after 5 adapted ones, carrying on this
        way (the last weights and P) gave a lower error than a fresh P from their mean weights (see
        the README). The tensors are copies."""
        params = dict(self.model.named_parameters())
        tensors, counters = self._get_state()
        return AdaptorState(
            layout=self._layout(),
            weights={n: params[n].detach().clone() for n in sorted(self.changed)},
            tensors=tensors, counters=dict(counters),
            sums={n: total.clone() for n, (_, total) in (self._sums or {}).items()}, summed=self._summed)

    def resume(self, state: AdaptorState) -> None:
        """Carry on from ``state`` (:meth:`state`, or ``predictor.io.load_adaptor_state``): its weights,
        the method's own state and the sums behind :meth:`averaged`, as if the earlier stream went on.

        The counters :attr:`updates` and :attr:`skipped` start at 0 (this stream's), and :meth:`reset`
        comes back to the resumed weights with a fresh state. P is taken in this adaptor's precision
        (``dtype``). Raises :class:`StateLayoutError` for a state of another method or layout
        (another ``block`` or ``params``), and :class:`AdaptorError` for one whose weights, tensors
        or counters do not fit; a refused state changes nothing.
        """
        import torch

        if not isinstance(state, AdaptorState):
            raise AdaptorError(f"resume takes an AdaptorState (Adaptor.state(), or predictor.io.load_adaptor_state); "
                               f"got {type(state).__name__}")
        if self.is_static:
            raise AdaptorError(f"{self.name} adapts nothing, so it has no state to carry on from: start it from the "
                               "weights alone (start_from)")
        mine = self._layout()
        if state.layout != mine:
            keys = ["method"] if state.layout.get("method") != mine["method"] else sorted(set(mine) | set(state.layout))
            diff = ", ".join(f"{k} {state.layout.get(k)!r} (this adaptor: {mine.get(k)!r})"
                             for k in keys if state.layout.get(k) != mine.get(k))
            raise StateLayoutError(f"the adaptor state was left by another adaptor, {diff}: a state carries on only "
                                   "with the same method, weights and blocks")
        # everything is checked before anything changes
        missing = sorted(set(self.names) - set(state.weights))
        if missing:
            raise AdaptorError(f"the state lacks the adapted weight(s) {', '.join(missing)}")
        check_start(self.model, state.weights)
        shapes, counters = self._state_template()
        params = dict(self.model.named_parameters())
        given = {**state.tensors, **{f"sum {n}": t for n, t in state.sums.items()}}
        wanted = {**shapes, **({f"sum {n}": tuple(params[n].shape) for n in self.names} if state.sums else {})}
        for key in sorted(set(given) | set(wanted)):
            t, shape = given.get(key), wanted.get(key)
            if t is None or shape is None or not isinstance(t, torch.Tensor) or tuple(t.shape) != shape:
                raise AdaptorError(f"the state's {key!r} does not fit this adaptor (expected {shape}, got "
                                   f"{tuple(t.shape) if isinstance(t, torch.Tensor) else t!r})")
            if not torch.isfinite(t).all():
                raise AdaptorError(f"the state's {key!r} holds NaN or inf")

        def fits(value, like) -> bool:  # a count (an int) where this adaptor has one, else a number; >= 0
            kinds = (int, np.integer) if isinstance(like, (int, np.integer)) else (int, float, np.integer, np.floating)
            return isinstance(value, kinds) and not isinstance(value, bool) and np.isfinite(value) and value >= 0

        if set(state.counters) != set(counters) or not all(fits(v, counters[k]) for k, v in state.counters.items()):
            raise AdaptorError(f"the state's counters {state.counters!r:.80} do not fit this adaptor (expected "
                               f"{', '.join(sorted(counters)) or 'none'}: counts, and numbers >= 0)")
        if isinstance(state.summed, bool) or not isinstance(state.summed, int) or state.summed < 0 or (
                state.summed == 0) != (not state.sums):
            raise AdaptorError(f"the state's count of summed updates must be an integer >= 0, with sums when "
                               f"it is > 0; got {state.summed!r}")
        self._start(state.weights)  # also the start (and fresh state) of reset()
        self._set_state(state.tensors, dict(state.counters))  # P in this adaptor's precision
        params = dict(self.model.named_parameters())  # start_from may have made the model a copy
        if state.sums:
            self._sums = {n: (params[n], t.to(torch.float64).clone()) for n, t in state.sums.items()}
        self._summed = state.summed

    @property
    def changed(self) -> set[str]:
        """Names of the weights this adaptor may have changed: those it adapts, and those :meth:`start_from` set."""
        return set(getattr(self, "names", ())) | self._started

    def start_from(self, weights: dict) -> None:
        """Start from a person's adapted weights (``predictor.io.load_adaptation``) instead of the trained ones.

        ``weights`` ``{name: Tensor}`` are copied into the adapted model, and :meth:`reset` comes back
        to them. With ``intention="trained"`` the intention still comes from the trained weights.
        Raises :class:`AdaptorError` for a name the model lacks, another shape, or a non-finite value.
        """
        check_start(self.model, weights)
        self._start(weights)

    def _start(self, weights: dict) -> None:
        """:meth:`start_from` of weights already checked."""
        if self._shared:  # the caller's model: adapt a copy, and keep the caller's for the trained intention
            trained = self.model
            self.model = copy.deepcopy(trained).eval()
            for p in self.model.parameters():
                p.requires_grad_(False)
            if self.intention == "trained":
                self._trained = trained
            self._shared, self._mirror = False, None
        params = dict(self.model.named_parameters())
        with _no_grad():
            for name, t in weights.items():
                params[name].copy_(t.to(params[name].dtype))
                self._initial[name] = params[name].detach().clone()
        self._started |= set(weights)
        self.reset()  # a fresh start: no update, nor a mean of updates, from before it

    def reset(self) -> None:
        """Restore the starting weights (the trained ones, or :meth:`start_from`'s) and the adaptor's initial
        state; zero the counters."""
        with _no_grad():
            for n, p in self.model.named_parameters():
                p.copy_(self._initial[n])
        self.skipped = 0
        self.updates = 0
        self._sums = None
        self._summed = 0
        self._reset_state()

    def _reset_state(self) -> None:
        pass

    def _adapt_weights(self, params, *, compile: bool = False) -> None:
        """Choose the weights to adapt (the ``params`` patterns, less those off the trajectory's path)
        and build their Jacobian: sets ``names``, ``jacobian`` and ``n``."""
        from .select import select_parameters

        self.names = trajectory_parameters(self.model, select_parameters(self.model, params))
        self.jacobian = TrajectoryJacobian(self.model, self.names, self.output_scale, compile=compile)
        self.n = self.jacobian.n

    def describe(self) -> dict:
        """The settings, as plain data (for result tables and JSON)."""
        return {"method": self.name, "intention": self.intention, **self._start_note()}

    def _start_note(self) -> dict:
        return {"started_from": sorted(self._started)} if self._started else {}

    def _skip(self) -> bool:
        self.skipped += 1
        return False


def check_start(model, weights) -> None:
    """Raise :class:`AdaptorError` unless ``weights`` ``{name: Tensor}`` fit ``model``: names it has, its
    shapes, finite values (what :meth:`Adaptor.start_from` takes)."""
    import torch

    if not isinstance(weights, dict) or not weights:
        raise AdaptorError(f"start_from takes the adapted weights {{name: tensor}} (load_adaptation); got "
                           f"{type(weights).__name__} {weights!r:.60}")
    params = dict(model.named_parameters())
    for name, t in weights.items():
        p = params.get(name)
        if p is None:
            raise AdaptorError(f"the adapted weights hold {name!r}, which this model lacks (its weights: "
                               f"{', '.join(params)}): they were adapted from another kind of model")
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != tuple(p.shape):
            found = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
            raise AdaptorError(f"the adapted weight {name!r} must have this model's shape {tuple(p.shape)}; "
                               f"got {found}")
        if not torch.isfinite(t).all():
            raise AdaptorError(f"the adapted weight {name!r} holds NaN or inf")


class _no_grad:
    def __enter__(self):
        import torch

        self._ctx = torch.no_grad()
        self._ctx.__enter__()

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


class NoAdaptor(Adaptor):
    """No adaptation: the trained model as it is (the baseline every row is compared with)."""

    name = "none"
    is_static = True

    def __init__(self, model, **kwargs):
        super().__init__(model, copy_model=kwargs.pop("copy_model", False), **kwargs)

    def describe(self) -> dict:
        intention = self.intention if self._started else "trained"  # nothing adapted: the trained classifier's
        return {"method": self.name, "intention": intention, **self._start_note()}

    def update(self, history_window, observed_future_k, mask=None) -> bool:
        as_window(history_window, mask)
        as_observed(observed_future_k)
        return True


class TrajectoryJacobian:
    r"""The stacked k-step output :math:`f(\theta, X)` of a predictor and its Jacobian in :math:`\theta`.

    .. math::
        f(\theta, X) = s\,[\hat y_1; \dots; \hat y_k] \in \mathbb{R}^{3k}, \qquad
        H = \partial f / \partial \theta \in \mathbb{R}^{3k \times n}

    where :math:`\hat y_j` is the model's j-th predicted position (metres), ``s`` the output scale
    and :math:`\theta` the selected parameters flattened and concatenated (n values).

    The Jacobian is one forward pass and one reverse pass vectorised over the 3k outputs
    (``torch.func.vjp`` + ``vmap``), never 3k backward passes. When the model is a
    ``MultiTaskPredictor`` (it has a dataclass ``config`` with ``horizon`` and ``mode``), the pass
    runs on a view of it that stops the decoder after k steps and skips the classifier: the first
    k positions do not depend on the later steps. The view is checked against the full model on a
    probe window once and dropped if they differ.

    ``backend`` picks how H is computed: ``"numpy"``, the hand-written reverse pass of
    :class:`~predictor.mirror.NumpyMirror` (5-10x faster at batch 1; a ``MultiTaskPredictor``
    with a dot or general score, weights of the trajectory path only); ``"func"``, the
    ``torch.func`` pass above (any model, any weights); ``"auto"`` (default), numpy where it
    applies. With ``compile=True`` the ``torch.func`` pass is built with ``torch.compile`` (once
    per k and per masked/unmasked input; about 25 s each on 2 cores). If compiling fails, it falls
    back to the eager pass with a warning.
    """

    def __init__(self, model, names: list[str], scale: float, *, compile: bool = False, backend: str = "auto"):
        self.model = model
        self.names = list(names)
        self.scale = float(scale)
        params = self._params = dict(model.named_parameters())  # the model's own tensors, updated in place
        self.shapes = [(n, tuple(params[n].shape)) for n in self.names]
        self.sizes = [params[n].numel() for n in self.names]
        self.n = int(sum(self.sizes))
        self.compile = bool(compile)
        self._views: dict[int, object] = {}
        self._fns: dict[tuple, object] = {}
        if backend not in ("auto", "numpy", "func"):
            raise AdaptorError(f"backend must be auto, numpy or func; got {backend!r}")
        from ..mirror import NumpyMirror, supports

        covered = supports(model, self.names)
        if backend == "numpy" and not covered:
            raise AdaptorError("backend='numpy' needs a MultiTaskPredictor with a dot or general attention score "
                               f"and weights of the trajectory path; got {type(model).__name__} and {self.names}")
        use_numpy = backend == "numpy" or (backend == "auto" and covered and not self.compile)
        self.mirror = NumpyMirror(model) if use_numpy else None
        self.backend = "numpy" if use_numpy else "func"

    def theta(self) -> dict:
        return {n: self._params[n].detach() for n in self.names}

    def flat(self) -> object:
        import torch

        return torch.cat([t.reshape(-1) for t in self.theta().values()])

    def view(self, k: int):
        """The model, or a cheaper view of it that computes only the first k steps."""
        if k in self._views:
            return self._views[k]
        view = self.model
        cfg = getattr(self.model, "config", None)
        horizon = getattr(cfg, "horizon", None)
        if dataclasses.is_dataclass(cfg) and isinstance(horizon, int) and k < horizon and hasattr(cfg, "mode"):
            try:
                mode = "trajectory" if cfg.mode == "multi" else cfg.mode
                candidate = copy.copy(self.model)  # shares parameters and buffers
                object.__setattr__(candidate, "config", dataclasses.replace(cfg, horizon=k, mode=mode))
                if self._same_first_steps(candidate, k):
                    view = candidate
            except Exception:  # any failure just means: use the full model
                view = self.model
        self._views[k] = view
        return view

    def _same_first_steps(self, candidate, k: int) -> bool:
        import torch

        cfg = self.model.config
        n_hist = int(getattr(cfg, "n_history", 20))
        n_feat = int(getattr(cfg, "n_features", 6))
        gen = torch.Generator().manual_seed(1234)
        pos = torch.cumsum(0.01 * torch.randn(1, n_hist + 1, 3, generator=gen), dim=1)  # (1, T+1, 3) a random walk
        x = torch.cat([pos[:, 1:], pos[:, 1:] - pos[:, :-1]], dim=-1).to(self.model_dtype())  # (1, T, 6)
        if x.shape[-1] != n_feat:
            return False
        with torch.no_grad():
            full = _trajectory(self.model(x))[:, :k]
            short = _trajectory(candidate(x))
        return tuple(short.shape) == tuple(full.shape) and torch.allclose(short, full, rtol=1e-5, atol=1e-7)

    def model_dtype(self):
        return _model_dtype(self.model)

    def evaluate(self, x, mask, k: int):
        """f(theta, X) at the current weights, without the Jacobian: (3k,)."""
        import torch

        if self.mirror is not None:
            return torch.from_numpy(self.mirror.evaluate(*_window_arrays(x, mask), k, self.scale))
        with torch.no_grad():
            return _trajectory(_call(self.view(k), x, mask))[0, :k].reshape(-1) * self.scale

    def __call__(self, x, mask, k: int):
        """Return ``(H, y_hat)``: H (3k, n) and y_hat (3k,) at the current weights."""
        if self.mirror is not None:
            import torch

            H, y = self.mirror.jacobian(*_window_arrays(x, mask), k, self.names, self.scale)
            return torch.from_numpy(H), torch.from_numpy(y)
        key = (k, mask is None)
        fn = self._fns.get(key)
        if fn is None:
            fn = self._fns[key] = self._build(k)
        return fn(self.theta(), x, mask)

    def _build(self, k: int):
        import torch
        from torch.func import functional_call, vjp, vmap

        view = self.view(k)
        names, scale = self.names, self.scale

        def jacobian(theta, x, mask):
            kwargs = {} if mask is None else {"mask": mask}

            def f(th):
                return _trajectory(functional_call(view, th, (x,), kwargs))[0, :k].reshape(-1) * scale  # (3k,)

            y_hat, pullback = vjp(f, theta)
            m = y_hat.shape[0]
            (rows,) = vmap(pullback)(torch.eye(m, dtype=y_hat.dtype))  # dict name -> (3k, *shape)
            return torch.cat([rows[n].reshape(m, -1) for n in names], dim=1), y_hat  # (3k, n), (3k,)

        if not self.compile:
            return jacobian
        compiled = torch.compile(jacobian, dynamic=False)
        state = {"fn": None}

        def first_call(theta, x, mask):
            if state["fn"] is not None:
                return state["fn"](theta, x, mask)
            try:
                out = compiled(theta, x, mask)
                state["fn"] = compiled
            except Exception as exc:  # no compiler, an unsupported op...: the eager pass gives the same numbers
                import warnings

                warnings.warn(f"torch.compile of the Jacobian failed ({type(exc).__name__}: {exc}); "
                              f"using the eager pass", RuntimeWarning, stacklevel=3)
                state["fn"] = jacobian
                out = jacobian(theta, x, mask)
            return out

        return first_call

    def apply(self, delta) -> None:
        """theta <- theta + delta, delta (n,) in the model's dtype, written into the model's parameters."""
        import torch

        with torch.no_grad():
            start = 0
            for n, size in zip(self.names, self.sizes):
                p = self._params[n]
                p.add_(delta[start:start + size].reshape(p.shape).to(p.dtype))
                start += size


#: Where an adaptor's intention probabilities come from (see :class:`Adaptor`).
INTENTIONS = ("adapted", "trained")


def make_adaptor(method: str, model, **options) -> Adaptor:
    """Build an adaptor by name: ``none``, ``nrls``, ``rls``, ``sgd`` or ``adam``; options go to its class,
    but ``start`` (a person's adapted weights) goes to :meth:`Adaptor.start_from` and ``resume`` (an
    :class:`AdaptorState`) to :meth:`Adaptor.resume`."""
    if method not in ADAPTORS:
        raise AdaptorError(f"adaptation method must be one of {', '.join(ADAPTORS)}; got {method!r}")
    module_name, class_name = ADAPTORS[method]
    if module_name == "base":
        cls = globals()[class_name]
    else:
        import importlib

        cls = getattr(importlib.import_module(f"predictor.adapt.{module_name}"), class_name)
    start, resume = options.pop("start", None), options.pop("resume", None)
    if start is not None and resume is not None:
        raise AdaptorError("give start (weights) or resume (a state, which holds its weights), not both")
    try:
        adaptor = cls(model, **options)
    except TypeError as exc:
        raise AdaptorError(f"{method}: {exc}") from exc
    if start is not None:
        adaptor.start_from(start)
    if resume is not None:
        adaptor.resume(resume)
    return adaptor


#: method name -> (module, class)
ADAPTORS = {
    "none": ("base", "NoAdaptor"),
    "nrls": ("nrls", "NrlsAdaptor"),
    "rls": ("rls", "RlsAdaptor"),
    "sgd": ("gradient", "SgdAdaptor"),
    "adam": ("gradient", "AdamAdaptor"),
}
