"""Offline training of one predictor for one task, as functions (no globals).

``train_model`` windows the episodes, fits the normalisation on the training split only, and
runs Adam (lr 0.01, batch 128, the paper's) with gradient clipping, a plateau learning-rate
schedule and early stopping on held-out episodes, keeping the best validation epoch. Runs long
enough to repay a first compile (:data:`COMPILE_MIN_BATCHES`) compile the training step with
``torch.compile`` (``TrainConfig.compile``).
"""

from __future__ import annotations

import copy
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .config import PredictorConfig, TrainConfig, check_threads
from .data import Windows, augment_episode, make_windows, split_episodes
from .errors import ConfigError, DataError

__all__ = ["TrainResult", "has_cpp_compiler", "plot_training_curve", "predict_windows", "score_windows", "seed_everything",
           "train_model"]


@dataclass
class TrainResult:
    """A trained model (best validation epoch restored, in eval mode) and how it got there."""

    model: object
    history: list[dict] = field(default_factory=list)  # one dict per epoch: loss, val_loss, val_acc, val_mse_cm2, lr
    best_epoch: int = 0
    seconds: float = 0.0
    stopped: str = "epochs"  # epochs | early | time
    train_episodes: int = 0
    valid_episodes: int = 0
    train_windows: int = 0
    valid_windows: int = 0
    valid_indices: list[int] | None = None  # held-out episode indices when the split was made here
    compiled: bool = False  # the training step ran through torch.compile


def seed_everything(seed: int) -> None:
    """Seed Python's, NumPy's and torch's global generators (what a training run draws from)."""
    import random

    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def predict_windows(model, windows: Windows, batch_size: int = 2048):
    """Run the model on every window: returns probs (N, K) and trajectory (N, H, 3) as numpy arrays."""
    import torch

    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ConfigError(f"batch_size must be an integer >= 1; got {batch_size!r}")

    history, _, _, mask = windows.tensors()
    K, H = model.num_actions, model.config.horizon
    # Filled in place: small per-batch outputs kept between a batch's large temporaries fragment the
    # heap (the process grew to 2 GB on 200 synthetic episodes at batch 2048; 0.45 GB this way).
    probs, trajs = np.empty((len(windows), K), np.float32), np.empty((len(windows), H, 3), np.float32)
    was_training = model.training
    model.eval()
    with torch.no_grad():
        for start in range(0, len(windows), batch_size):
            out = model(history[start : start + batch_size], mask[start : start + batch_size])
            probs[start : start + len(out.probs)] = out.probs.numpy()
            trajs[start : start + len(out.probs)] = out.trajectory.numpy()
    model.train(was_training)
    return probs, trajs


def score_windows(model, windows: Windows, batch_size: int = 2048) -> dict:
    """Loss terms, accuracy and MSE (cm^2) of the model on windows (used for validation)."""
    import torch

    from .metrics import mse_cm2

    history, future, labels, mask = windows.tensors()
    totals = {"loss": 0.0, "ce": 0.0, "l2": 0.0}
    correct, n = 0, len(windows)
    predicted = np.empty((n, *windows.future.shape[1:]), np.float32)  # in place, as in predict_windows
    was_training = model.training
    model.eval()
    with torch.no_grad():
        for start in range(0, n, batch_size):
            sl = slice(start, start + batch_size)
            out = model(history[sl], mask[sl])
            terms = model.loss(out, future[sl], labels[sl])
            b = out.logits.shape[0]
            totals["loss"] += float(terms.total) * b
            totals["ce"] += float(terms.ce) * b
            totals["l2"] += float(terms.l2) * b
            correct += int((out.logits.argmax(-1) == labels[sl]).sum())
            predicted[start : start + b] = out.trajectory.numpy()
    model.train(was_training)
    result = {k: v / max(n, 1) for k, v in totals.items()}
    result["accuracy"] = correct / max(n, 1)
    result["mse_cm2"] = mse_cm2(predicted, windows.future) if n else float("nan")
    return result


#: ``compile: auto`` compiles runs of at least this many batches: the runs for which even the first compile
#: of a model shape on a machine pays for itself. On 2 cores that compile adds about 50 s (torch then caches
#: it on disk, and a later run loads it in 3 s); a compiled step of the default model saves about 9 ms
#: (9 ms against 18 ms at batch 128). Actor A's 20 epochs (2500 batches) train in 56 s eager, against
#: 82 s compiled the first time and 31 s once cached; ``compile: on`` is for training the same shape again.
COMPILE_MIN_BATCHES = 5000


