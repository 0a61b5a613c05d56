r"""RLS-PAA on the last linear layer W^O: the classic baseline (Cheng et al. 2019, Si et al. 2019).

The decoder's output layer maps its hidden state to the step output, :math:`o_t = W^O h^D_t`
(3 values, no bias). With the hidden states held fixed this is linear regression, and because
the three output coordinates share the same regressor :math:`h^D_t`, recursive least squares
keeps one D x D matrix P for all of them instead of one 3D x 3D matrix.

The regression is done in centimetres so that ``r`` means what it means for NRLS-PAA: the model
writes ``trajectory_t = p_last + sum_{s<=t} sigma * o_s`` (velocity output, ``sigma`` the
velocity scale ``input_std[3:]``) or ``trajectory_t = sigma * o_t + mu`` (position output), so
with :math:`g = 100\,\sigma` the scaled weights :math:`w'_c = g_c w_c` predict the observed
per-frame displacement (or position) in cm from the same regressor :math:`h^D_t`.
"""

from __future__ import annotations

from .base import Adaptor, AdaptorError, TrajectoryJacobian, _check_positive, as_observed, as_window, out_of_reach

__all__ = ["OUTPUT_LAYER", "RLS_P0", "RlsAdaptor", "rls_update"]

#: The adapted weight: the decoder's output projection W^O (3, D) = 192 values for D = 64.
OUTPUT_LAYER = "decoder.out.weight"

#: p0 of the baseline, tuned like the learning rates of SGD and Adam (``bench/adapt_quality.py
#: --tune``: subjects careful and shaky, k = 5, three episodes each; mean MSE change -27.5 % at
#: 1e-4, -32.2 % at 3e-4, -33.8 % at 1e-3, -30.4 % at 1e-2; a coarser scan on one episode each also
#: chose 1e-3 over 1e-2, 1e-1 and 1; retuned for the predictor trained with mirrored arcs: -10.0,
#: -13.2, -15.4 and -12.7 %). The paper's 0.01 is for NRLS-PAA.
RLS_P0 = 1e-3


def rls_update(theta, P, phi, y, lam: float = 1.0, r: float = 1.0, eps: float = 0.0):
    r"""One block recursive-least-squares step with forgetting factor ``lam`` and k stacked samples.

    .. math::
        S = \Phi P \Phi^\top + r I_k, \quad K = P \Phi^\top S^{-1}, \quad
        \theta \leftarrow \theta + K\,(Y - \Phi\theta), \quad
        P \leftarrow \lambda^{-1}\,(P - K \Phi P + \epsilon I)

    Parameters
    ----------
    theta : Tensor, shape (D, C)
        Current weights: D regressors, C outputs that share them (here C = 3).
    P : Tensor, shape (D, D)
        Inverse-correlation matrix shared by the C outputs; symmetric positive definite.
    phi : Tensor, shape (k, D)
        The k stacked regressors (decoder hidden states).
    y : Tensor, shape (k, C)
        Observed targets.
    lam : float in (0, 1]
        Forgetting factor; 1.0 means no forgetting.
    r : float > 0
        Variance of the observation error.
    eps : float >= 0
        Added to P's diagonal.

    Returns
    -------
    theta_post : (D, C), P_post : (D, D)

    Notes
    -----
    With ``lam = 1``, ``eps = 0``, ``P0 = p0 I`` and ``theta0 = 0`` the result after N samples is the ridge
    solution :math:`(\Phi^\top\Phi + (r/p_0) I)^{-1}\Phi^\top Y`. P is symmetrised after the step
    (rounding breaks symmetry). Cost O(D^2 k). Ref: Haykin, Adaptive Filter Theory, ch. 10.
    """
    import torch

    k = phi.shape[0]
    U = P @ phi.T  # (D, k) P Phi^T
    S = phi @ U + r * torch.eye(k, dtype=P.dtype)  # (k, k)
    K = torch.linalg.solve(S, U.T).T  # (D, k) = U S^-1 (S symmetric)
    theta_post = theta + K @ (y - phi @ theta)  # (D, C)
    P_post = (P - K @ U.T) / lam  # (D, D): K Phi P = K U^T
    if eps:
        P_post = P_post + (eps / lam) * torch.eye(P.shape[0], dtype=P.dtype)
    P_post = 0.5 * (P_post + P_post.T)
    return theta_post, P_post


