"""Which weights an adaptor changes (name patterns) and how their covariance is split into blocks.

The adapted parameters are chosen with shell-style patterns on ``model.named_parameters()``
names (``fnmatch``, case-sensitive): ``"encoder.weight_hh"``, ``"encoder.*weight_hh*"``,
``"decoder.out.weight"``, or several at once separated by commas. Their values are
concatenated, each flattened row-major, into one vector :math:`\\theta` of n values; a block
is a contiguous slice of :math:`\\theta`.
"""

from __future__ import annotations

from fnmatch import fnmatchcase

import numpy as np

from .base import AdaptorError

__all__ = ["BLOCKS", "DEFAULT_PARAMS", "parameter_blocks", "parse_patterns", "select_parameters"]

#: The paper adapts "the weights of the encoder's hidden layers": the encoder GRU's
#: hidden-to-hidden matrix, 3D x D = 12288 values for D = 64.
DEFAULT_PARAMS = "encoder.weight_hh"

#: How P is split: one dense matrix, or block-diagonal with one block per parameter tensor,
#: per output neuron (row of a weight), per GRU hidden unit (its r, z, n rows), or per gate
#: (the r, z, n thirds of a GRU weight).
BLOCKS = ("dense", "tensor", "neuron", "unit", "gate")

_GRU_NAMES = ("weight_ih", "weight_hh", "bias_ih", "bias_hh")


def parse_patterns(patterns) -> list[str]:
    """``"a,b"`` or ``["a", "b"]`` -> ``["a", "b"]``; raises :class:`AdaptorError` when empty."""
    if isinstance(patterns, str):
        items = [p.strip() for p in patterns.split(",")]
    else:
        try:
            items = [str(p).strip() for p in patterns]
        except TypeError:
            raise AdaptorError(f"params must be a pattern string or a list of patterns; got {patterns!r}") from None
    items = [p for p in items if p]
    if not items:
        raise AdaptorError(f"params must name at least one parameter pattern (e.g. {DEFAULT_PARAMS!r}); "
                           f"got {patterns!r}")
    return items


def select_parameters(model, patterns=DEFAULT_PARAMS) -> list[str]:
    """Names of the model's parameters matched by ``patterns``, in the model's own order.

    Parameters
    ----------
    model : torch.nn.Module
    patterns : str or sequence of str
        fnmatch patterns; a comma-separated string holds several.

    Returns
    -------
    list of str

    Raises
    ------
    AdaptorError
        A pattern matches no parameter (the message lists the model's parameter names).
    """
    items = parse_patterns(patterns)
    names = [name for name, _ in model.named_parameters()]
    chosen = []
    for pattern in items:
        hits = [n for n in names if fnmatchcase(n, pattern)]
        if not hits:
            raise AdaptorError(f"parameter pattern {pattern!r} matches none of the model's parameters; "
                               f"they are: {', '.join(names)}")
        chosen += [n for n in hits if n not in chosen]
    return [n for n in names if n in chosen]


def parameter_blocks(shapes: list[tuple[str, tuple[int, ...]]], block: str) -> list[np.ndarray]:
    """Split the flattened parameter vector into blocks (the diagonal blocks of a decoupled P).

    Parameters
    ----------
    shapes : list of (name, shape)
        The selected parameters in the order they are concatenated into theta.
    block : {"dense", "tensor", "neuron", "unit", "gate"}
        ``dense``: one block of all n values. ``tensor``: one per parameter. ``neuron``: one per
        output neuron, i.e. per row of a weight of shape (out, ...) (a 1-D or 0-D parameter gives one
        block per value). ``unit``: like ``neuron``, but the three gate rows r_j, z_j, n_j of hidden
        unit j of a GRU parameter form one block (D blocks of 3 rows); other parameters as
        ``neuron``. ``gate``: a GRU parameter gives its r, z and n thirds; any other parameter one block.
        A GRU parameter is one named ``weight_ih``, ``weight_hh``, ``bias_ih`` or ``bias_hh`` whose
        first size is divisible by 3.

    Returns
    -------
    list of int64 arrays
        The positions in theta of each block; together they cover 0..n-1 once.
    """
    if block not in BLOCKS:
        raise AdaptorError(f"block must be one of {', '.join(BLOCKS)}; got {block!r}")
    total = 0
    out: list[np.ndarray] = []
    for name, shape in shapes:
        numel = int(np.prod(shape)) if len(shape) else 1
        rows = int(shape[0]) if len(shape) >= 1 else 1
        size = numel // rows if rows else 0
        is_gru = name.rsplit(".", 1)[-1] in _GRU_NAMES and len(shape) >= 1 and rows % 3 == 0
        if block == "tensor":
            out.append(total + np.arange(numel))
        elif block == "neuron" or (block == "unit" and not is_gru):
            out += [total + i * size + np.arange(size) for i in range(rows)]
        elif block == "unit":
            units = rows // 3
            out += [total + np.concatenate([(g * units + j) * size + np.arange(size) for g in range(3)])
                    for j in range(units)]
        elif block == "gate":
            if is_gru:
                third = numel // 3
                out += [total + g * third + np.arange(third) for g in range(3)]
            else:
                out.append(total + np.arange(numel))
        total += numel
    if block == "dense":
        out = [np.arange(total)]
    return [b.astype(np.int64) for b in out if b.size > 0]
