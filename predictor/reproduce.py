"""The paper's Table 1 on the public Kinect file: single-task and multi-task models, same code.

Train on ``train``, stop early on ``valid``, evaluate on ``test`` (actor B, a person the model
has not seen) when the file has it, else on ``valid`` (and say so).
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
import warnings
from pathlib import Path

import numpy as np

__all__ = ["MODELS", "PAPER_TABLE1", "default_task_path", "format_table1", "reproduce_table1"]

#: Table 1 of Abuduweili, Li and Liu: intention accuracy and trajectory MSE (cm^2) on actor B.
PAPER_TABLE1 = {
    "single_intention": {"accuracy": 0.899},
    "single_trajectory": {"mse_cm2": 5.909},
    "multi": {"accuracy": 0.930, "mse_cm2": 5.508},
}
#: Table 1 row -> (model mode, metrics reported).
MODELS = {
    "single_intention": ("intention", ("accuracy",)),
    "single_trajectory": ("trajectory", ("mse_cm2",)),
    "multi": ("multi", ("accuracy", "mse_cm2")),
}


def default_task_path() -> Path:
    """The bundled card-making task, whose labels are the public dataset's."""
    from envs import CARD_TASK

    return CARD_TASK


def _import_splits(path):
    from envs.errors import MissingSplitError
    from envs.importers import import_kinect

    train = import_kinect(path, "train")
    valid = import_kinect(path, "valid")
    try:
        test = import_kinect(path, "test")
    except MissingSplitError as exc:
        others = [key for key in exc.splits if key not in ("train", "valid")]
        if others:  # say it now: a 'TEST' or 'test_B' split would be passed over in silence
            warnings.warn(f"{path}: no split 'test' (the file has {', '.join(others)} besides train and valid): "
                          "evaluating on valid", stacklevel=2)
        test = None
    return train, valid, test


def _file_digest(path) -> dict:
    digest, size = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            digest.update(chunk)
            size += len(chunk)
    return {"bytes": size, "sha256": digest.hexdigest()}


