r"""NRLS-PAA: the nonlinear recursive least-squares parameter adaptation of the paper (Algorithm 1).

For the chosen weights :math:`\theta \in \mathbb{R}^n` of a trained network ``f`` and each new
stacked sample (X: the window whose prediction was made k frames ago, Y: its k observed future
positions, 3k values):

.. math::
    \hat Y = f(\theta, X), \quad H = \partial f / \partial \theta\,|_{\theta, X} \;(3k \times n), \\
    K = P H^\top (H P H^\top + r I)^{-1}, \quad
    P \leftarrow \tfrac{1}{\lambda}\,(P - K H P + \epsilon I), \quad
    \theta \leftarrow \theta + K (Y - \hat Y)

with :math:`P_0 = p_0 I` and the paper's :math:`p_0 = 0.01`, :math:`\lambda = 0.999`, :math:`r = 0.95`,
:math:`\epsilon = 0`.

One addition, on by default (``variance_bound=1``; None turns it off): a step that starts with
trace(P)/n above :math:`p_0` is taken with :math:`\lambda = 1`. Forgetting divides all of P by
:math:`\lambda` each step, and the data shrinks it only in the directions it excites, so on a
long stream P winds up: for one block per output neuron of W_hh, its mean diagonal rose from
0.01 to 29 over 8 whole-task episodes of a new synthetic person, and from the 5th episode on the
adapted error was *above* the unadapted one (careful: 2.10-3.04 against 1.65-1.89 cm^2). With the
bound the 8 episodes' error fell by 29.5 % (careful) and 21.6 % (shaky); bounds of 3 p0 and
10 p0 did no better (29.3 / 16.2 % and 23.9 / -5.3 %).

How it is computed (identical in exact arithmetic):
:math:`U = P H^\top` (n x 3k), :math:`S = H U + r I = L L^\top` (Cholesky, float64),
:math:`Z = U L^{-\top}`, so :math:`K (Y - \hat Y) = Z\,L^{-1}(Y - \hat Y)` and
:math:`K H P = Z Z^\top`; P is updated in place by a rank-3k product and no n x n x n product is
ever formed.

Covariance layouts (``block``):

* ``dense`` — the exact algorithm. Up to 2048 parameters P is one matrix; above, only its upper
  triangle is stored, in square tiles, and the update of step t is applied lazily during the pass
  that computes :math:`U = P H^\top` at step t+1, so P is read and written once per step. The
  tiles are split over ``tile_threads`` Python threads (default: one per CPU), each running its
  tiles on one torch thread.
* ``tensor`` / ``neuron`` / ``unit`` / ``gate`` — block-diagonal P (decoupled EKF, Puskorius &
  Feldkamp 1991): one block per parameter tensor, per output neuron (row of a weight), per GRU
  hidden unit (its r, z and n rows together) or per GRU gate. The gain of
  each block uses the full innovation :math:`S = r I + \sum_b H_b P_b H_b^\top`, so with a single
  block it is exactly the dense algorithm. Blocks of equal size are updated as one batch.

Precision (``dtype="auto"``): a covariance part with at most 4096 stored entries (dense P of up
to 64 parameters) is kept in float64 (it matches the float64 reference to 1e-9); a larger one in
float32 (dense 12288: 75M entries in the triangle, 302 MB instead of 604 MB; the 192 neuron blocks
of W_hh: 786K entries; W^O's 192 x 192, where float32 takes 0.9 instead of 1.0 ms per update),
which halves the memory traffic and the arithmetic that bound the update, while the innovation S,
its Cholesky factor and the weight increment stay in float64. Rounding asymmetry is removed by
symmetrising: every step for parts of up to 4096 entries, every 16 steps for larger ones (W^O's
192 x 192 P, the 192 neuron blocks of W_hh, the tiled diagonal; the tiled off-diagonal is
symmetric by construction).
"""

from __future__ import annotations

import concurrent.futures
import functools
import itertools

