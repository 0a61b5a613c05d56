r"""A NumPy mirror of :class:`~predictor.model.MultiTaskPredictor` for one window at a time.

Online, every frame runs the network on a single window, and the k-step adaptation needs the
Jacobian of the first k predicted positions in the adapted weights. At batch 1 the work is a few
hundred tiny operations, so the cost is the per-operation overhead: about 1-4 us per torch call
against 0.3-1.6 us per NumPy call, and ``torch.func`` adds its own. This module computes the
same numbers with NumPy:

* :meth:`NumpyMirror.predict` — the trajectory and the intention probabilities of one window;
* :meth:`NumpyMirror.jacobian` — :math:`f(\theta, X) = s\,[\hat y_1; \dots; \hat y_k]` and
  :math:`H = \partial f / \partial \theta` (3k x n) by a hand-written reverse pass, vectorised
  over the 3k output rows.

The reverse pass uses that a GRU step's gradients are element-wise multiples of the incoming
gradient :math:`\bar h`: with :math:`a = W_{ih} x + b_{ih}` and :math:`b = W_{hh} h + b_{hh}`
split in their r, z, n thirds,

.. math::
    \bar a_n = \bar h\,(1-z)(1-n^2), \quad \bar a_r = \bar a_n\, b_n\, r(1-r), \quad
    \bar a_z = \bar h\,(h-n)\,z(1-z), \\
    \bar b = [\bar a_r, \bar a_z, \bar a_n r], \quad \bar h_{\text{prev}} = \bar h z + \bar b\, W_{hh}

so each step's factors are formed once in the forward pass and a backward step is two products.
The weight gradients of every step are gathered and contracted at the end:
:math:`\bar W_{hh} = \sum_t \bar b_t^\top h_{t-1}`, one matrix product per weight.

Supported: the ``dot`` and ``general`` attention scores, both outputs (velocity, position), both
input frames, masks; the weights of the encoder, the decoder, its output layer W^O and the
attention. :func:`supports` says whether a model and a weight selection are covered (the
``cosine`` score and the intention head's weights are not: those use ``torch.func``).
"""

from __future__ import annotations

import numpy as np

from .attention import NEG_INF

__all__ = ["JACOBIAN_PARAMS", "NumpyMirror", "supports"]

#: Weights whose Jacobian the reverse pass computes.
JACOBIAN_PARAMS = (
    "encoder.weight_ih", "encoder.weight_hh", "encoder.bias_ih", "encoder.bias_hh",
    "attention.weight",
    "decoder.weight_ih", "decoder.weight_hh", "decoder.bias_ih", "decoder.bias_hh", "decoder.out.weight",
)
_ENCODER = frozenset(JACOBIAN_PARAMS[:4])


def supports(model, names=()) -> bool:
    """True when ``model`` is a predictor this mirror reproduces and ``names`` are all weights it differentiates."""
    from .model import MultiTaskPredictor

    if not isinstance(model, MultiTaskPredictor):
        return False
    cfg = model.config
    if cfg.score not in ("dot", "general") or cfg.n_features != 6:
        return False
    return all(n in JACOBIAN_PARAMS for n in names) and (not names or cfg.mode != "intention")


def _softmax(s):
    e = np.exp(s - s.max())
    return e / e.sum()


def _contract(g, v):
    """sum_s g[s] (m, R) outer v[s] (C,) for each of the m rows: g (S, m, R), v (S, C) -> (m, R, C).

    One matrix product in torch: NumPy's BLAS here may split it over threads the caller did not grant.
    """
    import torch

    S, m, R = g.shape
    out = torch.from_numpy(np.ascontiguousarray(g)).reshape(S, m * R).T @ torch.from_numpy(np.ascontiguousarray(v))
    return out.numpy().reshape(m, R, v.shape[1])


