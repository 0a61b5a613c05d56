"""Speed of one NRLS-PAA update (Jacobian + gain + P update) and of a plain reference, per sample.

For the paper's two layers — W^O (``decoder.out.weight``, 192 values) and the encoder's
hidden-to-hidden weights (``encoder.weight_hh``, 12288) — at k = 1, 2, 5 stacked steps, dense
and decoupled (one block per output neuron) P, with 1 and 2 threads (torch's, and the tiled
dense pass's), it times ``NrlsAdaptor.update`` on fresh random-walk windows of the paper-sized
``MultiTaskPredictor`` (random weights: the cost does not depend on them) and, in the same run,
a plain reference written here: one backward pass per output row, the textbook formulas with
full matrices and out-of-place updates. Targets (issue 5): dense 12288 at k=5 <= 50 ms,
decoupled 12288 at k=5 <= 5 ms, 192 at k=5 <= 1 ms per sample.

    .venv/bin/python bench/adapt_bench.py            # the same as: aog bench adapt
    .venv/bin/python bench/adapt_bench.py --json --threads 1 > adapt.json
"""

from __future__ import annotations

import copy
import os
import platform
import sys
import time

import numpy as np

LAYERS = {192: "decoder.out.weight", 12288: "encoder.weight_hh"}
DEFAULT_STEPS = (1, 2, 5)
DEFAULT_BLOCKS = ("dense", "neuron")
DEFAULT_THREADS = (1, 2)


def make_model(seed: int = 0):
    """The paper-sized predictor (D = 64, n = 20, H = 10, 12 actions), normalised on random walks."""
    import torch

    from predictor.config import PredictorConfig
    from predictor.model import MultiTaskPredictor

    torch.manual_seed(seed)
    model = MultiTaskPredictor(PredictorConfig(), 12).eval()
    rng = np.random.default_rng(seed)
    hist, fut = zip(*(random_window(rng) for _ in range(256)))
    model.fit_normalisation(torch.stack(hist), torch.stack(fut))
    return model


def random_window(rng, n: int = 20, horizon: int = 10):
    """A wrist-like random walk: history (n, 6) (m, m/frame) and the next ``horizon`` positions (m)."""
    import torch

    vel = np.cumsum(rng.normal(0.0, 0.002, size=(n + horizon + 1, 3)), axis=0)  # smooth-ish velocity, m/frame
    pos = np.cumsum(vel, axis=0) + np.array([0.1, -0.2, 1.1])
    hist = np.concatenate([pos[1:n + 1], pos[1:n + 1] - pos[:n]], axis=-1)
    return torch.from_numpy(hist.astype(np.float32)), torch.from_numpy(pos[n + 1:].astype(np.float32))