def reproduce_table1(data_path, *, graph=None, seeds: int = 1, config=None, train=None, quiet: bool = False,
                     log=None, table2: bool = True, exact: bool = False) -> dict:
    """Train the three models of Table 1 for each seed and evaluate them.

    Parameters
    ----------
    data_path : path-like
        The public dataset file (joblib; splits ``train``, ``valid`` and optionally ``test``).
    graph : AndOrGraph, optional
        The task (default: the bundled card-making task).
    seeds : int
        Seeds 0 .. seeds-1; the result holds their mean and spread (sample standard deviation).
    config, train : PredictorConfig, TrainConfig, optional
        Base settings; ``mode`` and ``seed`` are set per run.
    log : callable, optional
        Called with a line of text after each model.

    Returns
    -------
    dict
        ``{"table1": {row: {metric: mean}}, "spread": {row: {metric: std}}, "runs": [...],
        "evaluated_on": "test" | "valid", "seconds": s, "paper": PAPER_TABLE1,
        "data": {"file", "bytes", "sha256"}, "software": {...}, ...}``
    """
    import taskgraph as tg

    from .config import PredictorConfig, TrainConfig
    from .data import make_windows
    from .errors import ConfigError, DataError
    from .evaluate import evaluate_model
    from .io import software_versions
    from .train import train_model

    if not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"seeds must be an integer >= 1; got {seeds!r}")
    start = time.perf_counter()
    graph = graph if graph is not None else tg.load(default_task_path())
    config = config or PredictorConfig()
    train = train or TrainConfig()
    if table2 and config.horizon < max(TABLE2_STEPS):
        raise ConfigError(f"Table 2 adapts with k = {', '.join(map(str, TABLE2_STEPS))} steps, which needs a horizon "
                          f"of at least {max(TABLE2_STEPS)}; the config's is {config.horizon} (or skip Table 2)")
    train_eps, valid_eps, test_eps = _import_splits(data_path)  # an empty split is refused there
    data = {"file": str(data_path), **_file_digest(data_path)}  # which file gave these numbers
    evaluated_on = "test" if test_eps else "valid"
    eval_eps = test_eps if test_eps else valid_eps
    for need, what in ((config.min_history, "Table 1"), (config.n_history, "the full-history table")):
        if not len(make_windows(eval_eps, graph, config.n_history, config.horizon, min_history=need)):
            raise DataError(f"{data_path}: error: the {evaluated_on!r} split gives no windows for {what}: a clip "
                            f"needs at least {need + config.horizon} frames with a position")
    runs = []
    adapted_model = None
    for seed in range(seeds):
        for row, (mode, metrics) in MODELS.items():
            cfg = dataclasses.replace(config, mode=mode)
            tcfg = dataclasses.replace(train, seed=seed)
            fit = train_model(train_eps, graph, cfg, tcfg, valid_episodes=valid_eps, quiet=quiet,
                              source=f"{data_path} (split 'train')", valid_source=f"{data_path} (split 'valid')")
            scores = evaluate_model(fit.model, eval_eps, graph)
            full = evaluate_model(fit.model, eval_eps, graph, min_history=cfg.n_history)
            run = {"row": row, "seed": seed, "mode": mode, "epochs": len(fit.history), "best_epoch": fit.best_epoch,
                   "train_seconds": round(fit.seconds, 2), "windows": scores["windows"],
                   "full_history_windows": full["windows"]}
            run.update({m: scores[m] for m in metrics})
            run.update({f"full_history_{m}": full[m] for m in metrics})
            runs.append(run)
            if mode == "multi" and seed == 0:
                adapted_model = fit.model
            if log is not None:
                shown = ", ".join(f"{m} {scores[m]:.4f}" for m in metrics)
                log(f"seed {seed} {row}: {shown} ({fit.seconds:.1f} s, {len(fit.history)} epochs, "
                    f"best {fit.best_epoch})")
    table2_rows = reproduce_table2(adapted_model, eval_eps, graph, exact=exact, log=log) if table2 else None
    table, spread = _summarise(runs, "")
    table_full, spread_full = _summarise(runs, "full_history_")
    return {
        "table1": table,
        "spread": spread,
        **({"table2": table2_rows, "paper_table2": PAPER_TABLE2, "table2_seed": 0} if table2_rows else {}),
        "table1_full_history": table_full,
        "spread_full_history": spread_full,
        "windows": {"padded": runs[0]["windows"], "full_history": runs[0]["full_history_windows"],
                    "min_history": config.min_history, "n_history": config.n_history},
        "evaluated_on": evaluated_on,
        "seconds": round(time.perf_counter() - start, 2),
        "seeds": seeds,
        "episodes": {"train": len(train_eps), "valid": len(valid_eps), "test": len(test_eps or [])},
        "paper": PAPER_TABLE1,
        "data": data,
        "software": software_versions(),
        "config": {"model": dataclasses.asdict(config), "train": dataclasses.asdict(train)},
        "runs": runs,
    }


#: The adaptation steps of Table 2.
TABLE2_STEPS = (1, 2, 5)

#: The paper's Table 2 (actor B, NRLS-PAA on the encoder's hidden weights).
PAPER_TABLE2 = {"none": {"accuracy": 0.930, "mse_cm2": 5.508}, "k1": {"accuracy": 0.938, "mse_cm2": 4.919},
                "k2": {"accuracy": 0.938, "mse_cm2": 4.488}, "k5": {"accuracy": 0.946, "mse_cm2": 3.964}}


def reproduce_table2(model, episodes, graph, *, exact: bool = False, log=None) -> dict:
    """No adaptation and 1-, 2-, 5-step NRLS-PAA on the evaluation person's clips, streamed in order.

    The fast default uses neuron-decoupled P; ``exact`` uses the dense P of Algorithm 1.
    """
    from .adapt.stream import run_stream

    block = "dense" if exact else "neuron"
    base = run_stream(model, episodes, graph, "none", k=1)
    rows = {"none": {"accuracy": base.accuracy, "mse_cm2": base.mse_cm2, "ms_per_sample": base.ms_per_sample,
                     "method": "none", "block": None}}
    for k in TABLE2_STEPS:
        res = run_stream(model, episodes, graph, "nrls", k=k, block=block)
        rows[f"k{k}"] = {"accuracy": res.accuracy, "mse_cm2": res.mse_cm2, "ms_per_sample": res.ms_per_sample,
                         "method": "nrls", "block": block, "skipped": res.skipped,
                         "mse_change": res.mse_cm2 / base.mse_cm2 - 1.0}
        if log is not None:
            log(f"table 2, NRLS-PAA k={k} ({block}): accuracy {res.accuracy:.4f}, MSE {res.mse_cm2:.3f} cm^2")
    return rows