class _Gru:
    """The saved values of a run of GRU steps and their backward factors (see the module notes)."""

    def __init__(self, D: int, steps: int, dtype):
        self.D = D
        self.h_prev = np.empty((steps, D), dtype)
        self.b = np.empty((steps, 3 * D), dtype)  # W_hh h + b_hh
        self.g = np.empty((steps, 3 * D), dtype)  # r, z, n

    def step(self, t: int, a, h, W_hh, b_hh):
        """One step: a (3D,) projected input, h (D,) -> h' (D,), saving what the backward pass needs."""
        D, D2 = self.D, 2 * self.D
        self.h_prev[t] = h
        b, g = self.b[t], self.g[t]
        np.matmul(W_hh, h, out=b)
        b += b_hh
        rz = g[:D2]
        np.add(a[:D2], b[:D2], out=rz)
        rz *= 0.5
        np.tanh(rz, out=rz)  # sigmoid(u) = (1 + tanh(u / 2)) / 2
        rz += 1.0
        rz *= 0.5
        n = g[D2:]
        np.multiply(rz[:D], b[D2:], out=n)
        n += a[D2:]
        np.tanh(n, out=n)
        return n + rz[D:] * (h - n)

    @property
    def r(self):
        return self.g[:, :self.D]

    @property
    def z(self):
        return self.g[:, self.D:2 * self.D]

    @property
    def n(self):
        return self.g[:, 2 * self.D:]

    def factors(self):
        """Fa, Fb (steps, 3, D): the gradients of a and b are ``h_bar[:, None, :] * F[t]``."""
        r, z, n = self.r, self.z, self.n
        f_n = (1.0 - z) * (1.0 - n * n)
        f_r = f_n * self.b[:, 2 * self.D:] * r * (1.0 - r)
        f_z = (self.h_prev - n) * z * (1.0 - z)
        return np.stack([f_r, f_z, f_n], axis=1), np.stack([f_r, f_z, f_n * r], axis=1)