class ReferenceNrls:
    """The plain implementation: H by one backward pass per output row; K, P by the textbook formulas.

    ``K = P H^T (H P H^T + r I)^-1``, ``P <- (P - K (H P) + eps I) / lam``, ``theta <- theta + K e``
    with full (n, n) matrices and new tensors each step (the product is evaluated as K (H P), which
    costs n^2 3k instead of the n^3 of (K H) P). For block-diagonal P, the same per block with the
    common innovation S. P has the adaptor's dtype, so the comparison is about the method alone.
    """

    def __init__(self, model, names, blocks, dtype, *, p0=0.01, lam=0.999, r=0.95, eps=0.0, scale=100.0):
        import torch

        self.model = copy.deepcopy(model)
        self.names = list(names)
        self.blocks = blocks
        self.lam, self.r, self.eps, self.scale = lam, r, eps, scale
        self.P = [p0 * torch.eye(len(index), dtype=dtype) for index in blocks]

    def update(self, x, y) -> None:
        import torch

        params = dict(self.model.named_parameters())
        chosen = [params[n] for n in self.names]
        for p in self.model.parameters():
            p.requires_grad_(False)
        for p in chosen:
            p.requires_grad_(True)
        k = y.shape[0]
        out = self.model(x[None]).trajectory[0, :k].reshape(-1) * self.scale
        rows = [torch.cat([g.reshape(-1) for g in torch.autograd.grad(out[i], chosen, retain_graph=True)])
                for i in range(out.numel())]
        H = torch.stack(rows)  # (3k, n)
        e = (y.reshape(-1) * self.scale - out.detach()).to(self.P[0].dtype)
        m = H.shape[0]
        Hb = [H[:, torch.from_numpy(index)].to(self.P[0].dtype) for index in self.blocks]
        S = self.r * torch.eye(m, dtype=self.P[0].dtype)
        for h, P in zip(Hb, self.P):
            S = S + h @ P @ h.T
        S_inv = torch.linalg.inv(S)
        delta = []
        for i, (h, P) in enumerate(zip(Hb, self.P)):
            K = P @ h.T @ S_inv
            self.P[i] = (P - K @ (h @ P) + self.eps * torch.eye(P.shape[0], dtype=P.dtype)) / self.lam
            delta.append(K @ e)
        full = torch.zeros(H.shape[1], dtype=delta[0].dtype)
        for index, d in zip(self.blocks, delta):
            full[torch.from_numpy(index)] = d
        delta = full
        with torch.no_grad():
            start = 0
            for p in chosen:
                p.add_(delta[start:start + p.numel()].reshape(p.shape).to(p.dtype))
                start += p.numel()
        for p in chosen:
            p.requires_grad_(False)

    @property
    def P_bytes(self) -> int:
        return sum(P.numel() * P.element_size() for P in self.P)


def _time(fn, windows, k) -> np.ndarray:
    out = np.empty(len(windows))
    for i, (x, fut) in enumerate(windows):
        t0 = time.perf_counter()
        fn(x, fut[:k])
        out[i] = (time.perf_counter() - t0) * 1e3
    return out


def _jacobian_only(jacobian):
    return lambda x, y: jacobian(x[None], None, y.shape[0])