def format_table2(rows: dict, seeds: int = 1) -> str:
    """Table 2 as text; with several seeds it says that it streams seed 0's multi-task model."""
    names = {"none": "No adaptation", "k1": "1-step NRLS-PAA", "k2": "2-step NRLS-PAA", "k5": "5-step NRLS-PAA"}
    head = f"{'Table 2':<18} | {'Accuracy':>8} {'paper':>6} | {'MSE (cm^2)':>10} {'paper':>6} | {'ms/sample':>9}"
    out = [f"(the multi-task model of seed 0 of {seeds}, streamed once)"] if seeds > 1 else []
    out += [head, "-" * len(head)]
    for key, row in rows.items():
        paper = PAPER_TABLE2[key]
        out.append(f"{names[key]:<18} | {row['accuracy']:>8.3f} {paper['accuracy']:>6.3f} | {row['mse_cm2']:>10.3f} "
                   f"{paper['mse_cm2']:>6.3f} | {row['ms_per_sample']:>9.2f}")
    return "\n".join(out)


def _summarise(runs: list[dict], prefix: str) -> tuple[dict, dict]:
    """Mean and sample standard deviation over seeds of each row's metrics."""
    table, spread = {}, {}
    for row, (_, metrics) in MODELS.items():
        table[row], spread[row] = {}, {}
        for m in metrics:
            values = np.array([r[prefix + m] for r in runs if r["row"] == row], dtype=float)
            table[row][m] = float(values.mean())
            spread[row][m] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
    return table, spread


def format_table1(result: dict) -> str:
    """Table 1 as text, measured beside the paper's numbers (padded windows, then full-history windows)."""
    seeds = result.get("seeds", 1)
    names = {"single_intention": "(Single) Intention Prediction", "single_trajectory": "(Single) Trajectory Prediction",
             "multi": "(Multi) Our model"}
    width = 16 if seeds > 1 else 8

    def block(table: dict, spread: dict, title: str) -> list[str]:
        def cell(row: str, metric: str) -> str:
            if metric not in table[row]:
                return "-"
            text = f"{table[row][metric]:.3f}"
            return text + (f" +- {spread[row][metric]:.3f}" if seeds > 1 else "")

        def paper(row: str, metric: str) -> str:
            value = PAPER_TABLE1[row].get(metric)
            return "-" if value is None else f"{value:.3f}"

        first = max(31, len(title))
        head = f"{title:<{first}} | {'Accuracy':>{width}} {'paper':>6} | {'MSE (cm^2)':>{width}} {'paper':>6}"
        out = [head, "-" * len(head)]
        for row in MODELS:
            out.append(f"{names[row]:<{first}} | {cell(row, 'accuracy'):>{width}} {paper(row, 'accuracy'):>6} | "
                       f"{cell(row, 'mse_cm2'):>{width}} {paper(row, 'mse_cm2'):>6}")
        return out

    where = ("test (actor B, a new person)" if result["evaluated_on"] == "test"
             else "valid (actor A's validation split: this file has no test split; the paper's numbers are on actor B)")
    windows = result.get("windows", {})
    lines = [f"Table 1, evaluated on {where}" + (f"; mean +- std over {seeds} seeds" if seeds > 1 else "")]
    lines += block(result["table1"], result["spread"],
                   f"windows with >= {windows.get('min_history', '?')} real frames ({windows.get('padded', '?')})")
    if "table1_full_history" in result:
        lines.append("")
        lines += block(result["table1_full_history"], result["spread_full_history"],
                       f"full {windows.get('n_history', '?')}-frame history ({windows.get('full_history', '?')})")
    lines.append(f"({result['seconds']:.0f} s)")
    return "\n".join(lines)

