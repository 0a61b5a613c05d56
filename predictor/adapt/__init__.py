"""Online adaptation of a trained predictor to a new person: NRLS-PAA and its baselines.

One interface, :class:`Adaptor` (``predict``, ``update``, ``reset``, ``skipped``), implemented by
:class:`NrlsAdaptor` (the paper's Algorithm 1; dense or block-diagonal P), :class:`RlsAdaptor`
(RLS-PAA on the output layer W^O), :class:`SgdAdaptor`, :class:`AdamAdaptor` and
:class:`NoAdaptor`; :func:`run_stream` evaluates one of them over a stream of episodes
(predict, score, then update, with k-step stacking).

Importing this package does not import torch; the classes load it when they are used.
"""

from __future__ import annotations

from .base import (
    ADAPTORS,
    Adaptor,
    AdaptorError,
    AdaptorState,
    NoAdaptor,
    StateLayoutError,
    TrajectoryJacobian,
    make_adaptor,
)
from .gradient import AdamAdaptor, SgdAdaptor
from .nrls import NrlsAdaptor
from .rls import RlsAdaptor, rls_update
from .select import BLOCKS, DEFAULT_PARAMS, parameter_blocks, select_parameters
from .stream import StreamResult, run_stream

__all__ = [
           "ADAPTORS",
           "BLOCKS",
           "DEFAULT_PARAMS",
           "AdamAdaptor",
           "Adaptor",
           "AdaptorError",
           "AdaptorState",
           "NoAdaptor",
           "NrlsAdaptor",
           "RlsAdaptor",
           "SgdAdaptor",
           "StateLayoutError",
           "StreamResult",
           "TrajectoryJacobian",
           "make_adaptor",
           "parameter_blocks",
           "rls_update",
           "run_stream",
           "select_parameters",
]