def bench_row(model, size: int, k: int, block: str, threads: int, samples: int, reference_samples: int,
              seed: int = 0, compile: bool = False) -> dict:
    """Time ``samples`` NRLS updates and ``reference_samples`` reference updates for one setting."""
    import torch

    from predictor.adapt import NrlsAdaptor, parameter_blocks

    torch.set_num_threads(threads)
    rng = np.random.default_rng([seed, size, k, threads])
    warm = 3
    windows = [random_window(rng) for _ in range(max(samples, reference_samples) + warm)]
    adaptor = NrlsAdaptor(model, params=LAYERS[size], block=block, tile_threads=threads)
    ms = _time(adaptor.update, windows[:samples + warm], k)[warm:]
    jac = _time(_jacobian_only(adaptor.jacobian), windows[:max(1, samples // 2) + warm], k)[warm:]
    row = {"params": size, "k": k, "block": block, "threads": threads,
           "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
           "P_bytes": int(adaptor.P_bytes), "jacobian_median_ms": float(np.median(jac)),
           "P_dtype": str(adaptor.parts[0].dtype).replace("torch.", ""), "samples": int(ms.size),
           "skipped": int(adaptor.skipped)}
    del adaptor
    if compile:  # the same updates with the Jacobian built by torch.compile (compile time excluded)
        fast = NrlsAdaptor(model, params=LAYERS[size], block=block, tile_threads=threads, compile=True)
        t0 = time.perf_counter()
        x0, future0 = windows[0]
        fast.update(x0, future0[:k])
        row["compile_s"] = time.perf_counter() - t0
        cms = _time(fast.update, windows, k)[warm:]
        row["compiled_median_ms"] = float(np.median(cms))
        row["compiled_p90_ms"] = float(np.percentile(cms, 90))
        del fast
    if reference_samples > 0:
        blocks = parameter_blocks([(LAYERS[size], tuple(dict(model.named_parameters())[LAYERS[size]].shape))], block)
        dtype = torch.float32 if row["P_dtype"] == "float32" else torch.float64
        ref = ReferenceNrls(model, [LAYERS[size]], blocks, dtype)
        ref_ms = _time(ref.update, windows[:reference_samples + 1], k)[1:]  # the first one warms up
        row["reference_median_ms"] = float(np.median(ref_ms))
        row["reference_p90_ms"] = float(np.percentile(ref_ms, 90))
        row["reference_P_bytes"] = int(ref.P_bytes)
        row["speedup"] = row["reference_median_ms"] / row["median_ms"]
        row["reference_samples"] = int(ref_ms.size)
        del ref
    else:
        row["reference_median_ms"] = None
    return row


def default_samples(size: int, block: str) -> tuple[int, int]:
    """(samples, reference samples) that keep the default run within about three minutes on 2 cores."""
    if size > 4096 and block == "dense":
        return 12, 2
    if size > 4096:
        return 40, 4
    return 60, 8


def run_bench(*, sizes=tuple(LAYERS), steps=DEFAULT_STEPS, blocks=DEFAULT_BLOCKS, threads=DEFAULT_THREADS,
              samples: int | None = None, reference_samples: int | None = None, quick: bool = False,
              compile: bool = False, log=None) -> dict:
    """Run every setting; returns ``{"results": [row, ...], "machine": {...}}``."""
    import torch

    model = make_model()
    results = []
    before = torch.get_num_threads()
    try:
        for size in sizes:
            for block in blocks:
                for k in steps:
                    for t in threads:
                        n_s, n_r = default_samples(size, block)
                        if quick:
                            n_s, n_r = max(3, n_s // 6), min(1, n_r)
                        n_s = n_s if samples is None else samples
                        n_r = n_r if reference_samples is None else reference_samples
                        row = bench_row(model, size, k, block, t, n_s, n_r, compile=compile)
                        results.append(row)
                        if log is not None:
                            log(row)
    finally:
        torch.set_num_threads(before)
    machine = {"python": platform.python_version(), "torch": torch.__version__, "cpus": os.cpu_count(),
               "processor": platform.processor() or platform.machine()}
    return {"results": results, "machine": machine}


TARGETS = {(12288, 5, "dense"): 50.0, (12288, 5, "neuron"): 5.0, (192, 5, "dense"): 1.0, (192, 5, "neuron"): 1.0}


def format_table(result: dict) -> str:
    head = (f"{'params':>6} {'k':>2} {'block':>7} {'thr':>3} {'median ms':>10} {'p90 ms':>8} {'jacobian':>9} "
            f"{'P MB':>8} {'ref ms':>9} {'x faster':>8}  target")
    lines = [head, "-" * len(head)]
    for r in result["results"]:
        ref = r.get("reference_median_ms")
        target = TARGETS.get((r["params"], r["k"], r["block"]))
        mark = "" if target is None else f"<= {target:g} ms {'ok' if r['median_ms'] <= target else 'MISSED'}"
        ref_text = "-" if ref is None else f"{ref:.1f}"
        ratio = "-" if ref is None else f"{ref / r['median_ms']:.1f}"
        lines.append(f"{r['params']:>6} {r['k']:>2} {r['block']:>7} {r['threads']:>3} {r['median_ms']:>10.2f} "
                     f"{r['p90_ms']:>8.2f} {r['jacobian_median_ms']:>9.2f} {r['P_bytes'] / 2**20:>8.2f} "
                     f"{ref_text:>9} {ratio:>8}  {mark}")
    m = result.get("machine", {})
    lines.append(f"(torch {m.get('torch')}, {m.get('cpus')} CPUs; 'jacobian' is the H part of the median; "
                 f"'P MB' the memory of P; 'ref' the plain reference of the same run)")
    return "\n".join(lines)


def main(argv=None) -> int:
    """``python bench/adapt_bench.py [options]``: the same options as ``aog bench adapt``."""
    from aog.cli import main as aog_main

    return aog_main(["bench", "adapt", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
