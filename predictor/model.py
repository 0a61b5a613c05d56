"""The multi-task predictor: GRU encoder, attention GRU decoder, and the intention classifier.

The model reads raw wrist positions (metres) and velocities (metres per frame) and normalises
them itself with buffers fitted on the training split (:meth:`MultiTaskPredictor.fit_normalisation`),
so a saved model carries everything needed to use it.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .attention import AttentionPool, LuongAttention
from .config import PredictorConfig
from .errors import ShapeError
from .gru import GRUCell, gru_step

__all__ = ["Classifier", "DecoderCell", "LossTerms", "MultiTaskPredictor", "PredictorOutput"]


class PredictorOutput(NamedTuple):
    """What :meth:`MultiTaskPredictor.forward` returns (a NamedTuple, hence a pytree for ``torch.func``).

    Attributes
    ----------
    trajectory : Tensor, shape (B, H, 3)
        Predicted absolute future wrist positions, metres. In ``intention`` mode (no decoder) it is
        the last observed position repeated: the hold-still prediction.
    logits : Tensor, shape (B, K)
        Intention scores before the softmax. Zeros in ``trajectory`` mode (no classifier).
    probs : Tensor, shape (B, K)
        ``softmax(logits)``.
    decoder_states : Tensor, shape (B, H, D)
        The decoder's hidden states :math:`h^D_t`, the regressors of the output layer W^O.
        In velocity mode ``trajectory[:, t] = p_last + sum_{s<=t} input_std[3:] * (W^O h^D_s)``.
        Zeros in ``intention`` mode.
    """

    trajectory: Tensor
    logits: Tensor
    probs: Tensor
    decoder_states: Tensor


class LossTerms(NamedTuple):
    """``total`` = gamma * ``ce`` + (1 - gamma) * ``l2`` (multi mode); ``ce`` or ``l2`` alone in single-task modes."""

    total: Tensor
    ce: Tensor
    l2: Tensor


class DecoderCell(GRUCell):
    """The decoder's GRU cell plus its output projection ``out`` = W^O (3, D), without bias (paper Eq. 5)."""

    def __init__(self, input_size: int, hidden_size: int, output_size: int = 3):
        super().__init__(input_size, hidden_size)
        self.out = nn.Linear(hidden_size, output_size, bias=False)


class Classifier(nn.Module):
    """Two fully connected layers, ``fc1`` (-> 64, ReLU) and ``fc2`` (-> K); the softmax is applied by the caller."""

    def __init__(self, in_features: int, hidden: int, num_actions: int):
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden)
        self.fc2 = nn.Linear(hidden, num_actions)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(torch.relu(self.fc1(x)))


