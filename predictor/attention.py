"""Attention over encoder states (Luong scores) and attention pooling for the intention head."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

__all__ = ["NEG_INF", "AttentionPool", "LuongAttention"]

#: Score given to padded steps before the softmax: exp(-1e9) underflows to exactly 0 in float32,
#: and a finite number (unlike -inf) keeps an all-masked row from producing NaN gradients.
NEG_INF = -1e9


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

    def scores(self, query: Tensor, keys: Tensor) -> Tensor:
        """query (B, D), keys (B, T, D) -> scores (B, T)."""
        if self.score_kind == "general":
            query = query @ self.weight  # (B, D): q^T W_a
        if self.score_kind == "cosine":
            eps = 1e-6  # keeps an all-zero state (a padded step) from dividing by zero
            q = query / (query.norm(dim=-1, keepdim=True) + eps)
            k = keys / (keys.norm(dim=-1, keepdim=True) + eps)
            return torch.exp(self.log_scale) * torch.einsum("bd,btd->bt", q, k)  # (B, T)
        return torch.einsum("bd,btd->bt", query, keys)  # (B, T)

    def forward(self, query: Tensor, keys: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Return the context (B, D) and the weights (B, T); ``mask`` (B, T) is True where a step is real."""
        s = self.scores(query, keys)  # (B, T)
        if mask is not None:
            s = torch.where(mask, s, torch.full_like(s, NEG_INF))
        weights = torch.softmax(s, dim=-1)  # (B, T)
        context = torch.einsum("bt,btd->bd", weights, keys)  # (B, D)
        return context, weights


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
        return torch.einsum("bt,btd->bd", weights, states)  # (B, D)