class RlsAdaptor(Adaptor):
    """RLS-PAA on W^O (``decoder.out.weight``) with one D x D covariance shared by the 3 outputs.

    Parameters
    ----------
    model : MultiTaskPredictor
        Needs ``decoder_states`` in its output and ``config.output`` (velocity or position).
    p0 : float
        Initial covariance scale; default :data:`RLS_P0`, tuned (see there).
    forgetting_factor, measurement_noise, epsilon : float
        As for :class:`~predictor.adapt.nrls.NrlsAdaptor` (the paper's values by default);
        ``measurement_noise`` is in cm^2.
    output_scale : float
        100: the regression targets are in cm (per frame for velocity output).
    """

    name = "rls"

    def __init__(self, model, *, p0: float = RLS_P0, forgetting_factor: float = 0.999,
                 measurement_noise: float = 0.95, epsilon: float = 0.0, output_scale: float = 100.0,
                 intention: str = "adapted"):
        self.p0 = _check_positive("p0", p0)
        self.forgetting_factor = _check_positive("forgetting_factor", forgetting_factor, upper=1.0)
        self.measurement_noise = _check_positive("measurement_noise", measurement_noise)
        self.epsilon = _check_positive("epsilon", epsilon, allow_zero=True)
        super().__init__(model, output_scale=output_scale, intention=intention)
        params = dict(self.model.named_parameters())
        cfg = getattr(self.model, "config", None)
        weight = params.get(OUTPUT_LAYER)
        if weight is None or weight.ndim != 2 or weight.shape[0] != 3:
            raise AdaptorError(f"RLS-PAA adapts {OUTPUT_LAYER!r} (3, D); this model has no such parameter "
                               f"(its parameters: {', '.join(params)})")
        if getattr(cfg, "output", None) not in ("velocity", "position"):
            raise AdaptorError("RLS-PAA needs a MultiTaskPredictor whose config.output is 'velocity' or 'position' "
                               "to turn observed positions into targets of W^O")
        self.names = [OUTPUT_LAYER]
        self.n = int(weight.numel())
        self.jacobian = TrajectoryJacobian(self.model, self.names, self.output_scale)  # for its k-step view
        self._reset_state()

    def _reset_state(self) -> None:
        import torch

        D = dict(self.model.named_parameters())[OUTPUT_LAYER].shape[1]
        self.P = torch.eye(D, dtype=torch.float64) * self.p0  # (D, D)

    @property
    def P_bytes(self) -> int:
        return self.P.numel() * self.P.element_size()

    def _get_state(self) -> tuple[dict, dict]:
        return {"P": self.P.clone()}, {}

    def _set_state(self, tensors: dict, counters: dict) -> None:
        self.P = tensors["P"].to(self.P.dtype, copy=True)

    def describe(self) -> dict:
        return {**super().describe(), "params": OUTPUT_LAYER, "n": self.n, "block": "shared",
                "p0": self.p0, "forgetting_factor": self.forgetting_factor,
                "measurement_noise": self.measurement_noise, "epsilon": self.epsilon, "P_bytes": self.P_bytes}

    def _gain(self):
        """g (3,): cm of trajectory per unit of W^O output, per coordinate."""
        std = self.model.input_std.double()
        return self.output_scale * (std[3:] if self.model.config.output == "velocity" else std[:3])

    def _targets(self, x, y):
        """Observed positions (k, 3) m -> what g * o_t should have been, (k, 3) cm."""
        import torch

        cfg = self.model.config
        last = x[0, -1, :3].double()  # (3,)
        y = y.double()
        if cfg.output == "velocity":
            prev = torch.cat([last[None], y[:-1]], dim=0)  # (k, 3)
            return (y - prev) * self.output_scale
        target = y - self.model.input_mean[:3].double()
        if getattr(cfg, "input_frame", "absolute") == "relative":
            target = target - last
        return target * self.output_scale

    def update(self, history_window, observed_future_k, mask=None) -> bool:
        import torch

        x, m = as_window(history_window, mask, dtype=self.dtype)
        y = as_observed(observed_future_k, dtype=self.dtype)
        if out_of_reach(x, y):
            return self._skip()
        k = y.shape[0]
        view = self.jacobian.view(k)
        with torch.no_grad():
            out = view(x) if m is None else view(x, mask=m)
        states = getattr(out, "decoder_states", None)
        if states is None or states.shape[1] < k:
            raise AdaptorError(f"RLS-PAA needs decoder_states (B, >= {k}, D) in the model's output")
        phi = states[0, :k].double()  # (k, D)
        weight = dict(self.model.named_parameters())[OUTPUT_LAYER]  # (3, D)
        g = self._gain()  # (3,)
        theta = weight.double().T * g  # (D, 3) scaled weights w'_c = g_c w_c
        target = self._targets(x, y)  # (k, 3) cm
        if not (torch.isfinite(phi).all() and torch.isfinite(target).all()):
            return self._skip()
        theta_post, P_post = rls_update(theta, self.P, phi, target, self.forgetting_factor,
                                        self.measurement_noise, self.epsilon)
        new = (theta_post / g).T.to(weight.dtype)  # in the model's dtype: a float32 weight may overflow to inf
        if not (torch.isfinite(new).all() and torch.isfinite(P_post).all()):
            return self._skip()
        with torch.no_grad():
            weight.copy_(new)
        self.P = P_post
        self._accepted()
        return True
