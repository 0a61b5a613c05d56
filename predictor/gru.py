"""A hand-written GRU cell: the same equations and parameter layout as ``torch.nn.GRUCell``.

``torch.nn.GRU`` calls a fused kernel that has no ``vmap`` rule, so ``torch.func.jacrev``
cannot differentiate through it per sample. This cell is built from matmuls and pointwise
ops only (no in-place updates, no ``.item()``, no data-dependent Python branches), so the
Jacobian of any output with respect to any of its weights can be taken with ``torch.func``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["GRUCell", "gru_step"]


def gru_step(x_proj: Tensor, h: Tensor, weight_hh: Tensor, bias_hh: Tensor) -> Tensor:
    r"""One GRU step given the already projected input.

    .. math::
        r = \sigma(a_r + W_{hr} h + b_{hr}), \quad z = \sigma(a_z + W_{hz} h + b_{hz}), \\
        n = \tanh(a_n + r \odot (W_{hn} h + b_{hn})), \quad h' = (1 - z) \odot n + z \odot h

    where :math:`a = W_{ih} x + b_{ih}` is ``x_proj`` split into its r, z, n thirds (the
    gate order of ``torch.nn.GRU``).

    Parameters
    ----------
    x_proj : Tensor, shape (B, 3D)
        ``x @ weight_ih.T + bias_ih``; computed for all time steps at once by the caller.
    h : Tensor, shape (B, D)
        Previous hidden state.
    weight_hh : Tensor, shape (3D, D)
    bias_hh : Tensor, shape (3D,)

    Returns
    -------
    h_next : Tensor, shape (B, D)
    """
    D = h.shape[-1]
    h_proj = F.linear(h, weight_hh, bias_hh)  # (B, 3D) one fused addmm
    # split/chunk, not slicing: their backward is one cat, where each slice's backward zero-fills a full tensor
    a_rz, a_n = x_proj.split([2 * D, D], dim=-1)  # (B, 2D), (B, D)
    b_rz, b_n = h_proj.split([2 * D, D], dim=-1)
    r, z = torch.sigmoid(a_rz + b_rz).chunk(2, dim=-1)  # both gates in one op: 2 x (B, D)
    n = torch.tanh(a_n + r * b_n)  # (B, D)
    return n + z * (h - n)  # = (1 - z) * n + z * h, one op fewer


class GRUCell(nn.Module):
    """GRU cell with parameters ``weight_ih`` (3D, F), ``weight_hh`` (3D, D), ``bias_ih``, ``bias_hh`` (3D,).

    Initialised like ``torch.nn.GRUCell``: every parameter uniform in :math:`\\pm 1/\\sqrt{D}`.
    """

    def __init__(self, input_size: int, hidden_size: int):
        super().__init__()
        self.input_size = int(input_size)
        self.hidden_size = int(hidden_size)
        self.weight_ih = nn.Parameter(torch.empty(3 * hidden_size, input_size))
        self.weight_hh = nn.Parameter(torch.empty(3 * hidden_size, hidden_size))
        self.bias_ih = nn.Parameter(torch.empty(3 * hidden_size))
        self.bias_hh = nn.Parameter(torch.empty(3 * hidden_size))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.hidden_size)
        for p in (self.weight_ih, self.weight_hh, self.bias_ih, self.bias_hh):
            nn.init.uniform_(p, -bound, bound)

    def project(self, x: Tensor) -> Tensor:
        """``x @ weight_ih.T + bias_ih`` for any leading shape: (..., F) -> (..., 3D)."""
        return F.linear(x, self.weight_ih, self.bias_ih)

    def forward(self, x: Tensor, h: Tensor) -> Tensor:
        """One step: x (B, F), h (B, D) -> (B, D)."""
        return gru_step(self.project(x), h, self.weight_hh, self.bias_hh)

    def extra_repr(self) -> str:
        return f"{self.input_size}, {self.hidden_size}"