def _compile_wanted(train: TrainConfig, windows: int) -> bool:
    """Whether to compile a run over ``windows`` training windows (``train.epochs`` epochs of full batches)."""
    batches = train.epochs * (windows // train.batch_size)
    if train.compile == "off" or batches == 0:
        if train.compile == "on":
            raise DataError(f"compile: on needs at least one full batch of {train.batch_size} training windows; "
                            f"these episodes give {windows}")
        return False
    if train.compile == "on":
        return True
    return batches >= COMPILE_MIN_BATCHES and has_cpp_compiler() and sys.platform != "win32"


def has_cpp_compiler() -> bool:
    """True when a C++ compiler, which ``torch.compile`` needs on the CPU, is on PATH."""
    import shutil

    return any(shutil.which(name) for name in ("g++", "c++", "clang++"))


def _batch_loss(model):
    """The training loss of one batch: forward and loss in one function (what ``torch.compile`` compiles)."""

    def batch_loss(history, mask, future, labels):
        return model.loss(model(history, mask), future, labels).total

    return batch_loss


def _update_average(average, model, decay: float, steps: int) -> None:
    """``average <- d average + (1 - d) model`` for each weight, after ``steps`` earlier updates.

    ``d = min(decay, (1 + steps) / (10 + steps))``: the first steps average over a shorter memory
    (0.1 at the first, 0.9 by the 80th), so that the start of training weighs little even in a short run.
    """
    import torch

    d = min(decay, (1.0 + steps) / (10.0 + steps))
    with torch.no_grad():
        for a, w in zip(average.parameters(), model.parameters()):
            a.lerp_(w, 1.0 - d)


def _backward(batch_loss, batch, opt):
    """Zero the gradients, then the loss of one batch and its backward pass; returns the loss."""
    opt.zero_grad(set_to_none=True)
    loss = batch_loss(*batch)
    loss.backward()
    return loss


def _where(source) -> str:
    """``"PATH: error: "``, the start of a message about the episodes read from ``source``; ``""`` without one."""
    return f"{source}: error: " if source else ""


def _windows(episodes, graph, config: PredictorConfig, what: str, source=None) -> Windows:
    windows = make_windows(episodes, graph, config.n_history, config.horizon, min_history=config.min_history)
    if len(windows) == 0:
        from .data import has_position

        frames = sum(ep.frames for ep in episodes)
        tracked = sum(int((ep.valid & has_position(ep.positions[:, 0])).sum()) for ep in episodes)
        lost = (f" ({frames - tracked} of their {frames} frames are lost: marked invalid, or without a position)"
                if tracked < frames else "")
        raise DataError(f"{_where(source)}the {what} episodes give no windows: each needs at least min_history + "
                        f"horizon = {config.min_history + config.horizon} frames in a row with a position{lost}")
    return windows


def train_model(episodes, graph, config: PredictorConfig | None = None, train: TrainConfig | None = None, *,
                valid_episodes=None, quiet: bool = False, log=None, source=None, valid_source=None) -> TrainResult:
    """Train one predictor for ``graph`` on ``episodes``.

    Parameters
    ----------
    episodes : list of envs.episode.Episode
        Training episodes (whole tasks or single-action clips), positions in metres.
    graph : taskgraph.AndOrGraph
        The task: its actions are the K classes.
    config, train : PredictorConfig, TrainConfig
        Model and training settings (defaults: the paper's).
    valid_episodes : list of Episode, optional
        Early-stopping set. Without it a stratified ``train.valid_fraction`` of ``episodes`` is held out.
    quiet : bool
        No progress bar (it is also off when stderr is not a terminal).
    log : callable, optional
        Called with each epoch's record (a dict).
    source, valid_source : str or path, optional
        Where ``episodes`` and ``valid_episodes`` were read from (dataset folders): an error about
        them starts with ``"PATH: error: "``. Held-out episodes are from ``source``.

    Returns
    -------
    TrainResult
    """
    import torch

    from .model import MultiTaskPredictor

    config = config or PredictorConfig()
    train = train or TrainConfig()
    episodes = list(episodes)
    if not episodes:
        raise DataError(f"{_where(source)}no training episodes")
    held = None
    if valid_episodes is None:
        valid_source = source
        try:
            train_idx, held = split_episodes(episodes, train.valid_fraction, train.seed)
        except DataError as exc:
            raise DataError(f"{_where(source)}{exc}") from exc
        valid_episodes = [episodes[i] for i in held]
        episodes = [episodes[i] for i in train_idx]
    valid_episodes = list(valid_episodes)
    if not valid_episodes:
        raise DataError(f"{_where(valid_source)}no validation episodes for early stopping")

    check_threads(train.threads)
    threads_before = torch.get_num_threads()
    if train.threads:
        torch.set_num_threads(train.threads)
    try:
        seed_everything(train.seed)
        rng = np.random.default_rng(train.seed)
        base = _windows(episodes, graph, config, "training", source)
        held_out = len(valid_episodes)  # the episodes themselves, before any perturbed copy
        if train.augment.enabled and train.augment.valid:  # a fixed perturbed copy, drawn once
            valid_rng = np.random.default_rng([train.seed, 1])
            valid_episodes = valid_episodes + [augment_episode(ep, valid_rng, train.augment) for ep in valid_episodes]
        valid = _windows(valid_episodes, graph, config, "validation", valid_source)
        model = MultiTaskPredictor(config, len(graph.actions))
        history_t, future_t, _, mask_t = base.tensors()
        model.fit_normalisation(history_t, future_t, mask_t)  # training split only
        # fused: one kernel for all parameters; on the CPU the default runs one tensor at a time (0.8 ms a step, not 0.3)
        opt = torch.optim.Adam(model.parameters(), lr=train.lr, weight_decay=train.weight_decay, fused=True)
        if train.schedule == "plateau":
            sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=2)
        elif train.schedule == "cosine":
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=train.epochs)
        else:
            sched = None

        show = not quiet and sys.stderr.isatty()
        from tqdm import tqdm

        bar = tqdm(range(1, train.epochs + 1), desc=f"train {config.mode}", unit="epoch", disable=not show,
                   file=sys.stderr, leave=False)
        result = TrainResult(model=model, train_episodes=len(episodes), valid_episodes=held_out,
                             train_windows=len(base), valid_windows=len(valid), valid_indices=held)
        best_loss, best_state, bad_epochs = math.inf, None, 0
        eager_loss = _batch_loss(model)
        # compiled, every batch is full: another shape would compile again
        result.compiled = _compile_wanted(train, len(base))
        batch_loss = torch.compile(eager_loss, dynamic=False) if result.compiled else eager_loss
        if result.compiled and show:
            bar.set_description(f"train {config.mode} (compiling: about a minute the first time)")
        elif result.compiled and not quiet:
            print("compiling the training step (torch.compile): about a minute the first time on a machine",
                  file=sys.stderr)
        # validated, kept and returned: the moving average of the weights (train.ema_decay), else the weights
        scored = copy.deepcopy(model) if train.ema_decay else model
        steps = 0
        start = time.perf_counter()
        for epoch in bar:
            augmented = history = future = labels = mask = order = None  # the last epoch's, before the next are built
            windows = base
            if train.augment.enabled:
                augmented = [augment_episode(ep, rng, train.augment) for ep in episodes]
                windows = make_windows(augmented, graph, config.n_history, config.horizon,
                                       min_history=config.min_history)
                if len(windows) == 0:  # clips so short that a fast time warp left no window: this epoch, as recorded
                    windows = base
            history, future, labels, mask = windows.tensors()
            # an epoch is as many windows as the unperturbed set: time warping must not lengthen it
            order = torch.from_numpy(rng.permutation(len(windows))[: len(base)])
            model.train()
            running, seen = 0.0, 0
            end = len(order) - len(order) % train.batch_size if result.compiled else len(order)
            for begin in range(0, end, train.batch_size):
                idx = order[begin : begin + train.batch_size]
                batch = (history[idx], mask[idx], future[idx], labels[idx])
                try:
                    loss = _backward(batch_loss, batch, opt)
                except Exception as exc:  # torch.compile fails in many ways (no compiler, a full disk, ...)
                    if batch_loss is eager_loss or seen:
                        raise
                    loss = _backward(eager_loss, batch, opt)  # an error of the data or model raises here
                    reason = f"{type(exc).__name__}: {(str(exc).strip().splitlines() or [''])[0]}"
                    if train.compile == "on":
                        raise DataError(f"torch.compile failed ({reason}); train without it: --compile off "
                                        "(compile: off in a config file)") from exc
                    print(f"warning: torch.compile failed ({reason}); training without it "
                          "(--compile off skips the attempt)", file=sys.stderr)
                    result.compiled, batch_loss = False, eager_loss
                if train.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), train.grad_clip)
                opt.step()
                if scored is not model:
                    _update_average(scored, model, train.ema_decay, steps)
                steps += 1
                running += float(loss.detach()) * len(idx)
                seen += len(idx)
                if train.max_seconds and time.perf_counter() - start > train.max_seconds:
                    break  # mid-epoch: a slow epoch must not overrun the limit; validated, then stopped below
            scores = score_windows(scored, valid)
            record = {"epoch": epoch, "windows": seen, "loss": running / max(seen, 1), "val_loss": scores["loss"],
                      "val_acc": scores["accuracy"], "val_mse_cm2": scores["mse_cm2"],
                      "lr": opt.param_groups[0]["lr"], "seconds": time.perf_counter() - start}
            result.history.append(record)
            if log is not None:
                log(record)
            postfix = {"loss": f"{record['loss']:.3f}"}
            if config.mode != "trajectory":
                postfix["val_acc"] = f"{record['val_acc']:.3f}"
            if config.mode != "intention":
                postfix["val_mse"] = f"{record['val_mse_cm2']:.2f}cm2"
            bar.set_postfix(postfix)
            bar.set_description(f"train {config.mode}")
            if not math.isfinite(record["loss"]):
                raise DataError(f"training diverged at epoch {epoch} (loss {record['loss']}); "
                                "lower lr or keep grad_clip on")
            if scores["loss"] < best_loss - 1e-6:
                best_loss, bad_epochs, result.best_epoch = scores["loss"], 0, epoch
                best_state = copy.deepcopy(scored.state_dict())
            else:
                bad_epochs += 1
            if train.schedule == "plateau":
                sched.step(scores["loss"])
            elif sched is not None:
                sched.step()
            if train.max_seconds and time.perf_counter() - start > train.max_seconds:  # first: the limit cut it
                result.stopped = "time"
                break
            if train.patience and bad_epochs >= train.patience:
                result.stopped = "early"
                break
        bar.close()
        if best_state is None:  # (a NaN epoch after a finite one is a bad epoch: the best is kept)
            raise DataError(f"{_where(valid_source)}the validation loss was not finite at any epoch "
                            f"({result.history[-1]['val_loss']} at the last): the validation windows give a "
                            "non-finite prediction, so no epoch could be chosen (lower lr, or check them)")
        model.load_state_dict(best_state)
        model.eval()
        result.seconds = time.perf_counter() - start
        return result
    finally:
        torch.set_num_threads(threads_before)


def plot_training_curve(history: list[dict], path, title: str = "") -> None:
    """Training and validation loss, validation accuracy and MSE per epoch, written atomically to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taskgraph.atomic import save_figure

    epochs = [r["epoch"] for r in history]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(epochs, [r["loss"] for r in history], label="train")
    axes[0].plot(epochs, [r["val_loss"] for r in history], label="validation")
    axes[0].set_yscale("log")
    axes[0].set_title("loss")
    axes[0].legend()
    axes[1].plot(epochs, [r["val_acc"] for r in history], color="C2")
    axes[1].set_title("validation intention accuracy")
    axes[1].set_ylim(0, 1.02)
    axes[2].plot(epochs, [r["val_mse_cm2"] for r in history], color="C3")
    axes[2].set_title("validation MSE (cm$^2$)")
    axes[2].set_yscale("log")
    best = min(history, key=lambda r: r["val_loss"])["epoch"] if history else None
    from matplotlib.ticker import MaxNLocator

    for ax in axes:
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # no epoch 1.5
        ax.grid(alpha=0.3)
        if best is not None:
            ax.axvline(best, color="0.5", ls=":", lw=1)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)

