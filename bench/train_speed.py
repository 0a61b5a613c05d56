"""Time to train one card-making predictor on actor A of the public Kinect file (target: <= 60 s on 2 cores).

Trains the default model (``PredictorConfig()``, ``TrainConfig()``: the configuration ``aog train``
uses) on the ``train`` split with early stopping on ``valid``, and reports the wall time, the
epochs, the time per epoch, the torch thread count, the machine's load average before and after
(the number is only meaningful on an otherwise idle machine) and the validation scores.

    .venv/bin/python bench/train_speed.py                       # 2 threads, the shared data file
    .venv/bin/python bench/train_speed.py --threads 1 --json    # machine-readable

``aog train`` trains a run this long eagerly (``compile: auto`` compiles only runs of 5000+ batches;
actor A's are 2500). With ``--compile on`` the first run of a model shape on a machine spends about
50 s compiling, and later runs load the compiled code from torch's cache. Time all three:

    .venv/bin/python bench/train_speed.py                                                   # eager (auto)
    TORCHINDUCTOR_CACHE_DIR=$(mktemp -d) .venv/bin/python bench/train_speed.py --compile on   # first compile
    .venv/bin/python bench/train_speed.py --compile on                                      # cached
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = Path(os.environ.get("AOG_KINECT_DATA", ROOT.parent / "shared" / "data" / "human_kinect_actorA.pkl"))


def main(argv=None) -> int:
    from predictor.config import COMPILE_MODES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(DEFAULT_DATA), help="the public Kinect file")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2: the target's 2 cores)")
    parser.add_argument("--epochs", type=int, help="override TrainConfig.epochs")
    parser.add_argument("--compile", choices=COMPILE_MODES, default="auto",
                        help="TrainConfig.compile (default auto, as aog train: eager for this run). The first "
                             "compile on a machine takes about 50 s; torch caches it (TORCHINDUCTOR_CACHE_DIR)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    import dataclasses

    import torch

    import taskgraph as tg
    from envs.importers import import_kinect
    from predictor.config import PredictorConfig, TrainConfig
    from predictor.evaluate import evaluate_model
    from predictor.reproduce import default_task_path
    from predictor.train import train_model

    graph = tg.load(default_task_path())
    train_eps = import_kinect(args.data, "train")
    valid_eps = import_kinect(args.data, "valid")
    train = TrainConfig(threads=args.threads, compile=args.compile)
    if args.epochs:
        train = dataclasses.replace(train, epochs=args.epochs)
    load_before = os.getloadavg()
    start = time.perf_counter()
    result = train_model(train_eps, graph, PredictorConfig(), train, valid_episodes=valid_eps, quiet=True)
    wall = time.perf_counter() - start
    load_after = os.getloadavg()
    scores = evaluate_model(result.model, valid_eps, graph)
    out = {
        "seconds": round(wall, 2),
        "train_seconds": round(result.seconds, 2),
        "epochs": len(result.history),
        "seconds_per_epoch": round(result.seconds / max(len(result.history), 1), 3),
        "best_epoch": result.best_epoch,
        "stopped": result.stopped,
        "train_windows": result.train_windows,
        "compiled": result.compiled,
        "threads": args.threads,
        "cpus": os.cpu_count(),
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in load_after],
        "torch": torch.__version__,
        "python": platform.python_version(),
        "valid_accuracy": scores["accuracy"],
        "valid_mse_cm2": scores["mse_cm2"],
        "target_seconds": 60.0,
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"trained in {out['seconds']:.1f} s ({out['epochs']} epochs, {out['seconds_per_epoch']:.2f} s/epoch, "
              f"{out['train_windows']} windows, {args.threads} threads, "
              f"{'compiled' if result.compiled else 'eager'}; target <= 60 s)")
        print(f"actor A valid: accuracy {out['valid_accuracy']:.4f}, MSE {out['valid_mse_cm2']:.3f} cm^2")
        print(f"load average before {out['load_average_before']}, after {out['load_average_after']} "
              f"on {out['cpus']} CPUs (the figure is meaningful only on an idle machine)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
