r"""Online SGD and online Adam on the same weights as NRLS-PAA: the first-order baselines.

Each update takes one gradient step on the k-step error of the window whose prediction was
made k frames ago, in cm^2 (the paper's MSE of those k steps):

.. math::
    L(\theta) = \frac1k \sum_{j=1}^{k} \lVert s\,y_j - s\,\hat y_j(\theta) \rVert^2, \qquad s = 100

SGD: :math:`\theta \leftarrow \theta - \eta \nabla L`. Adam (Kingma & Ba 2015) with bias correction.
The step is formed out of place and committed only when it is finite, so a skipped update leaves
both the weights and Adam's moments unchanged.

Learning rates: :data:`SGD_LR` and :data:`ADAM_LR` were tuned with ``python bench/adapt_quality.py
--tune``: a predictor trained on 30 episodes of the synthetic subject ``steady`` streamed whole-task
episodes of the tuning subjects ``careful`` and ``shaky`` (never an evaluation subject), k = 5 on
``encoder.weight_hh``; the value with the lowest mean MSE change against no adaptation won. A coarse
scan on one episode (~650 frames) per subject over 1e-5 ... 1e-1 favoured 3e-2 for SGD and 1e-3 for
Adam, but SGD at 3e-2 diverged on longer streams; the refined scan on three episodes (~1950 frames)
per subject gave SGD 1e-3: -14.1 %, 3e-3: -23.8 %, **1e-2: -31.3 %**, 3e-2: -22.0 %; Adam 1e-4:
-10.9 %, 3e-4: -21.4 %, **1e-3: -31.9 %**, 3e-3: -20.3 %. Retuned the same way for the predictor
trained with mirrored arcs (which leaves less to adapt): SGD 1e-3: -8.2 %, 3e-3: -13.3 %, **1e-2:
-15.7 %**, 3e-2: -9.9 %; Adam 1e-4: -10.4 %, **3e-4: -15.0 %**, 1e-3: -8.6 %, 3e-3: +29.8 %.
"""

from __future__ import annotations

from .base import Adaptor, AdaptorError, _check_positive, as_observed, as_window, out_of_reach
from .select import DEFAULT_PARAMS

__all__ = ["ADAM_LR", "SGD_LR", "AdamAdaptor", "SgdAdaptor"]

#: Tuned learning rates (see the module notes): loss in cm^2, weights of the encoder's W_hh.
SGD_LR = 1e-2
ADAM_LR = 3e-4


class _GradientAdaptor(Adaptor):
    def __init__(self, model, *, params=DEFAULT_PARAMS, lr: float, output_scale: float = 100.0,
                 intention: str = "adapted"):
        self.lr = _check_positive("lr", lr)
        super().__init__(model, output_scale=output_scale, intention=intention)
        self._adapt_weights(params)
        self._reset_state()

    def _loss_grad(self, x, mask, y):
        """Flat gradient (n,) and the loss (cm^2) of the k-step error at the current weights."""
        import torch
        from torch.func import functional_call, grad_and_value

        k = y.shape[0]
        view = self.jacobian.view(k)
        kwargs = {} if mask is None else {"mask": mask}
        target = y.reshape(-1) * self.output_scale  # (3k,)

        def loss(theta):
            out = functional_call(view, theta, (x,), kwargs)
            traj = out.trajectory if hasattr(out, "trajectory") else out
            return ((traj[0, :k].reshape(-1) * self.output_scale - target) ** 2).sum() / k

        grads, value = grad_and_value(loss)(self.jacobian.theta())
        return torch.cat([grads[n].reshape(-1) for n in self.names]), value

    def update(self, history_window, observed_future_k, mask=None) -> bool:
        import torch

        x, m = as_window(history_window, mask, dtype=self.dtype)
        y = as_observed(observed_future_k, dtype=self.dtype)
        if out_of_reach(x, y):
            return self._skip()
        g, value = self._loss_grad(x, m, y)
        if not (torch.isfinite(value) and torch.isfinite(g.sum())):  # a sum is non-finite if any entry is
            return self._skip()
        delta, state = self._rule(g)
        if not torch.isfinite((self.jacobian.flat() + delta).sum()):
            return self._skip()
        self._state = state
        self.jacobian.apply(delta)
        self._accepted()
        return True

    def describe(self) -> dict:
        return {**super().describe(), "params": ",".join(self.names), "n": self.n, "lr": self.lr}


class SgdAdaptor(_GradientAdaptor):
    """Online SGD: one step of size ``lr`` per update on the k-step error (cm^2)."""

    name = "sgd"

    def __init__(self, model, *, params=DEFAULT_PARAMS, lr: float = SGD_LR, output_scale: float = 100.0,
                 intention: str = "adapted"):
        super().__init__(model, params=params, lr=lr, output_scale=output_scale, intention=intention)

    def _reset_state(self) -> None:
        self._state = None

    def _rule(self, g):
        return -self.lr * g, None


class AdamAdaptor(_GradientAdaptor):
    """Online Adam (bias-corrected moments ``betas``, ``eps``) on the k-step error (cm^2)."""

    name = "adam"

    def __init__(self, model, *, params=DEFAULT_PARAMS, lr: float = ADAM_LR, betas=(0.9, 0.999),
                 eps: float = 1e-8, output_scale: float = 100.0, intention: str = "adapted"):
        try:
            b1, b2 = (float(b) for b in betas)
        except (TypeError, ValueError):
            raise AdaptorError(f"betas must be two numbers in [0, 1); got {betas!r}") from None
        if not (0.0 <= b1 < 1.0 and 0.0 <= b2 < 1.0):
            raise AdaptorError(f"betas must be two numbers in [0, 1); got {betas!r}")
        self.betas = (b1, b2)
        self.eps = _check_positive("eps", eps)
        super().__init__(model, params=params, lr=lr, output_scale=output_scale, intention=intention)

    def _reset_state(self) -> None:
        import torch

        self._state = (torch.zeros(self.n, dtype=self.dtype), torch.zeros(self.n, dtype=self.dtype), 0)

    def _rule(self, g):
        b1, b2 = self.betas
        mean, var, t = self._state
        t += 1
        mean = b1 * mean + (1 - b1) * g
        var = b2 * var + (1 - b2) * g * g
        m_hat = mean / (1 - b1 ** t)
        v_hat = var / (1 - b2 ** t)
        return -self.lr * m_hat / (v_hat.sqrt() + self.eps), (mean, var, t)

    def _get_state(self) -> tuple[dict, dict]:
        mean, var, t = self._state
        return {"mean": mean.clone(), "var": var.clone()}, {"t": t}

    def _set_state(self, tensors: dict, counters: dict) -> None:
        self._state = (tensors["mean"].to(self.dtype, copy=True), tensors["var"].to(self.dtype, copy=True),
                       int(counters["t"]))

    def describe(self) -> dict:
        return {**super().describe(), "betas": list(self.betas)}