class MultiTaskPredictor(nn.Module):
    r"""Encoder-decoder-classifier of Abuduweili, Li and Liu (Sec. III-C), and its two single-task parts.

    Encoder :math:`h^E_t = \mathrm{GRU}^E(h^E_{t-1}, x_t)` over the T observed frames; decoder
    :math:`h^D_t = \mathrm{GRU}^D(h^D_{t-1}, [y_{t-1}; c_t])`, :math:`c_t = \sum_i a_{t,i} h^E_i`,
    :math:`a_{t,\cdot} = \mathrm{softmax}(\mathrm{score}(h^D_{t-1}, h^E_\cdot))`, :math:`y_t = W^O h^D_t`,
    starting from :math:`h^D_0 = h^E_T` and :math:`y_0` = the last observed frame; intention
    :math:`\mathrm{softmax}(\mathrm{FC}_K(\mathrm{ReLU}(\mathrm{FC}_{64}([\bar h^E; \bar h^D]))))` with
    attention-pooled encoder and decoder states.

    ``mode="intention"`` keeps the encoder and the classifier on :math:`\bar h^E` alone;
    ``mode="trajectory"`` keeps the encoder and the decoder.

    Parameters
    ----------
    config : PredictorConfig
    num_actions : int
        K, the number of actions of the task (classes in ``graph.actions`` order).

    Notes
    -----
    Everything in :meth:`forward` is a matmul or a pointwise op with Python loops over the fixed
    T and H only, so ``torch.func.functional_call`` works under ``jacrev`` and ``vmap``.
    """

    def __init__(self, config: PredictorConfig, num_actions: int):
        super().__init__()
        if isinstance(num_actions, bool) or not isinstance(num_actions, int) or num_actions < 1:
            raise ShapeError(f"num_actions must be an integer >= 1 (the task's actions); got {num_actions!r}")
        self.config = config
        self.num_actions = num_actions
        D = config.hidden
        self.encoder = GRUCell(config.n_features, D)
        if config.mode != "intention":
            self.attention = LuongAttention(D, config.score)
            self.decoder = DecoderCell(3 + D, D, 3)
        if config.mode != "trajectory":
            self.pool_encoder = AttentionPool(D)
            if config.mode == "multi":
                self.pool_decoder = AttentionPool(D)
            self.classifier = Classifier(D * (2 if config.mode == "multi" else 1), config.classifier_hidden,
                                         num_actions)
        self.register_buffer("input_mean", torch.zeros(config.n_features))  # (F,) training-split mean
        self.register_buffer("input_std", torch.ones(config.n_features))  # (F,) training-split std
        self.register_buffer("loss_scale", torch.tensor(1.0))  # RMS error (m) of holding still, training split

    # ------------------------------------------------------------------ checks
    def check_inputs(self, history: Tensor, mask: Tensor | None = None) -> tuple[int, int, int]:
        """Raise :class:`ShapeError` unless ``history`` is (B, T, 6) floating and ``mask`` (B, T) bool."""
        if not isinstance(history, Tensor):
            raise ShapeError(f"history must be a torch.Tensor (B, T, F={self.config.n_features}); "
                             f"got {type(history).__name__}")
        if history.ndim != 3 or history.shape[-1] != self.config.n_features or history.shape[1] < 1:
            raise ShapeError(f"history must be (B, T, F={self.config.n_features}): positions (m) and velocities "
                             f"(m per frame); got {tuple(history.shape)}. Build windows with predictor.data.make_windows.")
        dtype = self.input_mean.dtype
        if history.dtype != dtype:
            fix = f", or the model with model.to({history.dtype})" if history.dtype.is_floating_point else ""
            raise ShapeError(f"history must be {dtype} like the model's weights; got {history.dtype} "
                             f"(convert it with history.to({dtype}){fix})")
        B, T, F_ = history.shape
        if mask is not None and (not isinstance(mask, Tensor) or mask.shape != (B, T) or mask.dtype != torch.bool):
            found = tuple(mask.shape) if isinstance(mask, Tensor) else type(mask).__name__
            dtype = f" {mask.dtype}" if isinstance(mask, Tensor) else ""
            raise ShapeError(f"mask must be a bool tensor (B, T) = ({B}, {T}) matching history; got {found}{dtype}")
        return B, T, F_

    def check_targets(self, output: PredictorOutput, future: Tensor, labels: Tensor) -> None:
        B, H = output.trajectory.shape[:2]
        if not isinstance(future, Tensor) or tuple(future.shape) != (B, H, 3):
            found = tuple(future.shape) if isinstance(future, Tensor) else type(future).__name__
            raise ShapeError(f"future must be (B, H, 3) = ({B}, {H}, 3) metres; got {found}")
        if not isinstance(labels, Tensor) or tuple(labels.shape) != (B,) or labels.dtype != torch.int64:
            found = (tuple(labels.shape), labels.dtype) if isinstance(labels, Tensor) else type(labels).__name__
            raise ShapeError(f"labels must be an int64 tensor (B,) = ({B},) of class indices; got {found}")
        if not B or torch.compiler.is_compiling():  # reading values breaks the compiled graph; windows come checked
            return
        if int(labels.min()) < 0 or int(labels.max()) >= self.num_actions:
            raise ShapeError(f"labels must be class indices in 0..{self.num_actions - 1}; got values in "
                             f"{int(labels.min())}..{int(labels.max())}")

    # ----------------------------------------------------------- normalisation
    @torch.no_grad()
    def fit_normalisation(self, history: Tensor, future: Tensor, mask: Tensor | None = None) -> None:
        """Fit ``input_mean``, ``input_std`` and ``loss_scale`` on training windows (never on test data).

        history (N, T, 6), future (N, H, 3), mask (N, T) True where a frame is real (padding is ignored).
        """
        N, T, _ = self.check_inputs(history, mask)
        if not isinstance(future, Tensor) or future.ndim != 3 or future.shape[0] != N or future.shape[2] != 3:
            found = tuple(future.shape) if isinstance(future, Tensor) else type(future).__name__
            raise ShapeError(f"future must be (N, H, 3) = ({N}, H, 3) metres, one per window; got {found}")
        feats = self._features(history)  # (N, T, 6)
        rows = feats[mask] if mask is not None else feats.reshape(N * T, -1)  # (M, 6)
        if rows.shape[0] < 2:  # a mean and a spread need two real frames
            raise ShapeError(f"the normalisation needs at least 2 real frames in the windows; got {rows.shape[0]}")
        self.input_mean.copy_(rows.mean(0))
        self.input_std.copy_(rows.std(0).clamp_min(1e-6))
        hold = ((future - history[:, -1:, :3]) ** 2).sum(-1).mean()  # MSE of predicting no motion, m^2
        self.loss_scale.copy_(hold.sqrt().clamp_min(1e-4))

    def normalisation(self) -> dict:
        """The fitted statistics as plain lists (saved in a model file's header)."""
        return {"input_mean": self.input_mean.tolist(), "input_std": self.input_std.tolist(),
                "loss_scale_m": float(self.loss_scale)}

    def _features(self, history: Tensor) -> Tensor:
        if self.config.input_frame == "relative":
            pos = history[..., :3] - history[:, -1:, :3]  # (B, T, 3) relative to the last observed frame
            return torch.cat([pos, history[..., 3:]], dim=-1)  # (B, T, 6)
        return history

    # ----------------------------------------------------------------- forward
    def forward(self, history: Tensor, mask: Tensor | None = None) -> PredictorOutput:
        """Predict from history (B, T, 6); ``mask`` (B, T) marks real frames (padding first), None = all real."""
        B, T, _ = self.check_inputs(history, mask)
        cfg = self.config
        D, H, K = cfg.hidden, cfg.horizon, self.num_actions
        last = history[:, -1, :3]  # (B, 3) last observed position, m
        x = (self._features(history) - self.input_mean) / self.input_std  # (B, T, 6)
        if mask is not None:
            x = torch.where(mask.unsqueeze(-1), x, torch.zeros_like(x))

        # encoder: the input projection of all T steps in one matmul, then the recurrence
        x_proj = self.encoder.project(x)  # (B, T, 3D)
        h = history.new_zeros(B, D)  # (B, D)
        # the select that holds h0 through padding, per step; None where no window is padded there.
        # Padding comes first, so the last min_history steps of training windows need none (exact;
        # 0.5-0.8 ms of a 20-24 ms training step on actor A, where 30 % of the windows are padded).
        # Compiled, or under torch.func.vmap (a batched mask has no data to read), every step keeps its
        # select: the graph stays free of data-dependent branches.
        selects = [None] * T if mask is None else mask.unsqueeze(-1).unbind(1)  # T x (B, 1)
        if mask is not None and not torch.compiler.is_compiling():
            try:
                padded = (~mask.all(0)).tolist()  # T
            except RuntimeError:  # vmap: "Cannot access data pointer of Tensor that doesn't have storage"
                padded = [True] * T
            selects = [s if p else None for s, p in zip(selects, padded, strict=True)]
        enc_states = []
        # unbind, not x_proj[:, t]: the backward of T selects would zero-fill T full-size gradients
        for x_t, select in zip(x_proj.unbind(1), selects, strict=True):
            h_next = gru_step(x_t, h, self.encoder.weight_hh, self.encoder.bias_hh)  # (B, D)
            h = h_next if select is None else torch.where(select, h_next, h)  # padding holds h0
            enc_states.append(h)
        enc = torch.stack(enc_states, dim=1)  # (B, T, D)

        if cfg.mode != "intention":
            if cfg.output == "velocity":
                y = history[:, -1, 3:] / self.input_std[3:]  # (B, 3) last velocity, normalised
            else:
                y = (x[:, -1, :3])  # (B, 3) last position, normalised
            h_dec = h  # h^D_0 = h^E_T
            steps, dec_states = [], []
            prepared = self.attention.prepare(enc, mask)  # shared by the H steps
            for _ in range(H):
                context, _ = self.attention.attend(h_dec, enc, prepared)  # (B, D)
                h_dec = self.decoder(torch.cat([y, context], dim=-1), h_dec)  # (B, D)
                y = self.decoder.out(h_dec)  # (B, 3) = W^O h^D_t
                steps.append(y)
                dec_states.append(h_dec)
            step_out = torch.stack(steps, dim=1)  # (B, H, 3)
            dec = torch.stack(dec_states, dim=1)  # (B, H, D)
            if cfg.output == "velocity":
                trajectory = last.unsqueeze(1) + torch.cumsum(step_out * self.input_std[3:], dim=1)  # (B, H, 3)
            else:
                trajectory = step_out * self.input_std[:3] + self.input_mean[:3]  # (B, H, 3)
                if cfg.input_frame == "relative":
                    trajectory = trajectory + last.unsqueeze(1)
        else:
            trajectory = last.unsqueeze(1).expand(B, H, 3)  # (B, H, 3) hold still
            dec = history.new_zeros(B, H, D)  # (B, H, D)

        if cfg.mode != "trajectory":
            pooled = self.pool_encoder(enc, mask)  # (B, D)
            if cfg.mode == "multi":
                pooled = torch.cat([pooled, self.pool_decoder(dec)], dim=-1)  # (B, 2D)
            logits = self.classifier(pooled)  # (B, K)
        else:
            logits = history.new_zeros(B, K)  # (B, K) no classifier
        return PredictorOutput(trajectory, logits, torch.softmax(logits, dim=-1), dec)

    # -------------------------------------------------------------------- loss
    def loss(self, output: PredictorOutput, future: Tensor, labels: Tensor) -> LossTerms:
        r"""The training loss :math:`\gamma\,\mathrm{CE} + (1-\gamma)\,L_2` (paper Eq. 8).

        :math:`L_2` is the paper's MSE, mean over windows of :math:`\frac1H\sum_t \lVert y_t-\hat y_t\rVert^2`,
        expressed in the unit ``config.l2_units`` selects. ``cm2`` (default) is the metric's own unit;
        the L2 term then outweighs the cross-entropy (holding still scores about 20 cm^2 on actor A,
        against log K = 2.5), which measured better MSE for new people at about the same accuracy.
        ``relative`` divides it by ``loss_scale**2``, the MSE of holding still on the training
        split, so that it is about 1 for a useless predictor, like the cross-entropy.
        """
        self.check_targets(output, future, labels)
        err = ((output.trajectory - future) ** 2).sum(-1).mean(-1)  # (B,) m^2
        if self.config.l2_units == "relative":
            l2 = err.mean() / self.loss_scale ** 2
        else:
            l2 = err.mean() * 1e4  # cm^2
        ce = F.cross_entropy(output.logits, labels)
        mode = self.config.mode
        if mode == "multi":
            total = self.config.gamma * ce + (1.0 - self.config.gamma) * l2
        elif mode == "intention":
            total = ce
        else:
            total = l2
        return LossTerms(total, ce, l2)
