"""Attention over encoder states (Luong scores) and attention pooling for the intention head."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

__all__ = ["NEG_INF", "AttentionPool", "LuongAttention"]

#: Score given to padded steps before the softmax: exp(-1e9) underflows to exactly 0 in float32,
#: and a finite number (unlike -inf) keeps an all-masked row from producing NaN gradients.
NEG_INF = -1e9

#: Added to a norm before dividing by it (cosine score): keeps an all-zero state from dividing by zero.
COSINE_EPS = 1e-6


def _unit(x: Tensor) -> Tensor:
    """``x`` divided by its norm along the last axis (plus :data:`COSINE_EPS`)."""
    return x / (x.norm(dim=-1, keepdim=True) + COSINE_EPS)


class LuongAttention(nn.Module):
    r"""Context vector from a query state and the encoder states, with a selectable score.

    .. math::
        s_i = \begin{cases}
            q^\top h_i & \text{dot} \\
            q^\top W_a h_i & \text{general} \\
            \kappa\,\frac{q^\top h_i}{\lVert q\rVert\,\lVert h_i\rVert} & \text{cosine}
        \end{cases}, \quad
        a = \operatorname{softmax}(s), \quad c = \sum_i a_i h_i

    For the cosine score, :math:`\kappa = e^{\text{log_scale}}` is learnt (initially 5): a plain
    cosine lies in [-1, 1], which would keep the softmax close to uniform.

    Parameters
    ----------
    hidden : int
        D, the size of both the query and the encoder states.
    score : {"dot", "general", "cosine"}
    """

    def __init__(self, hidden: int, score: str = "general"):
        super().__init__()
        self.score_kind = score
        if score == "general":
            self.weight = nn.Parameter(torch.empty(hidden, hidden))
            nn.init.uniform_(self.weight, -1.0 / math.sqrt(hidden), 1.0 / math.sqrt(hidden))
        elif score == "cosine":
            self.log_scale = nn.Parameter(torch.tensor(math.log(5.0)))
        elif score != "dot":
            raise ValueError(f"score must be dot, general or cosine; got {score!r}")

    def prepare(self, keys: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        r"""What every query over the same ``keys`` (B, T, D) shares, computed once per sequence.

        Returns the keys as the score reads them (B, T, D): :math:`W_a h_i` for general (so
        :math:`q^\top W_a h_i = q \cdot W_a h_i`), :math:`h_i / \lVert h_i\rVert` for cosine, the keys
        themselves for dot; and the mask as a bias (B, T) added to the scores: 0 where a step is
        real, :data:`NEG_INF` where it is padding (None without a mask).
        """
        if self.score_kind == "general":
            score_keys = keys @ self.weight.T  # (B, T, D)
        elif self.score_kind == "cosine":
            score_keys = _unit(keys)  # (B, T, D)
        else:
            score_keys = keys
        bias = None if mask is None else keys.new_zeros(mask.shape).masked_fill(~mask, NEG_INF)
        return score_keys, bias

    def attend(self, query: Tensor, keys: Tensor, prepared: tuple[Tensor, Tensor | None]) -> tuple[Tensor, Tensor]:
        """:meth:`forward` with the keys' share already computed by :meth:`prepare` (the decoder's loop)."""
        score_keys, bias = prepared
        if self.score_kind == "cosine":
            query = _unit(query)
        s = torch.bmm(query.unsqueeze(1), score_keys.transpose(1, 2)).squeeze(1)  # (B, T); 2x faster than K q
        if self.score_kind == "cosine":
            s = torch.exp(self.log_scale) * s
        if bias is not None:
            s = s + bias  # a padded step's score is NEG_INF: its weight is exactly 0
        weights = torch.softmax(s, dim=-1)  # (B, T)
        context = torch.bmm(weights.unsqueeze(1), keys).squeeze(1)  # (B, D)
        return context, weights

    def forward(self, query: Tensor, keys: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Return the context (B, D) and the weights (B, T); ``mask`` (B, T) is True where a step is real."""
        return self.attend(query, keys, self.prepare(keys, mask))


class AttentionPool(nn.Module):
    r"""Weighted sum of a sequence of states with learnt weights (the paper's :math:`h^E`, :math:`h^D`).

    .. math:: a = \operatorname{softmax}_t(w^\top h_t), \quad \bar h = \sum_t a_t h_t

    The paper writes the pooled vector as :math:`\sum_t W (h_t)^\top h_t` with a learnt ``W``;
    we read it as this attention-weighted sum with a learnt query ``w`` (D,).
    """

    def __init__(self, hidden: int):
        super().__init__()
        self.query = nn.Parameter(torch.zeros(hidden))  # zero: the pooling starts as a plain mean

    def forward(self, states: Tensor, mask: Tensor | None = None) -> Tensor:
        """states (B, T, D), mask (B, T) True where real -> pooled (B, D)."""
        s = states @ self.query  # (B, T)
        if mask is not None:
            s = torch.where(mask, s, torch.full_like(s, NEG_INF))
        weights = torch.softmax(s, dim=-1)  # (B, T)
        return torch.bmm(weights.unsqueeze(1), states).squeeze(1)  # (B, D)
