"""Fixtures of the adaptation tests: a tiny MultiTaskPredictor and a hand-written float64 network."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

torch = pytest.importorskip("torch")



class TinyOutput(NamedTuple):
    trajectory: torch.Tensor
    logits: torch.Tensor
    probs: torch.Tensor


class TinyNet(torch.nn.Module):
    """A 2-layer torch.func-compatible network: GRU-like encoder over T steps, linear rollout of H steps.

    trajectory[:, j] = last + cumsum_j(W_out tanh(A_j h)); parameters ``encoder.weight_hh`` (3D, D),
    ``encoder.weight_ih`` (3D, F), ``head.weight`` (3, D) and ``head.bias`` (3,).
    """

    def __init__(self, D: int = 4, F: int = 6, H: int = 3, dtype=torch.float64, seed: int = 0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.H = H
        self.encoder = torch.nn.Module()
        self.encoder.weight_ih = torch.nn.Parameter(0.5 * torch.randn(3 * D, F, generator=g, dtype=dtype))
        self.encoder.weight_hh = torch.nn.Parameter(0.5 * torch.randn(3 * D, D, generator=g, dtype=dtype))
        self.head = torch.nn.Linear(D, 3, dtype=dtype)
        with torch.no_grad():
            self.head.weight.copy_(0.1 * torch.randn(3, D, generator=g, dtype=dtype))
            self.head.bias.copy_(0.01 * torch.randn(3, generator=g, dtype=dtype))
        self.register_buffer("mix", torch.randn(H, D, D, generator=g, dtype=dtype) / D)  # (H, D, D) fixed

    def forward(self, x, mask=None):
        B = x.shape[0]
        D = self.encoder.weight_hh.shape[1]
        h = x.new_zeros(B, D)
        xp = (10.0 * x) @ self.encoder.weight_ih.T  # (B, T, 3D)
        for x_t in xp.unbind(1):
            a_r, a_z, a_n = x_t.chunk(3, -1)
            b_r, b_z, b_n = (h @ self.encoder.weight_hh.T).chunk(3, -1)
            r = torch.sigmoid(a_r + b_r)
            z = torch.sigmoid(a_z + b_z)
            h = (1 - z) * torch.tanh(a_n + r * b_n) + z * h
        steps = [self.head(torch.tanh(h @ self.mix[j])) * 0.01 for j in range(self.H)]  # H x (B, 3)
        traj = x[:, -1:, :3] + torch.cumsum(torch.stack(steps, 1), dim=1)  # (B, H, 3)
        logits = x.new_zeros(B, 2)
        return TinyOutput(traj, logits, torch.softmax(logits, -1))


def random_window(rng, T: int = 6, H: int = 3, dtype=np.float64):
    """A random-walk window: history (T, 6) (positions m, velocities m/frame) and its future (H, 3)."""
    pos = np.cumsum(rng.normal(0.0, 0.01, size=(T + H + 1, 3)), axis=0) + np.array([0.3, -0.1, 1.2])
    hist = np.concatenate([pos[1:T + 1], pos[1:T + 1] - pos[:T]], axis=-1)
    return torch.from_numpy(hist.astype(dtype)), torch.from_numpy(pos[T + 1:].astype(dtype))


@pytest.fixture
def make_window():
    """``make_window(rng, T=6, H=3, dtype=np.float64) -> (history (T, 6), future (H, 3))``: a random walk."""
    return random_window


@pytest.fixture
def tiny_net():
    return TinyNet()


@pytest.fixture
def tiny_config():
    from predictor.config import PredictorConfig

    return PredictorConfig(n_history=6, horizon=4, hidden=8, classifier_hidden=8, min_history=3)


@pytest.fixture
def tiny_predictor(tiny_config):
    from predictor.model import MultiTaskPredictor

    torch.manual_seed(0)
    model = MultiTaskPredictor(tiny_config, 4).eval()
    rng = np.random.default_rng(0)
    pairs = [random_window(rng, T=tiny_config.n_history, H=tiny_config.horizon, dtype=np.float32) for _ in range(64)]
    model.fit_normalisation(torch.stack([p[0] for p in pairs]), torch.stack([p[1] for p in pairs]))
    return model


@pytest.fixture(autouse=True)
def one_thread():
    """Per-sample updates are tiny ops: run them on one thread (two contend badly on a busy 2-core box)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def card_model_on_disk(path, hidden: int):
    """A tiny card-task model saved to ``path``, and its header as load_model gives it."""
    import taskgraph as tg
    from predictor.config import PredictorConfig
    from predictor.io import model_header, read_header, save_model
    from predictor.model import MultiTaskPredictor

    from ...conftest import CARD_TASK

    graph = tg.load(CARD_TASK)
    torch.manual_seed(0)
    model = MultiTaskPredictor(PredictorConfig(hidden=hidden, classifier_hidden=8, n_history=6, horizon=3,
                                               min_history=6), len(graph.actions)).eval()
    save_model(path, model, model_header(graph, model))
    return model, read_header(path)