from ..config import usable_cpus
from .base import Adaptor, AdaptorError, _check_positive, as_observed, as_window, out_of_reach
from .select import BLOCKS, DEFAULT_PARAMS, parameter_blocks

__all__ = ["DEFAULTS", "TILED_ABOVE", "NrlsAdaptor"]

#: The paper's settings (Sec. IV-B), and our bound on P's mean variance (None: the paper's algorithm).
DEFAULTS = {"p0": 0.01, "forgetting_factor": 0.999, "measurement_noise": 0.95, "epsilon": 0.0,
            "variance_bound": 1.0}

#: A covariance block larger than this many parameters is stored as the tiled upper triangle.
TILED_ABOVE = 2048

#: A covariance part with at most this many stored entries is float64 under dtype="auto".
FLOAT64_MAX_ENTRIES = 1 << 12

#: ``symmetrize=True`` symmetrises a covariance part with at most this many entries after every
#: update, a larger one every :data:`SYMMETRIZE_EVERY_LARGE` updates: symmetrising reads and
#: writes all of P (1.2 ms for the 192 neuron blocks of W_hh, as much as the rest of the update;
#: 0.05 ms for W^O's 192 x 192, a twentieth of its 1 ms budget),
#: while the asymmetry it removes is at the rounding level (the update Z Z^T is one product).
SYMMETRIZE_EVERY_STEP_MAX = 1 << 12
SYMMETRIZE_EVERY_LARGE = 16


def _finite(t) -> bool:
    """True when every entry of ``t`` is finite: one sum, which any NaN or inf makes non-finite.

    (Also False when finite entries sum past the float range, ~1e38 in float32: such a step is
    refused too.) Four times cheaper than ``isfinite(t).all()`` on the 184K entries of a k=5 Jacobian.
    """
    import torch

    return bool(torch.isfinite(t.sum()))


@functools.cache
def _pool(workers: int):
    """A thread pool shared by all tiled blocks (the tiles of one pass are split over it)."""
    return concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="nrls-tiles")


def _resolve_dtype(dtype: str, entries: int):
    import torch

    if dtype == "float64" or (dtype == "auto" and entries <= FLOAT64_MAX_ENTRIES):
        return torch.float64
    return torch.float32


class _BatchedBlocks:
    """``nb`` diagonal blocks of the same size ``s``: P is (nb, s, s), updated as one batch.

    ``index`` (nb, s) holds each block's positions in theta.
    """

    def __init__(self, indices: list, p0: float, dtype: str):
        import numpy as np
        import torch

        nb, s = len(indices), len(indices[0])
        self.dtype = _resolve_dtype(dtype, nb * s * s)
        index = np.stack(indices)  # (nb, s)
        self.index = torch.from_numpy(index)
        self.start = int(index[0, 0])
        # one slice of theta, in order: take the columns by reshaping a slice instead of gathering them
        self.contiguous = bool((index.reshape(-1) == self.start + np.arange(nb * s)).all())
        self.p0 = float(p0)
        self.P = torch.eye(s, dtype=self.dtype).mul_(self.p0).expand(nb, s, s).clone()  # (nb, s, s)
        self._sym = torch.empty_like(self.P)
        self.commits = 0

    @property
    def nbytes(self) -> int:
        return self.P.numel() * self.P.element_size()

    def take(self, H):
        """H (m, n) -> this part's columns as (nb, m, s)."""
        nb, s = self.index.shape
        if self.contiguous:
            Hc = H[:, self.start:self.start + nb * s].reshape(H.shape[0], nb, s)  # (m, nb, s)
        else:
            Hc = H[:, self.index]  # (m, nb, s)
        return Hc.transpose(0, 1).to(self.dtype)  # (nb, m, s)

    def project(self, Hb):
        """U_b = P_b H_b^T (nb, s, m) and this part's share of S, sum_b H_b U_b (m, m)."""
        nb, m, s = Hb.shape
        U = self.P @ Hb.transpose(1, 2)  # (nb, s, m)
        HU = Hb.transpose(0, 1).reshape(m, nb * s) @ U.reshape(nb * s, m)  # (m, m): one product, not nb
        return U, HU

    def scatter(self, delta, d) -> None:
        """delta (n,) += this part's update d (nb, s)."""
        delta[self.index.reshape(-1)] = d.reshape(-1).to(delta.dtype)

    @property
    def entries(self) -> int:
        return self.P.numel()

    def commit(self, Z, lam: float, eps: float, every: int) -> None:
        """P_b <- (P_b - Z_b Z_b^T + eps I) / lam, in place; Z (nb, s, m); symmetrise every ``every`` commits."""
        self.P.baddbmm_(Z, Z.transpose(1, 2), beta=1.0 / lam, alpha=-1.0 / lam)
        if eps:
            self.P.diagonal(dim1=-2, dim2=-1).add_(eps / lam)
        self.commits += 1
        if every and self.commits % every == 0:
            import torch

            torch.add(self.P, self.P.transpose(1, 2), out=self._sym)  # exactly symmetric: a + b == b + a
            torch.mul(self._sym, 0.5, out=self.P)

    def flush(self) -> None:
        pass

    def blocks(self):
        return list(self.P.unbind(0))