class NumpyMirror:
    """Batch-1 forward and Jacobian of a :class:`~predictor.model.MultiTaskPredictor` in NumPy.

    It computes in the model's precision (float32 or float64). The weights are read from the
    model (converted once and re-read only when a parameter has been changed in place: torch
    counts every in-place change), so the mirror follows an adaptor that updates them.

    Parameters
    ----------
    model : MultiTaskPredictor
        With a ``dot`` or ``general`` attention score (see :func:`supports`).
    """

    def __init__(self, model):
        if not supports(model):
            raise ValueError("NumpyMirror covers MultiTaskPredictor models with a dot or general attention score")
        self.model = model
        self.config = model.config
        self._params = dict(model.named_parameters())
        self._cache: dict[str, tuple[int, np.ndarray]] = {}
        self.dtype = np.float64 if next(model.parameters()).dtype.itemsize == 8 else np.float32

    def _w(self, name: str) -> np.ndarray:
        p = self._params[name]
        hit = self._cache.get(name)
        if hit is None or hit[0] != p._version:
            hit = self._cache[name] = (p._version, p.detach().numpy().astype(self.dtype))
        return hit[1]

    def _buffers(self):
        m = self.model
        return (m.input_mean.detach().numpy().astype(self.dtype), m.input_std.detach().numpy().astype(self.dtype))

    # ------------------------------------------------------------------ forward
    def _forward(self, history, mask, steps: int):
        cfg = self.config
        D = cfg.hidden
        dt = self.dtype
        hist = np.asarray(history, dtype=dt)
        mean, std = self._buffers()
        last = hist[-1, :3].copy()
        feats = hist.copy()
        if cfg.input_frame == "relative":
            feats[:, :3] -= last
        x = (feats - mean) / std  # (T, 6)
        keep = None if mask is None else np.asarray(mask, dtype=bool)
        if keep is not None:
            x[~keep] = 0.0
        T = x.shape[0]
        a = x @ self._w("encoder.weight_ih").T + self._w("encoder.bias_ih")  # (T, 3D)
        W_hh, b_hh = self._w("encoder.weight_hh"), self._w("encoder.bias_hh")
        enc_gru = _Gru(D, T, dt)
        enc = np.empty((T, D), dt)
        h = np.zeros(D, dt)
        for t in range(T):
            h_next = enc_gru.step(t, a[t], h, W_hh, b_hh)
            if keep is None or keep[t]:
                h = h_next
            enc[t] = h
        out = {"x": x, "enc": enc, "enc_gru": enc_gru, "keep": keep, "last": last, "std": std, "mean": mean}
        if cfg.mode == "intention" or steps == 0:
            out["steps"] = np.zeros((0, 3), dt)
            out["dec"] = np.zeros((0, D), dt)
            return out
        general = cfg.score == "general"
        W_a = self._w("attention.weight") if general else None
        W_ih, b_ih = self._w("decoder.weight_ih"), self._w("decoder.bias_ih")
        W_hhd, b_hhd = self._w("decoder.weight_hh"), self._w("decoder.bias_hh")
        W_o = self._w("decoder.out.weight")
        y = hist[-1, 3:] / std[3:] if cfg.output == "velocity" else x[-1, :3].copy()
        dec_gru = _Gru(D, steps, dt)
        weights, queries, inputs = np.empty((steps, T), dt), np.empty((steps, D), dt), np.empty((steps, 3 + D), dt)
        ys, dec = np.empty((steps, 3), dt), np.empty((steps, D), dt)
        a_j = np.empty(3 * D, dt)
        for j in range(steps):
            q = queries[j]
            if general:
                np.matmul(h, W_a, out=q)
            else:
                q[:] = h
            s = enc @ q  # (T,)
            if keep is not None:
                s[~keep] = NEG_INF
            w = weights[j]
            np.subtract(s, s.max(), out=w)
            np.exp(w, out=w)
            w /= w.sum()
            inp = inputs[j]  # [y_{j-1}; c_j]
            inp[:3] = y
            np.matmul(w, enc, out=inp[3:])
            np.matmul(W_ih, inp, out=a_j)
            a_j += b_ih
            h = dec[j] = dec_gru.step(j, a_j, h, W_hhd, b_hhd)
            y = ys[j]
            np.matmul(W_o, h, out=y)
        out.update(dec_gru=dec_gru, weights=weights, queries=queries, inputs=inputs, steps=ys, dec=dec)
        return out

    def _trajectory(self, out) -> np.ndarray:
        cfg = self.config
        ys, std, last = out["steps"], out["std"], out["last"]
        if cfg.output == "velocity":
            return last + np.cumsum(ys * std[3:], axis=0)
        traj = ys * std[:3] + out["mean"][:3]
        return traj + last if cfg.input_frame == "relative" else traj

    def predict(self, history, mask=None) -> tuple[np.ndarray, np.ndarray]:
        """Trajectory (H, 3) metres and intention probabilities (K,) of one window (T, 6) (mask (T,) or None)."""
        cfg = self.config
        out = self._forward(history, mask, cfg.horizon)
        if cfg.mode == "intention":
            traj = np.repeat(out["last"][None], cfg.horizon, axis=0)
        else:
            traj = self._trajectory(out)
        if cfg.mode == "trajectory":
            return traj, np.full(self.model.num_actions, 1.0 / self.model.num_actions)
        pooled = [self._pool("pool_encoder.query", out["enc"], out["keep"])]
        if cfg.mode == "multi":
            pooled.append(self._pool("pool_decoder.query", out["dec"], None))
        hidden = np.maximum(self._w("classifier.fc1.weight") @ np.concatenate(pooled) + self._w("classifier.fc1.bias"),
                            0.0)
        logits = self._w("classifier.fc2.weight") @ hidden + self._w("classifier.fc2.bias")
        return traj, _softmax(logits)

    def _pool(self, name: str, states, keep):
        s = states @ self._w(name)
        if keep is not None:
            s = np.where(keep, s, NEG_INF)
        return _softmax(s) @ states

    def evaluate(self, history, mask, k: int, scale: float) -> np.ndarray:
        """f(theta, X) = scale * the first k positions, flattened: (3k,)."""
        return self._trajectory(self._forward(history, mask, k)).reshape(-1) * scale

    # ------------------------------------------------------------------ reverse pass
    def jacobian(self, history, mask, k: int, names, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """``(H, y_hat)``: H (3k, n) of the named weights (flattened row-major, in order) and y_hat (3k,)."""
        cfg = self.config
        out = self._forward(history, mask, k)
        y_hat = self._trajectory(out).reshape(-1) * scale
        m = 3 * k
        std, enc = out["std"], out["enc"]
        T, D = enc.shape
        # d f / d y_j for every output row: (m, k, 3)
        g = np.eye(m, dtype=self.dtype).reshape(m, k, 3) * scale
        if cfg.output == "velocity":
            dy_out = np.cumsum(g[:, ::-1], axis=1)[:, ::-1] * std[3:]
        else:
            dy_out = g * std[:3]
        general = cfg.score == "general"
        W_a = self._w("attention.weight") if general else None
        W_ih, W_hhd, W_o = self._w("decoder.weight_ih"), self._w("decoder.weight_hh"), self._w("decoder.out.weight")
        fa, fb = out["dec_gru"].factors()
        z_dec = out["dec_gru"].z
        weights, queries = out["weights"], out["queries"]
        dt = self.dtype
        dys, das, dbs, dss, dcs, dqs = (np.empty((k, m) + s, dt) for s in ((3,), (3 * D,), (3 * D,), (T,), (D,), (D,)))
        dh = np.zeros((m, D), dt)
        dy_in = np.zeros((m, 3), dt)
        for j in range(k - 1, -1, -1):
            dy = dy_out[:, j] + dy_in  # (m, 3)
            dh = dh + dy @ W_o
            da, db = das[j], dbs[j]
            np.multiply(dh[:, None, :], fa[j], out=da.reshape(m, 3, D))
            np.multiply(dh[:, None, :], fb[j], out=db.reshape(m, 3, D))
            dinp = da @ W_ih  # (m, 3 + D)
            dy_in, dc = dinp[:, :3], dinp[:, 3:]
            w = weights[j]
            dw = dc @ enc.T  # (m, T)
            ds = w * (dw - (dw @ w)[:, None])  # softmax backward
            dq = ds @ enc  # (m, D) gradient of the score's query q
            dh = dh * z_dec[j] + db @ W_hhd + (dq @ W_a.T if general else dq)
            dys[j], dss[j], dcs[j], dqs[j] = dy, ds, dc, dq
        grads = {}
        wanted = set(names)
        dec_gru = out["dec_gru"]
        if "decoder.out.weight" in wanted:
            grads["decoder.out.weight"] = _contract(dys, out["dec"])  # (m, 3, D)
        if "decoder.weight_ih" in wanted:
            grads["decoder.weight_ih"] = _contract(das, out["inputs"])
        if "decoder.weight_hh" in wanted:
            grads["decoder.weight_hh"] = _contract(dbs, dec_gru.h_prev)
        if "decoder.bias_ih" in wanted:
            grads["decoder.bias_ih"] = das.sum(0)
        if "decoder.bias_hh" in wanted:
            grads["decoder.bias_hh"] = dbs.sum(0)
        if "attention.weight" in wanted:  # s_i = (h W_a) . enc_i: dW_a = h^T (ds @ enc)
            grads["attention.weight"] = _contract(dqs, dec_gru.h_prev).transpose(0, 2, 1)
        if wanted & _ENCODER:
            grads.update(self._encoder_grads(out, dh, dss, dcs, queries, weights, wanted))
        H = np.concatenate([grads[n].reshape(m, -1) for n in names], axis=1)
        return H, y_hat

    def _encoder_grads(self, out, dh0, dss, dcs, queries, weights, wanted) -> dict:
        """Gradients of the encoder's weights given d/d h^D_0 (m, D) and the attention's saved gradients."""
        enc, keep, gru = out["enc"], out["keep"], out["enc_gru"]
        T, D = enc.shape
        m = dh0.shape[0]
        # every encoder state feeds the contexts (c_j = w_j @ enc) and the scores (s_j = enc @ q_j)
        d_enc = _contract(dcs, weights).transpose(0, 2, 1) + _contract(dss, queries)  # (m, T, D)
        d_enc[:, T - 1] += dh0  # h^D_0 = h^E_T
        W_hh = self._w("encoder.weight_hh")
        fa, fb = gru.factors()
        inputs = bool(wanted & {"encoder.weight_ih", "encoder.bias_ih"})
        das, dbs = np.zeros((T, m, 3 * D), self.dtype), np.zeros((T, m, 3 * D), self.dtype)
        carry = np.zeros((m, D), self.dtype)
        for t in range(T - 1, -1, -1):
            dh = d_enc[:, t] + carry
            if keep is not None and not keep[t]:  # a padded step holds h: the gradient passes through
                carry = dh
                continue
            if inputs:
                das[t] = (dh[:, None, :] * fa[t]).reshape(m, 3 * D)
            db = dbs[t]
            np.multiply(dh[:, None, :], fb[t], out=db.reshape(m, 3, D))
            carry = dh * gru.z[t] + db @ W_hh
        grads = {}
        if "encoder.weight_hh" in wanted:
            grads["encoder.weight_hh"] = _contract(dbs, gru.h_prev)  # (m, 3D, D)
        if "encoder.weight_ih" in wanted:
            grads["encoder.weight_ih"] = _contract(das, out["x"])  # (m, 3D, 6)
        if "encoder.bias_hh" in wanted:
            grads["encoder.bias_hh"] = dbs.sum(0)
        if "encoder.bias_ih" in wanted:
            grads["encoder.bias_ih"] = das.sum(0)
        return grads