class _TiledBlock:
    """One large block of size ``s`` stored as the tiles (i <= j) of its upper triangle.

    The update of a step is kept as its factor Z (``pending``) and applied tile by tile during the
    next :meth:`project`, which multiplies each freshly updated tile (still in cache) into
    :math:`U = P H^\\top`: one read and one write of the triangle per step.
    """

    def __init__(self, index, p0: float, dtype: str, tile: int, threads: int | None):
        import numpy as np
        import torch

        s = len(index)
        start = int(index[0])
        self.index = torch.from_numpy(np.asarray(index))
        self.contiguous = bool((np.asarray(index) == start + np.arange(s)).all())
        bounds = list(range(0, s, tile)) + [s]
        self.bounds = list(itertools.pairwise(bounds))
        nt = len(self.bounds)
        self.dtype = _resolve_dtype(dtype, sum((b - a) * (d - c) for i, (a, b) in enumerate(self.bounds)
                                               for (c, d) in self.bounds[i:]))
        self.start, self.size, self.p0 = int(start), s, float(p0)
        self.threads = threads
        self.tiles = []  # (i, j, tensor (rows of tile i, columns of tile j))
        for i in range(nt):
            a, b = self.bounds[i]
            for j in range(i, nt):
                c, d = self.bounds[j]
                t = torch.zeros(b - a, d - c, dtype=self.dtype)
                if i == j:
                    t.diagonal().fill_(self.p0)
                self.tiles.append((i, j, t))
        self.pending = None  # (Z (s, m), lam, eps, symmetrise every) of the last accepted step
        self.commits = 0
        self.due = False  # a symmetrisation a flush put off until the next pass's products
        self.entries = sum(t.numel() for _, _, t in self.tiles)

    @property
    def nbytes(self) -> int:
        return sum(t.numel() * t.element_size() for _, _, t in self.tiles)

    def take(self, H):
        if self.contiguous:
            return H[:, self.start:self.start + self.size].to(self.dtype)  # (m, s)
        return H[:, self.index].to(self.dtype)  # (m, s)

    def _run(self, part, HT, pend):
        """Apply the pending update to the tiles of ``part``; return their share of U (s, m)."""
        import torch

        U = torch.zeros(self.size, 0 if HT is None else HT.shape[1], dtype=self.dtype)
        if pend is not None:
            Z, ZT, lam, eps = pend
        for i, j, B in part:
            a, b = self.bounds[i]
            c, d = self.bounds[j]
            if pend is not None:
                B.addmm_(Z[a:b], ZT[:, c:d], beta=1.0 / lam, alpha=-1.0 / lam)  # P_ij <- (P_ij - Z_i Z_j^T) / lam
                if i == j and eps:
                    B.diagonal().add_(eps / lam)
            if HT is not None:
                U[a:b].addmm_(B, HT[c:d])  # U_i += P_ij H_j^T
                if i != j:
                    U[c:d].addmm_(B.T, HT[a:b])  # U_j += P_ij^T H_i^T  (P_ji = P_ij^T)
        return U

    def _run_alone(self, part, HT, pend):
        """:meth:`_run` on a worker thread, with one torch thread."""
        import torch

        torch.set_num_threads(1)  # per thread: the caller's setting is not changed
        return self._run(part, HT, pend)

    def _pass(self, HT):
        import torch

        pend = None
        every = 0
        if self.pending is not None:
            Z, lam, eps, every = self.pending
            pend = (Z, Z.T.contiguous(), lam, eps)
        workers = min(self.threads or usable_cpus(), len(self.tiles))
        if workers > 1:
            # Each tile product is too thin (16 columns) for torch's own threads to share it;
            # whole tiles handed to one thread each run ~1.7x faster on 2 cores.
            parts = [self.tiles[w::workers] for w in range(workers)]
            U = torch.stack(list(_pool(workers).map(self._run_alone, parts, [HT] * workers, [pend] * workers))).sum(0)
        else:
            U = self._run(self.tiles, HT, pend)
        if pend is not None:
            self.pending = None
            self.due = self.due or (bool(every) and self.commits % every == 0)
        if self.due and HT is not None:  # after the products, as in a stream that never flushed
            self._symmetrize_diagonal()
            self.due = False
        return U

    def _symmetrize_diagonal(self) -> None:
        import torch

        for i, j, B in self.tiles:
            if i == j:
                B.copy_(torch.add(B, B.T).mul_(0.5))

    def project(self, Hc):
        """U = P H^T (s, m) after applying the pending update, and H U (m, m)."""
        import torch

        m = Hc.shape[0]
        width = -(-m // 16) * 16 if m > 8 else m  # 15 -> 16 columns: MKL's thin products run ~10 % faster
        HT = torch.zeros(self.size, width, dtype=Hc.dtype)
        HT[:, :m] = Hc.T
        U = self._pass(HT)[:, :m]
        return U, Hc @ U

    def scatter(self, delta, d) -> None:
        if self.contiguous:
            delta[self.start:self.start + self.size] = d.to(delta.dtype)
        else:
            delta[self.index] = d.to(delta.dtype)

    def commit(self, Z, lam: float, eps: float, every: int) -> None:
        self.pending = (Z, float(lam), float(eps), int(every))
        self.commits += 1

    def flush(self) -> None:
        """Apply the pending update now (so the stored tiles are P)."""
        if self.pending is not None:
            self._pass(None)

    def matrix(self):
        """The full (s, s) matrix P (for inspection and tests; allocates s^2 entries)."""
        import torch

        self.flush()
        P = torch.empty(self.size, self.size, dtype=self.dtype)
        for i, j, B in self.tiles:
            a, b = self.bounds[i]
            c, d = self.bounds[j]
            P[a:b, c:d] = torch.add(B, B.T).mul_(0.5) if i == j and self.due else B  # as the next pass leaves it
            if i != j:
                P[c:d, a:b] = B.T
        return P

    def blocks(self):
        return [self.matrix()]


class NrlsAdaptor(Adaptor):
    r"""NRLS-PAA (Algorithm 1 of the paper) on any chosen weights, with dense or block-diagonal P.

    Parameters
    ----------
    model : torch.nn.Module
        The trained predictor (deep-copied).
    params : str or list of str
        Name patterns of the adapted weights (see :mod:`predictor.adapt.select`); default the
        encoder GRU's hidden-to-hidden weights, as in the paper.
    block : {"dense", "tensor", "neuron", "unit", "gate"}
        Covariance layout (see the module notes and :func:`~predictor.adapt.select.parameter_blocks`).
        ``dense`` is the exact algorithm.
    p0 : float > 0
        :math:`P_0 = p_0 I`.
    forgetting_factor : float in (0, 1]
        :math:`\lambda`.
    measurement_noise : float > 0
        :math:`r`, the variance of the approximation error, in ``output_scale`` units squared (cm^2).
    epsilon : float >= 0
        :math:`\epsilon`, added to P's diagonal each step (keeps P from collapsing).
    variance_bound : float > 0 or None
        Bound on P's mean diagonal trace(P)/n, as a multiple of p0 (default 1: P's mean variance
        never exceeds its initial one): a step that starts above it is taken with
        :math:`\lambda = 1`, so P cannot grow. None is the paper's algorithm, literally: there the
        directions of :math:`\theta` that the data hardly excites grow as :math:`\lambda^{-t}`
        (covariance windup: x150 after 5000 steps at 0.999) until the updates turn the error up
        on a long stream (see the module notes).
    output_scale : float
        Positions are multiplied by it before errors are formed (100: centimetres).
    dtype : {"auto", "float32", "float64"}
        Precision of P (see the module notes).
    symmetrize : bool or int
        Symmetrise P: True every update for small parts and every 16 updates for large ones (see
        :data:`SYMMETRIZE_EVERY_STEP_MAX`), an integer every that many updates, False never.
    tile : int
        Tile size of the triangle storage of a dense block above :data:`TILED_ABOVE` parameters.
    tile_threads : int or None
        Python threads over which the tiles of that storage are split (each runs its tiles on one
        torch thread, whatever torch's own setting: the per-frame work around it is fastest on
        one); None: the CPUs this process may use.
    compile : bool
        Build the Jacobian with ``torch.compile`` (see :class:`~predictor.adapt.base.TrajectoryJacobian`).
    intention : {"adapted", "trained"}
        Which weights give the intention probabilities (see :class:`~predictor.adapt.base.Adaptor`).

    Attributes
    ----------
    names : list of str
        The adapted parameters. ``n`` their total size.
    skipped, updates : int
    """

    name = "nrls"

    def __init__(self, model, *, params=DEFAULT_PARAMS, block: str = "dense", p0: float = DEFAULTS["p0"],
                 forgetting_factor: float = DEFAULTS["forgetting_factor"],
                 measurement_noise: float = DEFAULTS["measurement_noise"], epsilon: float = DEFAULTS["epsilon"],
                 variance_bound: float | None = DEFAULTS["variance_bound"],
                 output_scale: float = 100.0, dtype: str = "auto", symmetrize: bool | int = True, tile: int = 512,
                 tile_threads: int | None = None, compile: bool = False, intention: str = "adapted"):
        if block not in BLOCKS:
            raise AdaptorError(f"block must be one of {', '.join(BLOCKS)}; got {block!r}")
        if dtype not in ("auto", "float32", "float64"):
            raise AdaptorError(f"dtype must be auto, float32 or float64; got {dtype!r}")
        self.p0 = _check_positive("p0", p0)
        self.forgetting_factor = _check_positive("forgetting_factor", forgetting_factor, upper=1.0)
        self.measurement_noise = _check_positive("measurement_noise", measurement_noise)
        self.epsilon = _check_positive("epsilon", epsilon, allow_zero=True)
        self.variance_bound = None if variance_bound is None else _check_positive("variance_bound", variance_bound)
        if not isinstance(tile, int) or isinstance(tile, bool) or tile < 1:
            raise AdaptorError(f"tile must be an integer >= 1; got {tile!r}")
        if tile_threads is not None and (not isinstance(tile_threads, int) or isinstance(tile_threads, bool)
                                         or tile_threads < 1):
            raise AdaptorError(f"tile_threads must be an integer >= 1 or None; got {tile_threads!r}")
        super().__init__(model, output_scale=output_scale, intention=intention)
        self.block = block
        self.cov_dtype = dtype
        if not isinstance(symmetrize, (bool, int)) or (not isinstance(symmetrize, bool) and symmetrize < 1):
            raise AdaptorError(f"symmetrize must be True, False or an integer >= 1 (every that many updates); "
                               f"got {symmetrize!r}")
        self.symmetrize = symmetrize
        self.tile = tile
        self.tile_threads = tile_threads
        self._adapt_weights(params, compile=compile)
        self._eye: dict = {}  # m -> identity (m, m), float64
        self._reset_state()

    # ----------------------------------------------------------------- state
    def _reset_state(self) -> None:
        blocks = parameter_blocks(self.jacobian.shapes, self.block)
        by_size: dict[int, list] = {}
        self.parts = []
        for index in blocks:
            if index.size > TILED_ABOVE:
                self.parts.append(_TiledBlock(index, self.p0, self.cov_dtype, self.tile, self.tile_threads))
            else:
                by_size.setdefault(int(index.size), []).append(index)
        for indices in by_size.values():
            self.parts.append(_BatchedBlocks(indices, self.p0, self.cov_dtype))
        self.block_count = len(blocks)
        self._trace = self.p0 * self.n  # trace(P), kept by the updates (for variance_bound)
        self.unforgetting = 0  # steps taken with lambda = 1 because of variance_bound

    @property
    def P_bytes(self) -> int:
        """Memory held by the covariance (bytes)."""
        return sum(p.nbytes for p in self.parts)

    def covariance(self):
        """P as a dense (n, n) float64 tensor (block-diagonal for the decoupled layouts). For small n."""
        import torch

        P = torch.zeros(self.n, self.n, dtype=torch.float64)
        for part in self.parts:
            if isinstance(part, _TiledBlock):
                idx = part.index
                P[idx[:, None], idx[None, :]] = part.matrix().double()
            else:
                for idx, blk in zip(part.index, part.blocks()):
                    P[idx[:, None], idx[None, :]] = blk.double()
        return P

    def describe(self) -> dict:
        return {**super().describe(), "params": ",".join(self.names), "n": self.n, "block": self.block,
                "blocks": self.block_count, "p0": self.p0, "forgetting_factor": self.forgetting_factor,
                "measurement_noise": self.measurement_noise, "epsilon": self.epsilon,
                "variance_bound": self.variance_bound, "output_scale": self.output_scale, "P_bytes": self.P_bytes}

    # ---------------------------------------------------------------- update
    def update(self, history_window, observed_future_k, mask=None) -> bool:
        """One step of Algorithm 1 on the stacked sample (window, its first k observed positions)."""
        x, m = as_window(history_window, mask, dtype=self.dtype)
        y = as_observed(observed_future_k, dtype=self.dtype)
        if out_of_reach(x, y):
            return self._skip()
        k = y.shape[0]
        H, y_hat = self.jacobian(x, m, k)  # (3k, n), (3k,)
        err = (y.reshape(-1) * self.output_scale - y_hat).double()  # (3k,) Y - Y_hat
        if not _finite(err.sum() + H.sum()):
            return self._skip()
        return self._step(H, err)

    def _step(self, H, err) -> bool:
        """Gain, covariance and weight update for a Jacobian H (m, n) and an error (m,) (float64)."""
        import torch

        lam, r, eps = self.forgetting_factor, self.measurement_noise, self.epsilon
        if self.variance_bound is not None and self._trace > self.variance_bound * self.p0 * self.n:
            lam = 1.0  # P's mean variance is at the bound: no forgetting this step (P cannot grow)
        m = H.shape[0]
        eye = self._eye.get(m)
        if eye is None:
            eye = self._eye[m] = torch.eye(m, dtype=torch.float64)
        S = eye * r  # (m, m) innovation covariance H P H^T + r I
        projected = []
        for part in self.parts:
            U, HU = part.project(part.take(H))
            projected.append(U)
            S += HU.double()
        L, info = torch.linalg.cholesky_ex(S)
        if int(info) != 0:  # S is not positive definite (a NaN in S reaches Z and is caught below)
            return self._skip()
        L_inv = torch.linalg.solve_triangular(L, eye, upper=False)  # (m, m)
        v = L_inv @ err  # (m,) L^-1 (Y - Y_hat)
        delta = torch.zeros(self.n, dtype=torch.float64)
        factors = []
        for part, U in zip(self.parts, projected):
            Z = U @ L_inv.T.to(part.dtype)  # (.., s, m) = U L^-T: K H P = Z Z^T
            part.scatter(delta, Z @ v.to(part.dtype))  # K (Y - Y_hat) = Z L^-1 (Y - Y_hat)
            factors.append(Z)
        # one check for all: delta, every factor Z, and the new weights theta + delta in the model's own dtype
        # (a float32 weight overflows to inf where its float64 sum would not)
        theta = self.jacobian.flat()
        check = (theta + delta.to(theta.dtype)).sum().double() + delta.sum()
        if not _finite(check + sum(Z.sum().double() for Z in factors)):
            return self._skip()
        for part, Z in zip(self.parts, factors):
            part.commit(Z, lam, eps, self._symmetrize_every(part))
        # trace(P) after the step, without reading P: (trace - ||Z||_F^2 + eps n) / lam
        self._trace = (self._trace - sum(float(torch.dot(Z.reshape(-1), Z.reshape(-1))) for Z in factors)
                       + eps * self.n) / lam
        if lam != self.forgetting_factor:
            self.unforgetting += 1
        self.jacobian.apply(delta)
        self._accepted()
        return True

    def _layout(self) -> dict:
        return {**super()._layout(), "block": self.block,
                "tile": self.tile if any(isinstance(p, _TiledBlock) for p in self.parts) else None}

    def _get_state(self) -> tuple[dict, dict]:
        """P, part by part (a tiled block as the row-major tiles of its triangle, end to end), and its trace."""
        import torch

        self.flush()
        tensors = {}
        for i, part in enumerate(self.parts):
            tensors[f"P{i}"] = (torch.cat([t.reshape(-1) for _, _, t in part.tiles])
                                if isinstance(part, _TiledBlock) else part.P.clone())
        return tensors, self._counters()

    def _state_template(self) -> tuple[dict, dict]:
        shapes = {f"P{i}": (part.entries,) if isinstance(part, _TiledBlock) else tuple(part.P.shape)
                  for i, part in enumerate(self.parts)}
        return shapes, self._counters()

    def _counters(self) -> dict:
        counters = {"trace": self._trace, "unforgetting": self.unforgetting}
        for i, part in enumerate(self.parts):
            counters[f"commits{i}"] = part.commits
            if isinstance(part, _TiledBlock):
                counters[f"due{i}"] = int(part.due)
        return counters

    def _set_state(self, tensors: dict, counters: dict) -> None:
        for i, part in enumerate(self.parts):
            P = tensors[f"P{i}"]
            if isinstance(part, _TiledBlock):
                at = 0
                for _, _, t in part.tiles:
                    t.copy_(P[at:at + t.numel()].view(t.shape))
                    at += t.numel()
                part.due = bool(counters[f"due{i}"])
            else:
                part.P.copy_(P)
            part.commits = int(counters[f"commits{i}"])
        self._trace = float(counters["trace"])
        self.unforgetting = int(counters["unforgetting"])

    def _symmetrize_every(self, part) -> int:
        if self.symmetrize is False:
            return 0
        if self.symmetrize is True:
            return 1 if part.entries <= SYMMETRIZE_EVERY_STEP_MAX else SYMMETRIZE_EVERY_LARGE
        return int(self.symmetrize)

    def flush(self) -> None:
        """Apply any lazily kept covariance update (only the tiled dense layout keeps one)."""
        for part in self.parts:
            part.flush()
